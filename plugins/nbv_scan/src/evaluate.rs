//! Each view of a scan scored against the plant's reachable nodes, and the scan's end.

use bevy::prelude::*;
use nalgebra::Vector3;

use nbv_core::class::NodeClass;
use nbv_core::metrics::match_nodes;
use nbv_sim::planner::target_track;
use nbv_sim::scene::Scene;
use nbv_sim::{
    CurrentView, DetectionsThisView, NodeVisibilityThisView, Perception, TrackedNodes, Trial, TrialLog, ViewRecord,
    ViewUtility,
};

use crate::*;

/// What the scan's evaluation reads besides the map.
#[derive(bevy::ecs::system::SystemParam)]
pub(crate) struct EvaluatedView<'w, 's> {
    /// The configuration as written, for the result.
    trial: Res<'w, Trial>,
    budget: Res<'w, nbv_sim::ViewBudget>,
    truth: Res<'w, Scene>,
    view: Single<'w, 's, &'static CurrentView>,
    perception: Res<'w, Perception>,
    tracked: TrackedNodes<'w, 's>,
    visibility: Res<'w, NodeVisibilityThisView>,
    detections: Res<'w, DetectionsThisView>,
    utility: Res<'w, ViewUtility>,
}

/// Scores the view against the plant's reachable nodes, keeps the trial log the recorder reads,
/// and ends the run at the budget or when no node is left.
pub(crate) fn evaluate_scan(
    seen: EvaluatedView,
    mut state: ResMut<ScanState>,
    mut scan_log: ResMut<ScanLog>,
    mut log: ResMut<TrialLog>,
    mut commands: Commands,
    mut exit: MessageWriter<AppExit>,
) {
    let EvaluatedView { trial, budget, truth, view, perception, tracked, visibility, detections, utility } = seen;
    let tracks = tracked.tracks();
    let k = view.index;
    log.trajectory.push(view.view);
    let nodes: Vec<(Vector3<f64>, NodeClass)> = scan_log
        .reachable
        .iter()
        .map(|&id| {
            let n = &truth.nodes[id as usize];
            (n.position_m, n.class)
        })
        .collect();
    let matched = match_nodes(&nodes, &tracks, DETECTION_RADIUS_M);
    let found = matched.iter().filter(|m| m.found).count();
    for (first, m) in scan_log.first_found.iter_mut().zip(&matched) {
        if m.found && first.is_none() {
            *first = Some(k);
        }
    }
    let reachable = scan_log.reachable.clone();
    for (best, id) in scan_log.best_visible.iter_mut().zip(&reachable) {
        if let Some(v) = visibility.0.iter().find(|v| v.node == *id) {
            *best = best.max(v.fraction());
        }
    }
    let phase = state.phase_of_view;
    let roi = *perception.grid.roi();
    let track = target_track(&tracks, &roi);
    scan_log.views.push(ScanViewRecord {
        view: k,
        phase,
        tracks: tracks.len(),
        found,
        path_m: log.camera_path_m,
        utility_calls: log.calls_before_tick(),
        roi_coverage: 100.0 * perception.grid.roi_coverage(),
        camera_m: view.view.camera_m.into(),
    });
    // The trial log's record, for the recorder: its target is the active ROI's track.
    let record = ViewRecord {
        view: k,
        roi_coverage: 100.0 * perception.grid.roi_coverage(),
        f1: f64::NAN,
        precision: f64::NAN,
        recall: f64::NAN,
        utility_calls: log.calls_before_tick(),
        trajectory_m: log.camera_path_m,
        target_detected: track.is_some(),
        target_sigma_m: track.map(|t| t.sigma_m()),
        utility: utility.utility.map(|u| u.gain_bits),
        camera_m: view.view.camera_m.into(),
        target_m: view.view.target_m.into(),
        detections: detections.localized.len(),
        target_visible_fraction: f64::NAN,
        motion_failures: log.failures_before_tick(),
        scene_contact_ticks: Some(log.scene_contact_ticks),
        scene_parts_touched: Some(log.scene_parts_touched.len() as u32),
    };
    log.records.push(record);
    if k >= budget.0 || state.stage == ScanStage::Finished {
        if let Some(mut visit) = state.current.take() {
            visit.views = k + 1 - visit.first_view;
            visit.sigma_m = track.map(|t| t.sigma_m());
            visit.end = VisitEnd::Budget;
            state.visits.push(visit);
        }
        commands.insert_resource(log.result(&trial.0, true));
        exit.write(AppExit::Success);
    }
}
