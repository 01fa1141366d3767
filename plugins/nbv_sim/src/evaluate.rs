//! The evaluate stage of a trial: each view's metrics around the one target node, and the
//! trial's end after its last view. A supervisor (the scan's) evaluates its own views instead.

use bevy::prelude::*;
use serde::{Deserialize, Serialize};

use nbv_core::metrics::{node_detected, reconstruction_f1};

use crate::planner::target_track;
use crate::scene::{Scene, F1_CUBE_EDGE_M};
use crate::{
    CurrentView, DetectionsThisView, NbvSet, NodeVisibilityThisView, Perception, TrackedNodes, Trial, TrialLog,
    ViewBudget, ViewUtility,
};

/// The evaluate stage of a trial: measures each view ([`ViewRecord`], into [`TrialLog`]) in
/// [`NbvSet::Measure`] and ends the app after the last view in [`NbvSet::Evaluate`], leaving the
/// [`TrialResult`](crate::TrialResult) in the world.
#[derive(Clone, Copy, Debug, Default)]
pub struct EvaluatePlugin;

impl Plugin for EvaluatePlugin {
    fn build(&self, app: &mut App) {
        app.add_systems(Update, measure_view.in_set(NbvSet::Measure))
            .add_systems(Update, end_trial.in_set(NbvSet::Evaluate));
    }
}

/// A target counts as detected within this distance of the truth (paper: 2 cm).
const DETECTION_RADIUS_M: f64 = 0.02;

/// Metrics of one view (the `views` entries of `--metrics` files).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewRecord {
    /// View index (0 = predefined).
    pub view: usize,
    /// ROI coverage in %.
    pub roi_coverage: f64,
    /// F1 of the 3D node reconstruction in %.
    pub f1: f64,
    /// Precision in %.
    pub precision: f64,
    /// Recall in %.
    pub recall: f64,
    /// Utility evaluations used to reach this view.
    pub utility_calls: u64,
    /// Camera trajectory length up to this view, metres.
    pub trajectory_m: f64,
    /// A track lies within 2 cm of the true target with the right class.
    pub target_detected: bool,
    /// σ of the target track's position, metres.
    pub target_sigma_m: Option<f64>,
    /// I_s (or G) of this view in bits, evaluated before fusing its frame; `None` (JSON `null`)
    /// when the view was not scored.
    pub utility: Option<f64>,
    /// Camera position p_c, metres.
    pub camera_m: [f64; 3],
    /// Looked-at target p_t, metres.
    pub target_m: [f64; 3],
    /// Detections in this view.
    pub detections: usize,
    /// Visible fraction of the true target node in this view (ground truth).
    pub target_visible_fraction: f64,
    /// Proposals rejected so far (NaN, out of bounds, unreachable).
    pub motion_failures: u32,
    /// Ticks so far in which the camera's carrier touched a scene part ([`SceneContact`]): the
    /// arm brushing leaves, most often, which its planner does not avoid by default. `None` in
    /// results written before it was counted.
    #[serde(default)]
    pub scene_contact_ticks: Option<u32>,
    /// Scene parts (leaflets, petioles, …) the carrier has touched so far, each counted once;
    /// `None` in results written before it was counted.
    #[serde(default)]
    pub scene_parts_touched: Option<u32>,
}

/// Measures the view just sensed (its map, tracks and visibility are final for this tick) and
/// logs its record, before planning: nothing the planner or `act` does this tick changes it (the
/// record's counters are the snapshots taken before planning).
#[allow(clippy::too_many_arguments)]
pub(crate) fn measure_view(
    truth: Res<Scene>,
    view: Single<&CurrentView>,
    perception: Res<Perception>,
    tracked: TrackedNodes,
    visibility: Res<NodeVisibilityThisView>,
    detections: Res<DetectionsThisView>,
    utility: Res<ViewUtility>,
    mut log: ResMut<TrialLog>,
) {
    // The view evaluated this tick is the one sensed (the camera only moves in later ticks).
    let k = view.index;
    let sensed = view.view;
    log.trajectory.push(sensed);
    let f1 = reconstruction_f1(
        &perception.grid,
        &truth.target.position_m,
        &truth.target_gt_points,
        F1_CUBE_EDGE_M,
        perception.grid.spec().resolution_m,
    );
    let tracks = tracked.tracks();
    let track = target_track(&tracks, &truth.roi);
    let detected = tracks
        .iter()
        .any(|t| node_detected(&t.mean_m, t.class(), &truth.target.position_m, truth.target.class, DETECTION_RADIUS_M));
    let visible = visibility.0.iter().find(|v| v.node == truth.target.id).map_or(0.0, |v| v.fraction());
    let record = ViewRecord {
        view: k,
        roi_coverage: 100.0 * perception.grid.roi_coverage(),
        f1: 100.0 * f1.f1,
        precision: 100.0 * f1.precision,
        recall: 100.0 * f1.recall,
        utility_calls: log.calls_before_tick(),
        trajectory_m: log.camera_path_m,
        target_detected: detected,
        target_sigma_m: track.map(|t| t.sigma_m()),
        utility: utility.utility.map(|u| u.gain_bits),
        camera_m: sensed.camera_m.into(),
        target_m: sensed.target_m.into(),
        detections: detections.localized.len(),
        target_visible_fraction: visible,
        motion_failures: log.failures_before_tick(),
        scene_contact_ticks: Some(log.scene_contact_ticks),
        scene_parts_touched: Some(log.scene_parts_touched.len() as u32),
    };
    debug!("view {k}: coverage {:.1} %, F1 {:.1} %", record.roi_coverage, record.f1);
    log.records.push(record);
}

/// Ends the trial once its last view is measured, after the tick's warnings are collected.
pub(crate) fn end_trial(
    trial: Res<Trial>,
    budget: Res<ViewBudget>,
    view: Single<&CurrentView>,
    log: Res<TrialLog>,
    mut commands: Commands,
    mut exit: MessageWriter<AppExit>,
) {
    if view.index >= budget.0 {
        commands.insert_resource(crate::trial_log::result_of(&trial.0, &log, true));
        exit.write(AppExit::Success);
    }
}
