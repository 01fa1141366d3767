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
    pub warnings: Vec<WarningRecord>,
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
/// [`TrialLog::warnings`] (as [`WarningRecord`]s, which the results files carry), in the order they were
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

/// What a warning is about: its [`TrialWarning`] variant, as results files name it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, strum::IntoStaticStr)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum WarningKind {
    /// A proposal the camera did not take ([`TrialWarning::Refused`]).
    Refused,
    /// The detector failed on a frame.
    Detector,
    /// A view's utility could not be scored.
    Utility,
    /// A frame could not be fused.
    Fusion,
    /// The tracker rejected a view's detections.
    Tracker,
    /// The arm takes the start view only in collision.
    StartInCollision,
    /// A plugin's own warning (a scan's, an external planner's, an instrument's).
    Plugin,
    /// The recording's: a viewer that stopped answering.
    Recording,
    /// A warning read from a results file written before warnings had kinds (its text alone).
    Unclassified,
}

/// A warning as a trial's result and its results line keep it: its kind, the view it concerns
/// and its text. Written `{"kind": "refused", "view": 3, "message": "view 3: …"}`; a results file
/// written before warnings had kinds holds bare texts, read as [`WarningKind::Unclassified`].
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(from = "WarningRecordForm")]
pub struct WarningRecord {
    /// What it is about.
    pub kind: WarningKind,
    /// The view it concerns, when it concerns one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub view: Option<usize>,
    /// The warning as the user reads it.
    pub message: String,
}

impl WarningRecord {
    /// A warning of `kind` with its text, about no view in particular.
    pub fn new(kind: WarningKind, message: impl Into<String>) -> Self {
        Self { kind, view: None, message: message.into() }
    }
}

impl std::fmt::Display for WarningRecord {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl From<&TrialWarning> for WarningRecord {
    fn from(w: &TrialWarning) -> Self {
        let (kind, view) = match w {
            TrialWarning::Refused { view, .. } => (WarningKind::Refused, Some(*view)),
            TrialWarning::Detector { view, .. } => (WarningKind::Detector, Some(*view)),
            TrialWarning::Utility { view, .. } => (WarningKind::Utility, Some(*view)),
            TrialWarning::Fusion { view, .. } => (WarningKind::Fusion, Some(*view)),
            TrialWarning::Tracker(_) => (WarningKind::Tracker, None),
            TrialWarning::StartInCollision(_) => (WarningKind::StartInCollision, Some(0)),
            TrialWarning::Plugin { .. } => (WarningKind::Plugin, None),
        };
        Self { kind, view, message: w.to_string() }
    }
}

/// The two ways a warning is written: the record, or (before warnings had kinds) its text.
#[derive(Deserialize)]
#[serde(untagged)]
enum WarningRecordForm {
    Text(String),
    Record {
        kind: WarningKind,
        #[serde(default)]
        view: Option<usize>,
        message: String,
    },
}

impl From<WarningRecordForm> for WarningRecord {
    fn from(form: WarningRecordForm) -> Self {
        match form {
            WarningRecordForm::Text(message) => Self::new(WarningKind::Unclassified, message),
            WarningRecordForm::Record { kind, view, message } => Self { kind, view, message },
        }
    }
}

/// Logs every [`TrialWarning`] and keeps it in the trial's log (runs every tick, before the
/// view is evaluated, so a view's warnings are in the result it ends).
pub(crate) fn collect_warnings(mut warnings: MessageReader<TrialWarning>, mut log: ResMut<TrialLog>) {
    for warning in warnings.read() {
        warn!("{warning}");
        log.warnings.push(WarningRecord::from(warning));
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
    pub warnings: Vec<WarningRecord>,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_warning_is_written_with_its_kind_and_view_and_old_texts_still_read() {
        let refused = WarningRecord::from(&TrialWarning::Refused {
            view: 3,
            planner: "gradient".into(),
            reason: Refusal::Carrier(MotionFailure::Unreachable(nbv_core::motion::Unreachable::JointLimits {
                solutions: 8,
            })),
        });
        assert_eq!((refused.kind, refused.view), (WarningKind::Refused, Some(3)));
        let json = serde_json::to_string(&refused).unwrap();
        assert!(json.starts_with(r#"{"kind":"refused","view":3,"message":"view 3: planner gradient"#), "{json}");
        assert_eq!(serde_json::from_str::<WarningRecord>(&json).unwrap(), refused);
        let plugin = WarningRecord::from(&TrialWarning::Plugin { plugin: "scan", message: "no grid".into() });
        assert_eq!(serde_json::to_string(&plugin).unwrap(), r#"{"kind":"plugin","message":"scan: no grid"}"#);
        // Results files written before warnings had kinds hold their texts.
        let old: WarningRecord = serde_json::from_str(r#""view 2: fusion failed: x""#).unwrap();
        assert_eq!(old, WarningRecord::new(WarningKind::Unclassified, "view 2: fusion failed: x"));
        assert!(serde_json::from_str::<WarningRecord>(r#"{"kind":"refusd","message":"x"}"#).is_err());
    }
}
