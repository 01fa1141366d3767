//! What a scan keeps while it runs: its supervisor's state, the visits, and the per-view log.

use bevy::prelude::*;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use nbv_core::camera::Viewpoint;
use nbv_core::class::NodeClass;
use nbv_core::grid::VoxelGrid;
use nbv_core::motion::MotionFailure;
use nbv_core::scan::{FrameLog, ScanRegion};
use nbv_core::tracker::Track;

use crate::*;

/// Why a node's local phase ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VisitEnd {
    /// Its track's σ reached [`ScanSettings::local_sigma_m`].
    Sigma,
    /// It had its [`ScanSettings::local_views`].
    Views,
    /// The scan's view budget ran out.
    Budget,
    /// Its start view's camera would lie inside its own grid (the settings' start offset is
    /// shorter than the grid is wide); no view was taken.
    StartInsideGrid,
    /// The arm cannot take its start view (the carrier's answer); no view was taken.
    Unreachable(MotionFailure),
}

impl VisitEnd {
    /// Whether the visit took its start view (its ROI was reached and mapped).
    pub fn reached(&self) -> bool {
        !matches!(self, VisitEnd::StartInsideGrid | VisitEnd::Unreachable(_))
    }
}

/// One node (or stem gap) of the local phase.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeVisit {
    /// The track the ROI was placed on (`None`: a stem gap, where no node is tracked yet).
    pub track: Option<u32>,
    /// The track's class when it was chosen.
    pub class: Option<NodeClass>,
    /// ROI centre (the track's mean, or the gap's point, when chosen), metres.
    pub roi_centre_m: [f64; 3],
    /// Index of the view that brought the camera to it.
    pub first_view: usize,
    /// Views taken with this ROI (the start view included).
    pub views: usize,
    /// The track's σ when the visit ended, metres.
    pub sigma_m: Option<f64>,
    /// Why it ended.
    pub end: VisitEnd,
}

/// Where the scan stands: its phases in the order the supervisor takes them. The global phase
/// finds the nodes; each is then visited in turn; what is left of the budget once nothing is left
/// to visit goes to a second global pass (once), after which nodes it found are visited while
/// the budget lasts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScanStage {
    /// The global phase: the sweep's views, or the global next-best views.
    Global,
    /// Visiting the tracked nodes (and stem gaps) one by one.
    Visiting,
    /// The second global pass, over the rest of the budget, on the region's coarse map rebuilt
    /// from every frame.
    SecondPass,
    /// Visiting what is left to visit after the second pass.
    VisitingAfterSecondPass,
    /// Nothing more to plan: the budget is spent, or nothing is left to view.
    Finished,
}

/// The scan's state (owned by its supervisor).
#[derive(Resource)]
pub struct ScanState {
    pub(crate) settings: ScanSettings,
    pub(crate) region: ScanRegion,
    pub(crate) sweep: Vec<Viewpoint>,
    pub(crate) next_sweep: usize,
    /// The global next-best view's candidates (empty with the sweep).
    pub(crate) candidates: Vec<Viewpoint>,
    /// Global next-best views still to take.
    pub(crate) global_left: usize,
    pub(crate) frames: Option<FrameLog>,
    pub(crate) visited_m: Vec<Vector3<f64>>,
    pub(crate) current: Option<NodeVisit>,
    pub(crate) visits: Vec<NodeVisit>,
    pub(crate) global_map: Option<VoxelGrid>,
    /// Where the scan stands.
    pub(crate) stage: ScanStage,
    pub(crate) replay_s: f64,
    /// x of the stem plane the sweeps face, metres.
    pub(crate) plane_x_m: f64,
    /// The phase of the view being taken (set before the supervisor plans the next one).
    pub(crate) phase_of_view: ScanPhase,
}

impl ScanState {
    /// The phase the next view is taken in, as the state stands.
    pub(crate) fn phase(&self) -> ScanPhase {
        match self.current.as_ref().map(|v| v.track) {
            None => ScanPhase::Sweep,
            Some(Some(track)) => ScanPhase::Track { track },
            Some(None) => ScanPhase::StemGap,
        }
    }

    /// Every frame taken so far.
    pub fn frames(&self) -> Option<&FrameLog> {
        self.frames.as_ref()
    }

    /// The nodes visited so far (the current one last, still open).
    pub fn visits(&self) -> impl Iterator<Item = &NodeVisit> {
        self.visits.iter().chain(self.current.as_ref())
    }

    /// The coarse map of the region, as the global phase left it (`None` while it is still the
    /// active grid).
    pub fn global_map(&self) -> Option<&VoxelGrid> {
        self.global_map.as_ref()
    }

    /// Seconds spent re-fusing the frame log into the nodes' fine grids.
    pub fn replay_s(&self) -> f64 {
        self.replay_s
    }

    /// The node visit under way (`None` in the sweep and the global phase).
    pub fn current(&self) -> Option<&NodeVisit> {
        self.current.as_ref()
    }

    /// Of `tracks`, those still waiting for a visit: in the region, σ above the bound a visit
    /// makes, and farther than `visited_radius_m` from every ROI centre visited (the rule the
    /// supervisor picks the next node by).
    pub fn queued<'a>(&self, tracks: &[&'a Track], visited_radius_m: f64) -> Vec<&'a Track> {
        tracks
            .iter()
            .copied()
            .filter(|t| self.region.contains(&t.mean_m) && t.sigma_m() > self.settings.local_sigma_m)
            .filter(|t| self.visited_m.iter().all(|v| (v - t.mean_m).norm() > visited_radius_m))
            .collect()
    }

    /// The ROI centres visited so far, metres.
    pub fn visited_m(&self) -> &[Vector3<f64>] {
        &self.visited_m
    }
}

/// Where the scan is at a view.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "phase")]
pub enum ScanPhase {
    /// A view of the global phase (the sweep, or a global next-best view).
    Sweep,
    /// A view of one node's local phase (the ROI on this track).
    Track {
        /// The track.
        track: u32,
    },
    /// A view of a stem gap's local phase (the ROI where a node should be).
    StemGap,
}

/// Metrics of one view of a scan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScanViewRecord {
    /// View index.
    pub view: usize,
    /// What the view was for.
    pub phase: ScanPhase,
    /// Tracks so far.
    pub tracks: usize,
    /// Reachable nodes localised within [`DETECTION_RADIUS_M`] with their class so far.
    pub found: usize,
    /// Camera path so far, metres.
    pub path_m: f64,
    /// Utility evaluations so far.
    pub utility_calls: u64,
    /// Coverage of the active grid's ROI in % (the region in the sweep, the node's cube after).
    pub roi_coverage: f64,
    /// Camera position, metres.
    pub camera_m: [f64; 3],
}

/// The ground truth a scan is judged on, and its per-view log (the evaluation's).
#[derive(Resource, Default, Debug, Clone)]
pub struct ScanLog {
    /// The reachable nodes: node ids of the plant whose junction lies in the mapped region
    /// (between the heights [`ScanSettings::region_height_m`]).
    pub reachable: Vec<u32>,
    /// One record per view.
    pub views: Vec<ScanViewRecord>,
    /// Largest visible fraction of each reachable node over the views taken (ground truth).
    pub best_visible: Vec<f64>,
    /// The view at which each reachable node was first localised, if it was.
    pub first_found: Vec<Option<usize>>,
    /// Whether the camera's carrier can view each reachable node at all ([`arm_can_view`]).
    pub viewable: Vec<bool>,
    /// Whether one of those views has each reachable node in the detector's sight
    /// ([`arm_can_see`]).
    pub in_sight: Vec<bool>,
    /// The plant's nodes outside the region, and how many of those the carrier could view.
    pub outside: OutsideRegion,
}
