//! The trial's log (its view records, counters and warnings), the warnings every stage writes,
//! and the result a finished or stopped trial leaves in the world.

use bevy::prelude::*;
use serde::{Deserialize, Serialize};

use nbv_core::camera::Viewpoint;
use nbv_core::motion::MotionFailure;
use nbv_core::CoreError;

use crate::config::TrialConfig;
use crate::{StopSignal, Trial, ViewRecord};

/// The trial's log so far.
#[derive(Resource, Default, Debug, Clone)]
pub struct TrialLog {
    /// One record per evaluated view.
    pub records: Vec<ViewRecord>,
    /// Camera positions of views 0 ..= k.
    pub trajectory: Vec<Viewpoint>,
    /// Length of the camera's actual path so far, metres (along the arm's motion when an arm
    /// carries it).
    pub camera_path_m: f64,
    /// Utility evaluations so far.
    pub utility_calls: u64,
    /// Rejected proposals so far.
    pub motion_failures: u32,
    /// Ticks so far in which the carrier touched a scene part.
    pub scene_contact_ticks: u32,
    /// The scene parts touched so far (their indices).
    pub scene_parts_touched: std::collections::BTreeSet<u32>,
    /// Problems worth telling the user.
    pub warnings: Vec<String>,
    /// Utility calls made before this tick's planning (snapshot for the record).
    calls_before_tick: u64,
    /// Motion failures before this tick's planning (snapshot for the record).
    failures_before_tick: u32,
}

impl TrialLog {
    /// Utility calls made before this tick's planning (a view record's total).
    pub fn calls_before_tick(&self) -> u64 {
        self.calls_before_tick
    }

    /// Refused proposals before this tick's planning (a view record's total).
    pub fn failures_before_tick(&self) -> u32 {
        self.failures_before_tick
    }

    /// The trial's result as logged so far.
    pub fn result(&self, trial: &TrialConfig, completed: bool) -> TrialResult {
        result_of(trial, self, completed)
    }

    /// Counts a refused move to view `view` and returns the warning that names the planner.
    pub(crate) fn refused(&mut self, view: usize, planner: &str, reason: Refusal) -> TrialWarning {
        self.motion_failures += 1;
        TrialWarning::Refused { view, planner: planner.to_owned(), reason }
    }
}

/// A problem worth telling the user, from any stage or plugin. One system adds them to
/// [`TrialLog::warnings`] (as their text, which the results files carry), in the order they were
/// written; it runs every tick after [`NbvSet::Act`](crate::NbvSet::Act), so write warnings in
/// or before that set (in the trial's last tick, one written later would miss the result).
#[derive(Message, Debug, thiserror::Error)]
pub enum TrialWarning {
    /// The planner proposed a viewpoint the camera did not take (the view it was for).
    #[error("view {view}: planner {planner} proposed a viewpoint it cannot take: {reason}")]
    Refused {
        /// The view the proposal was for.
        view: usize,
        /// The planner's registered name.
        planner: String,
        /// Why the camera stayed.
        reason: Refusal,
    },
    /// The detector failed on a view's frame; the view has no detections.
    #[error("view {view}: detector {detector} failed: {error}")]
    Detector {
        /// The view.
        view: usize,
        /// The detector's name.
        detector: String,
        /// Its error.
        error: crate::SimError,
    },
    /// The utility of the view taken could not be scored.
    #[error("view {view}: utility failed: {error}")]
    Utility {
        /// The view.
        view: usize,
        /// The utility's error.
        error: CoreError,
    },
    /// A view's frame could not be fused into the map.
    #[error("view {view}: fusion failed: {error}")]
    Fusion {
        /// The view.
        view: usize,
        /// The fusion's error.
        error: CoreError,
    },
    /// The tracker rejected a view's detections.
    #[error("tracker: {0}")]
    Tracker(CoreError),
    /// The arm takes the start view only in collision (the contact); moves away are allowed.
    #[error("the start view puts the arm in collision ({0}); moves away are still allowed")]
    StartInCollision(nbv_core::motion::Contact),
    /// A plugin's own warning (a scan's, an external planner's, an instrument's), as it words it.
    #[error("{plugin}: {message}")]
    Plugin {
        /// Who warns (`scan`, `external planner`).
        plugin: &'static str,
        /// What it says.
        message: String,
    },
}

/// Why a proposed viewpoint was not taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// It lies outside the trial's view constraints.
    #[error(transparent)]
    Constraints(CoreError),
    /// The carrier cannot move the camera there.
    #[error(transparent)]
    Carrier(MotionFailure),
}

/// Logs every [`TrialWarning`] and keeps it in the trial's log (runs every tick, before the
/// view is evaluated, so a view's warnings are in the result it ends).
pub(crate) fn collect_warnings(mut warnings: MessageReader<TrialWarning>, mut log: ResMut<TrialLog>) {
    for warning in warnings.read() {
        warn!("{warning}");
        log.warnings.push(warning.to_string());
    }
}

/// A finished (or stopped) trial: inserted as a resource when the trial ends, for whoever drives
/// the app to take from the world ([`crate::run_trial`]).
#[derive(Resource, Clone, Debug, Serialize, Deserialize)]
pub struct TrialResult {
    /// The configuration, seed included.
    pub trial: TrialConfig,
    /// Per-view metrics.
    pub views: Vec<ViewRecord>,
    /// Warnings raised during the trial.
    pub warnings: Vec<String>,
    /// False when the trial was stopped before its last view.
    pub completed: bool,
}

/// Ends the app when a stop was requested (Ctrl-C), keeping what was recorded.
pub(crate) fn stop_on_signal(
    stop: Res<StopSignal>,
    log: Res<TrialLog>,
    trial: Res<Trial>,
    mut commands: Commands,
    mut exit: MessageWriter<AppExit>,
) {
    if stop.requested() {
        commands.insert_resource(result_of(&trial.0, &log, false));
        exit.write(AppExit::Success);
    }
}

pub(crate) fn result_of(trial: &TrialConfig, log: &TrialLog, completed: bool) -> TrialResult {
    TrialResult { trial: trial.clone(), views: log.records.clone(), warnings: log.warnings.clone(), completed }
}

/// The planners' counters as they stand when this view is taken (its record's totals).
pub(crate) fn snapshot_counters(mut log: ResMut<TrialLog>) {
    log.calls_before_tick = log.utility_calls;
    log.failures_before_tick = log.motion_failures;
}
