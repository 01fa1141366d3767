//! # nbv_scan
//!
//! A whole-plant scan as a Bevy plugin: a global phase maps the reachable plant and detects
//! candidate nodes, then a local phase places a 6 cm ROI on each tracked node in turn and lets
//! any planner plugin take next-best views of it, on the same map, until the view budget ends.
//!
//! - **Global phase.** [`ScanSettings::sweep_views`] views of the region in front of and around
//!   the stem that the arm reaches, fused into a coarse map of that region: a fixed sweep
//!   ([`nbv_core::scan::sweep_views`], the baseline), or global next-best views
//!   ([`GlobalPhase::NextBestView`]): from the sweep's first view, each next view is the
//!   candidate ([`nbv_core::scan::global_candidates`]) of greatest voxel gain G on the coarse
//!   map, whose ROI is the whole region, so the p_s = 0.5 prior lies on every voxel of the
//!   reachable plant rather than on one node (the paper's utility with no ROI prior).
//! - **Local phase.** The next node is the unvisited track whose start camera is nearest the
//!   camera ([`nbv_core::scan::next_node`]). Its ROI is centred on the track, the paper's fine
//!   grid is built around it from every frame taken so far ([`nbv_core::scan::FrameLog`]: the
//!   same bits as a trial that had this ROI from its first view), the camera is brought to the
//!   node's start view (the trial's `start_camera_offset_m` from the track) and the planner
//!   plugin plans [`ScanSettings::local_views`] views, or fewer once the track's σ is at or below
//!   [`ScanSettings::local_sigma_m`]; a track already that sharp is not visited. Tracks that
//!   appear meanwhile join the queue. Once no track is left, the stem's gaps are visited: the
//!   points where the tracked nodes' spacing says an untracked node should be
//!   ([`nbv_core::scan::stem_gaps`]), each as an ROI with no track yet.
//! - **The rest of the budget.** Once nothing is left to visit, the remaining views go to a second
//!   sweep of the region (on the coarse map rebuilt from the log), so every arm of an
//!   experiment uses its whole budget. The scan ends at the budget (the trial's `views`).
//!
//! Which nodes count: a node is *reachable* when its junction lies in the mapped region, whose
//! height is [`ScanSettings::region_height_m`] (by default the trials' target band
//! [`TARGET_HEIGHT_BAND_M`]; wider, it takes in the rest of what the arm can view); it
//! is *found* when a track of its class lies within [`DETECTION_RADIUS_M`] at the scan's end.
//! Each node is also checked for whether the arm can view it at all ([`arm_can_view`]: a
//! collision-free pose of the arm holding the camera at one of a fixed set of probe views
//! looking at it, the same whichever view the scan starts from), and whether one of those probes
//! has it in the detector's sight, leaves in front included ([`arm_can_see`]: what views like the
//! probes could detect at all); the report counts the plant's nodes outside the region that the
//! arm could view all the same.
//!
//! The plugin is the supervisor of [`nbv_sim`]'s loop: it plans in [`SupervisorSystems`] and
//! suspends the planner plugin ([`PlannerSuspended`]) on the views it takes itself, evaluates
//! each view against the plant's ground truth, and ends the run. Add it beside
//! [`nbv_sim::NbvSimPlugin`] built with [`prepare_scan`]'s scene and without the trial's
//! evaluation; the planner plugin is optional (without one the scan is the sweep alone).

use bevy::prelude::*;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use nbv_core::camera::{CameraIntrinsics, Viewpoint};
use nbv_core::class::NodeClass;
use nbv_core::detection::label_image;
use nbv_core::grid::{GridSpec, Roi, VoxelGrid};
use nbv_core::metrics::{false_tracks, match_nodes};
use nbv_core::motion::MotionFailure;
use nbv_core::scan::{global_candidates, next_node, stem_gaps, sweep_views, viewing_probes, FrameLog, ScanRegion};
use nbv_core::tracker::Track;
use nbv_core::utility::{GainMeasure, UtilityRequest};
use nbv_sim::config::{SceneSpec, TrialConfig};
use nbv_sim::detector::{node_visibility_by_rays, SimulatedDetectorParams};
use nbv_sim::planner::{target_track, PlannerOutput, PlannerSuspended, Reachability, RoiChanged, ViewConstraints};
use nbv_sim::plant::NodeTruth;
use nbv_sim::raycast::SceneRaycaster;
use nbv_sim::scene::{Scene, SceneTruth, TARGET_HEIGHT_BAND_M};
use nbv_sim::{
    CurrentView, DetectionsThisView, NbvSet, NodeVisibilityThisView, Perception, SensorCamera, SensorFrame, SimError,
    SupervisorSystems, TrackedNodes, Trial, TrialLog, TrialWarning, ViewRecord, ViewScoring, ViewUtility,
};

/// A node counts as localised within this distance of the truth, with its class (as in trials).
pub const DETECTION_RADIUS_M: f64 = 0.02;

/// Bounds of the internode length that [`nbv_core::scan::stem_gaps`] estimates from the tracks,
/// metres: tomato internodes are some 5–10 cm long; one wrong track must not make it absurd.
pub const STEM_SPACING_BOUNDS_M: (f64, f64) = (0.04, 0.12);

/// The poses a scan tries when it asks whether the arm can view a node at all
/// ([`nbv_core::scan::viewing_probes`]): from a visit's start distance and the sweep's (metres),
/// straight and turned by up to the 40° a visit's views turn about the vertical, level and
/// 20° up or down.
pub const VIEW_PROBE_STANDOFFS_M: [f64; 2] = [0.35, 0.45];
/// See [`VIEW_PROBE_STANDOFFS_M`], degrees.
pub const VIEW_PROBE_YAWS_DEG: [f64; 5] = [0.0, 20.0, -20.0, 40.0, -40.0];
/// See [`VIEW_PROBE_STANDOFFS_M`], degrees.
pub const VIEW_PROBE_PITCHES_DEG: [f64; 3] = [0.0, 20.0, -20.0];

/// The default [`ScanSettings::local_camera_half_m`], metres.
pub const DEFAULT_LOCAL_CAMERA_HALF_M: [f64; 3] = [0.20, 0.30, 0.15];

/// How the global phase chooses its views.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum GlobalPhase {
    /// A fixed boustrophedon sweep of the region's face ([`nbv_core::scan::sweep_views`]).
    #[default]
    Sweep,
    /// Next-best views on the coarse map of the region: view 0 is the sweep's first, and each
    /// next one the reachable candidate of greatest voxel gain G over the whole region
    /// (value-only calls, one per candidate, counted as the scan's utility calls).
    NextBestView {
        /// Lattice points on the stem's plane the candidates look at
        /// ([`nbv_core::scan::global_candidates`]).
        targets: usize,
        /// The candidates' turn about the vertical through their point, ± degrees (0: straight
        /// views only).
        yaw_deg: f64,
        /// The utility is scored with one ray per `stride × stride` pixel block: ranking views
        /// of a 0.6 m region needs far fewer rays than a 6 cm ROI's fine gradient.
        stride: u32,
        /// What ranks the candidates: the voxel gain G, or the paper's ray sum I_s.
        measure: GainMeasure,
    },
}

impl GlobalPhase {
    /// Global next-best views with the defaults, ranked by `measure`: 12 lattice points, each
    /// seen straight and turned by ±30° (36 candidates), scored with one ray per 16 × 16 pixels
    /// (2040 rays of the L515's 960 × 540, a ray per 1.4 cm at the stem: the coarse map's voxels
    /// are 6 mm).
    pub const fn next_best_view(measure: GainMeasure) -> Self {
        GlobalPhase::NextBestView { targets: 12, yaw_deg: 30.0, stride: 16, measure }
    }
}

/// How a scan runs (`nbv scan`'s options; the budget and the rest are the trial's).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScanSettings {
    /// Views of the global phase; view 0 is the sweep's first.
    pub sweep_views: usize,
    /// How the global phase chooses its views after view 0 (and the views left once nothing is
    /// left to visit).
    pub global: GlobalPhase,
    /// Distance of the sweep's cameras in front of the stem, metres.
    pub sweep_standoff_m: f64,
    /// Half-width of the mapped region around the stem along x and y, metres.
    pub region_half_width_m: f64,
    /// Lowest and highest point of the mapped region, metres above the floor (default the
    /// trials' target band [`TARGET_HEIGHT_BAND_M`], which the experiments' tables use).
    pub region_height_m: [f64; 2],
    /// Views a planner plans for each node after the view that brings the camera to it
    /// (0: no local phase, the sweep alone).
    pub local_views: usize,
    /// A node's local phase ends early once its track's σ is at or below this, metres (default a
    /// quarter of the 2 cm detection radius: the track then lies within 2 cm of its mean with
    /// near certainty, so more views of it cannot make it count more).
    pub local_sigma_m: f64,
    /// Voxel edge of the coarse map of the whole region that the global phase fuses, metres.
    pub global_resolution_m: f64,
    /// Half-extents of a node's camera region V^C around its start view, metres. The default is
    /// the trial's ([`nbv_sim::planner::CAMERA_REGION_HALF_M`]) widened in y to the mapped
    /// region's half-width: a node the sweep missed is hidden from the front, and the trial's
    /// ±0.10 m turn the camera at most 16° around it (±0.30 m: 40°). Measured on experiment
    /// seeds 5 and 6 (16 scans, not the reported seeds 0 and 1): +3.0 ± 1.9 points of the
    /// nodes found against the trial's region; ±0.40 m in y and ±0.20 m in z gave +0.6 ± 0.6
    /// more.
    pub local_camera_half_m: [f64; 3],
    /// Once every track is visited, visit the stem's gaps: where the tracked nodes' spacing says
    /// an untracked node should be ([`nbv_core::scan::stem_gaps`]).
    pub stem_gaps: bool,
}

impl Default for ScanSettings {
    fn default() -> Self {
        Self {
            sweep_views: 8,
            global: GlobalPhase::Sweep,
            sweep_standoff_m: 0.45,
            region_half_width_m: 0.3,
            region_height_m: [TARGET_HEIGHT_BAND_M.0, TARGET_HEIGHT_BAND_M.1],
            local_views: 3,
            local_sigma_m: DETECTION_RADIUS_M / 4.0,
            global_resolution_m: 0.006,
            stem_gaps: true,
            local_camera_half_m: DEFAULT_LOCAL_CAMERA_HALF_M,
        }
    }
}

impl ScanSettings {
    /// Checks every value; the error names the field.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &str, problem: &str| Err(nbv_sim::ConfigError::new(format!("scan.{field}"), problem).into());
        if self.sweep_views == 0 {
            return bad("sweep_views", "must be at least 1 (view 0 is the sweep's first)");
        }
        let positive = |x: f64| x > 0.0 && x.is_finite();
        if !positive(self.sweep_standoff_m) {
            return bad("sweep_standoff_m", "must be a positive finite distance");
        }
        if !positive(self.region_half_width_m) {
            return bad("region_half_width_m", "must be a positive finite distance");
        }
        let [low_m, high_m] = self.region_height_m;
        if !(low_m >= 0.0 && low_m < high_m && high_m.is_finite()) {
            return bad("region_height_m", "must be two finite heights, 0 ≤ low < high");
        }
        if !(self.local_sigma_m >= 0.0 && self.local_sigma_m.is_finite()) {
            return bad("local_sigma_m", "must be a finite distance ≥ 0");
        }
        if !positive(self.global_resolution_m) {
            return bad("global_resolution_m", "must be a positive finite distance");
        }
        if !self.local_camera_half_m.iter().all(|h| *h >= 0.0 && h.is_finite()) {
            return bad("local_camera_half_m", "every half-extent must be a finite distance ≥ 0");
        }
        if let GlobalPhase::NextBestView { targets, yaw_deg, stride, .. } = self.global {
            if targets == 0 {
                return bad("global.targets", "must be at least 1");
            }
            if !(0.0..90.0).contains(&yaw_deg) {
                return bad("global.yaw_deg", "must lie in [0, 90)");
            }
            if stride == 0 {
                return bad("global.stride", "must be at least 1");
            }
        }
        Ok(())
    }
}

/// The mapped region around a stem whose base is at `base_m`, `half_width_m` either side of it
/// along x and y, between the heights `height_m` (metres above the floor).
pub fn scan_region(base_m: &Vector3<f64>, half_width_m: f64, height_m: [f64; 2]) -> ScanRegion {
    ScanRegion {
        min_m: Vector3::new(base_m.x - half_width_m, base_m.y - half_width_m, height_m[0]),
        max_m: Vector3::new(base_m.x + half_width_m, base_m.y + half_width_m, height_m[1]),
    }
}

/// Builds the scan's scene and its plugin from a trial configuration of a plant (procedural or
/// from a file): the scene's grid becomes the coarse map of the whole region (its ROI the region,
/// so that its coverage is the region's), and its start view the sweep's first.
pub fn prepare_scan(config: &TrialConfig, settings: ScanSettings) -> Result<(SceneTruth, ScanPlugin), SimError> {
    settings.validate()?;
    config.validate()?;
    let base_m = match &config.scene {
        SceneSpec::Plant { base_m, .. } | SceneSpec::PlantMesh { base_m, .. } => *base_m,
        SceneSpec::Occlusion { .. } => {
            return Err(nbv_sim::ConfigError::new("scene", "a scan needs a plant, not the occlusion scene").into())
        }
    };
    let region = scan_region(&base_m, settings.region_half_width_m, settings.region_height_m);
    let mut sweep = sweep_views(&region, base_m.x, settings.sweep_standoff_m, settings.sweep_views, &config.camera);
    let candidates = match settings.global {
        GlobalPhase::Sweep => Vec::new(),
        GlobalPhase::NextBestView { targets, yaw_deg, .. } => {
            // The global views after the first are chosen while the scan runs.
            sweep.truncate(1);
            global_candidates(&region, base_m.x, settings.sweep_standoff_m, targets, yaw_deg, &config.camera)
        }
    };
    let mut scene = SceneTruth::build(config)?;
    let size = region.size_m();
    scene.grid = GridSpec::centred(region.centre_m(), size, settings.global_resolution_m)
        .map_err(|e| nbv_sim::ConfigError::new("scan.global_resolution_m", e.to_string()))?;
    scene.roi = Roi { centre_m: region.centre_m(), edge_m: size.max() };
    scene.start_view = sweep[0];
    if sweep.iter().chain(&candidates).any(|v| scene.grid.voxel_of(&v.camera_m).is_some()) {
        return Err(nbv_sim::ConfigError::new(
            "scan.sweep_standoff_m",
            "puts the global phase's cameras inside the region",
        )
        .into());
    }
    Ok((scene, ScanPlugin { settings, region, sweep, candidates, plane_x_m: base_m.x }))
}

/// The scan's supervisor, evaluation and recording (see the crate docs). Build it with
/// [`prepare_scan`].
pub struct ScanPlugin {
    settings: ScanSettings,
    region: ScanRegion,
    sweep: Vec<Viewpoint>,
    candidates: Vec<Viewpoint>,
    plane_x_m: f64,
}

impl ScanPlugin {
    /// The settings the scan runs with.
    pub fn settings(&self) -> &ScanSettings {
        &self.settings
    }

    /// The mapped region.
    pub fn region(&self) -> &ScanRegion {
        &self.region
    }
}

impl Plugin for ScanPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(ScanState {
            settings: self.settings,
            region: self.region,
            sweep: self.sweep.clone(),
            next_sweep: 1,
            candidates: self.candidates.clone(),
            global_left: if self.candidates.is_empty() { 0 } else { self.settings.sweep_views - 1 },
            frames: None,
            visited_m: Vec::new(),
            current: None,
            visits: Vec::new(),
            global_map: None,
            finished: false,
            replay_s: 0.0,
            plane_x_m: self.plane_x_m,
            resweep_done: false,
            phase_of_view: ScanPhase::Sweep,
        })
        .init_resource::<ScanLog>()
        // The sweep's views are scored by no planner, and on the region-wide map a score would
        // cost more than the view.
        .insert_resource(ViewScoring(false))
        .add_systems(Startup, (reachable_nodes, sweep_constraints))
        .add_systems(Update, log_frame.in_set(NbvSet::Track))
        .add_systems(Update, supervise.in_set(SupervisorSystems))
        .add_systems(Update, evaluate_scan.in_set(NbvSet::Evaluate));
    }
}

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

/// The scan's state (owned by its supervisor).
#[derive(Resource)]
pub struct ScanState {
    settings: ScanSettings,
    region: ScanRegion,
    sweep: Vec<Viewpoint>,
    next_sweep: usize,
    /// The global next-best view's candidates (empty with the sweep).
    candidates: Vec<Viewpoint>,
    /// Global next-best views still to take.
    global_left: usize,
    frames: Option<FrameLog>,
    visited_m: Vec<Vector3<f64>>,
    current: Option<NodeVisit>,
    visits: Vec<NodeVisit>,
    global_map: Option<VoxelGrid>,
    finished: bool,
    replay_s: f64,
    /// x of the stem plane the sweeps face, metres.
    plane_x_m: f64,
    /// The rest of the budget went to a second sweep.
    resweep_done: bool,
    /// The phase of the view being taken (set before the supervisor plans the next one).
    phase_of_view: ScanPhase,
}

impl ScanState {
    /// The phase the next view is taken in, as the state stands.
    fn phase(&self) -> ScanPhase {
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

/// The nodes a scan is judged on: those whose junction lies in the mapped region (each is also
/// checked with [`arm_can_view`]).
pub fn reachable_node_ids(nodes: &[NodeTruth], region: &ScanRegion) -> Vec<u32> {
    nodes.iter().filter(|n| region.contains(&n.position_m)).map(|n| n.id).collect()
}

/// Decides which nodes count ([`reachable_node_ids`]) and which of them the carrier can view
/// ([`arm_can_view`]).
fn reachable_nodes(
    trial: Res<Trial>,
    sensor: Single<&SensorCamera>,
    truth: Res<Scene>,
    state: Res<ScanState>,
    reach: Res<Reachability>,
    mut log: ResMut<ScanLog>,
) {
    log.reachable = reachable_node_ids(&truth.nodes, &state.region);
    log.best_visible = vec![0.0; log.reachable.len()];
    log.first_found = vec![None; log.reachable.len()];
    let cfg = &trial.0;
    log.in_sight = log
        .reachable
        .iter()
        .map(|&id| arm_can_see(&reach, &truth.nodes[id as usize], &truth.raycaster, &sensor.intrinsics, &cfg.detector))
        .collect();
    // A node in sight from a probe the arm holds is viewable: only the others need the arm's
    // checks again.
    log.viewable = log
        .reachable
        .iter()
        .zip(&log.in_sight)
        .map(|(&id, &seen)| seen || arm_can_view(&reach, &truth.nodes[id as usize].position_m))
        .collect();
    let mut outside = OutsideRegion::default();
    for n in truth.nodes.iter().filter(|n| !state.region.contains(&n.position_m)) {
        let count = match n.position_m.z {
            z if z < state.region.min_m.z => &mut outside.below,
            z if z > state.region.max_m.z => &mut outside.above,
            _ => &mut outside.beside,
        };
        count.nodes += 1;
        count.viewable += usize::from(arm_can_view(&reach, &n.position_m));
    }
    log.outside = outside;
}

/// True when the carrier can hold the camera at one of the [`VIEW_PROBE_STANDOFFS_M`] probes
/// looking at `point` ([`nbv_sim::planner::MotionCheck::can_hold`]: for the arm, a pose within
/// its joint limits free of collisions with the plant), whatever the leaves in between hide.
/// It does not depend on where the carrier stands, so every arm of an experiment, whatever view
/// its scan starts from, counts the same nodes. A node no probe reaches is one no view of the
/// scan could take, so the scan's share of found nodes is also given over the viewable ones.
pub fn arm_can_view(reach: &Reachability, point: &Vector3<f64>) -> bool {
    holdable_probes(reach, point).next().is_some()
}

/// True when one of the probes of [`arm_can_view`] that the carrier can hold has the node in the
/// detector's sight ([`SimulatedDetectorParams::in_sight`]: enough of it visible, leaves and
/// all, counted by [`node_visibility_by_rays`]). A detector sees nothing it is not shown, so this
/// says how many nodes views like the probes could detect at all: a reference for a scan's share
/// found, not a bound on it (a scan's own views are not the probes).
pub fn arm_can_see(
    reach: &Reachability,
    node: &NodeTruth,
    scene: &SceneRaycaster,
    camera: &CameraIntrinsics,
    detector: &SimulatedDetectorParams,
) -> bool {
    holdable_probes(reach, &node.position_m)
        .any(|v| detector.in_sight(&node_visibility_by_rays(node.id, camera, &v.pose(), scene)))
}

/// The probes looking at `point` ([`VIEW_PROBE_STANDOFFS_M`], [`VIEW_PROBE_YAWS_DEG`],
/// [`VIEW_PROBE_PITCHES_DEG`]) that the carrier can hold, in that order.
fn holdable_probes<'a>(reach: &'a Reachability, point: &Vector3<f64>) -> impl Iterator<Item = Viewpoint> + 'a {
    viewing_probes(point, &VIEW_PROBE_STANDOFFS_M, &VIEW_PROBE_YAWS_DEG, &VIEW_PROBE_PITCHES_DEG)
        .into_iter()
        .filter(|v| reach.0.can_hold(v))
}

/// During the sweep, V^C is the box of the sweep's cameras and the "ROI" the region's cube (the
/// coarse map's), so that every sweep view passes the sim's constraint check.
fn sweep_constraints(state: Res<ScanState>, perception: Res<Perception>, mut constraints: ResMut<ViewConstraints>) {
    let standoff_m = state.settings.sweep_standoff_m;
    *constraints = sweep_region_constraints(&state.sweep, standoff_m, &state.candidates, perception.grid.roi());
}

/// V^C as the box of the global phase's cameras (the sweep's with their alternatives, and the
/// candidates'), the region's cube as the ROI.
fn sweep_region_constraints(
    sweep: &[Viewpoint],
    standoff_m: f64,
    candidates: &[Viewpoint],
    region_roi: &Roi,
) -> ViewConstraints {
    let alternatives: Vec<Viewpoint> = sweep.iter().flat_map(|v| sweep_alternatives(v, standoff_m)).collect();
    let cameras = sweep.iter().chain(&alternatives).chain(candidates).map(|v| v.camera_m);
    let lo = cameras.clone().fold(Vector3::repeat(f64::INFINITY), |a, c| a.inf(&c));
    let hi = cameras.fold(Vector3::repeat(f64::NEG_INFINITY), |a, c| a.sup(&c));
    ViewConstraints { camera_min_m: lo, camera_max_m: hi, roi: *region_roi }
}

/// Keeps every fused frame (after fusion) for the nodes' fine grids.
fn log_frame(
    sensor: Single<&SensorCamera>,
    frame: Res<SensorFrame>,
    detections: Res<DetectionsThisView>,
    mut state: ResMut<ScanState>,
    mut warnings: MessageWriter<TrialWarning>,
) {
    let Some(f) = frame.0.as_ref() else { return };
    let camera = sensor.intrinsics;
    let labels = label_image(camera.pixel_count(), &detections.masks);
    let log = state.frames.get_or_insert_with(|| FrameLog::new(camera));
    if let Err(e) = log.push(f.pose, f.depth.clone(), &labels) {
        warnings.write(TrialWarning::Plugin { plugin: "scan", message: format!("frame not logged: {e}") });
    }
}

/// What the supervisor changes when it moves to a node: the map, the constraints, the planner's
/// turn and output.
#[derive(bevy::ecs::system::SystemParam)]
struct SupervisorOutputs<'w, 's> {
    perception: ResMut<'w, Perception>,
    tracked: TrackedNodes<'w, 's>,
    constraints: ResMut<'w, ViewConstraints>,
    out: ResMut<'w, PlannerOutput>,
    suspended: ResMut<'w, PlannerSuspended>,
    scoring: ResMut<'w, ViewScoring>,
    roi_changed: MessageWriter<'w, RoiChanged>,
    warnings: MessageWriter<'w, TrialWarning>,
}

/// Plans the views the scan takes itself (the sweep, each node's start view) and hands the rest
/// to the planner plugin.
fn supervise(
    trial: Res<Trial>,
    truth: Res<Scene>,
    camera: Single<(&SensorCamera, &CurrentView)>,
    reach: Res<Reachability>,
    mut state: ResMut<ScanState>,
    mut outputs: SupervisorOutputs,
) {
    let cfg = &trial.0;
    let (sensor, view) = *camera;
    // The view just taken belongs to the phase that chose it, before this tick changes it.
    state.phase_of_view = state.phase();
    outputs.suspended.0 = true;
    if view.index >= cfg.views || state.finished {
        return;
    }
    loop {
        if propose_sweep(&mut state, &reach, &mut outputs.out) {
            return;
        }
        if propose_global_nbv(cfg, &sensor.intrinsics, &mut state, &outputs.perception.grid, &reach, &mut outputs.out) {
            return;
        }
        if state.settings.local_views == 0 {
            state.finished = true;
            return;
        }
        if visit_next(cfg, view, &reach, &mut state, &mut outputs) {
            return;
        }
        // Nothing left to visit: the rest of the budget goes to a sweep, on the region's coarse
        // map rebuilt from every frame (once; the views the sweep's own tracks would want are
        // past the budget by then).
        let remaining = cfg.views - view.index;
        if state.resweep_done || remaining == 0 {
            state.finished = true;
            return;
        }
        state.resweep_done = true;
        if state.candidates.is_empty() {
            state.sweep = sweep_views(
                &state.region,
                state.plane_x_m,
                state.settings.sweep_standoff_m,
                remaining,
                &sensor.intrinsics,
            );
        } else {
            state.sweep.clear();
            state.global_left = remaining;
        }
        state.next_sweep = 0;
        let mut map = match VoxelGrid::new(truth.grid, truth.roi, cfg.fusion) {
            Ok(m) => m,
            Err(e) => {
                outputs.warnings.write(TrialWarning::Plugin { plugin: "scan", message: format!("no coarse map: {e}") });
                state.finished = true;
                return;
            }
        };
        if let Some(log) = &state.frames {
            if let Err(e) = log.replay_into(&mut map) {
                outputs.warnings.write(TrialWarning::Plugin {
                    plugin: "scan",
                    message: format!("replay into the coarse map failed: {e}"),
                });
            }
        }
        outputs.perception.grid = map;
        outputs.scoring.0 = false;
        let standoff_m = state.settings.sweep_standoff_m;
        *outputs.constraints = sweep_region_constraints(&state.sweep, standoff_m, &state.candidates, &truth.roi);
    }
}

/// Proposes the global next-best view: the candidate of greatest voxel gain G on the coarse map
/// (ties to the earlier candidate) that the arm can take, tried in order of G; false when no
/// global view is left to take.
fn propose_global_nbv(
    cfg: &TrialConfig,
    intrinsics: &CameraIntrinsics,
    state: &mut ScanState,
    map: &VoxelGrid,
    reach: &Reachability,
    out: &mut PlannerOutput,
) -> bool {
    let GlobalPhase::NextBestView { stride, measure, .. } = state.settings.global else { return false };
    let utility = nbv_core::utility::UtilityConfig { stride, ..cfg.utility };
    while state.global_left > 0 {
        state.global_left -= 1;
        let mut scored: Vec<(f64, usize)> = Vec::with_capacity(state.candidates.len());
        for (i, c) in state.candidates.iter().enumerate() {
            let request = UtilityRequest::new(map, intrinsics, c, &utility).value_only().with_measure(measure);
            // A candidate whose utility cannot be evaluated is not taken.
            let gain = out.evaluate_with(request).map_or(f64::NAN, |u| u.value);
            out.candidates.push((*c, gain));
            if gain.is_finite() {
                scored.push((gain, i));
            }
        }
        scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        for (_, i) in scored {
            let v = state.candidates[i];
            if out.reachable(reach, &v) {
                out.proposal = Some(v);
                return true;
            }
        }
    }
    false
}

/// Proposes the sweep's next view the arm can take; false when the sweep is over.
fn propose_sweep(state: &mut ScanState, reach: &Reachability, out: &mut PlannerOutput) -> bool {
    while state.next_sweep < state.sweep.len() {
        let v = state.sweep[state.next_sweep];
        state.next_sweep += 1;
        if out.reachable(reach, &v) {
            out.proposal = Some(v);
            return true;
        }
        // A sweep view the arm cannot take (counted once as a motion failure) gives way to the
        // first of its alternatives that it can, so the sweep keeps its budget where the
        // region's top or bottom rows are out of the arm's reach; one with none is skipped.
        let standoff_m = state.settings.sweep_standoff_m;
        if let Some(a) = sweep_alternatives(&v, standoff_m).into_iter().find(|a| reach.0.check(a).is_ok()) {
            out.proposal = Some(a);
            return true;
        }
    }
    false
}

/// What the sweep takes in place of its view `v` when the arm cannot take it: the same point
/// seen from `standoff_m` and from the visits' 0.35 m, tilted by 20° either way and turned about
/// the vertical by up to 40° (the [`arm_can_view`] probes' angles), in [`viewing_probes`]' order
/// (tilts before turns), `v` itself left out.
pub fn sweep_alternatives(v: &Viewpoint, standoff_m: f64) -> Vec<Viewpoint> {
    let standoffs_m = [standoff_m, VIEW_PROBE_STANDOFFS_M[0]];
    let mut probes = viewing_probes(&v.target_m, &standoffs_m, &VIEW_PROBE_YAWS_DEG, &VIEW_PROBE_PITCHES_DEG);
    // The first probe is `v`: straight along +x from the sweep's standoff.
    probes.remove(0);
    probes
}

/// Goes on with the current node, or moves to the next one (its ROI, fine grid, constraints and
/// start view); false when nothing is left to visit.
fn visit_next(
    cfg: &TrialConfig,
    view: &CurrentView,
    reach: &Reachability,
    state: &mut ScanState,
    outputs: &mut SupervisorOutputs,
) -> bool {
    if let Some(mut visit) = state.current.take() {
        visit.views = view.index + 1 - visit.first_view;
        let roi = *outputs.perception.grid.roi();
        visit.sigma_m = target_track(&outputs.tracked.tracks(), &roi).map(|t| t.sigma_m());
        let sharp = visit.sigma_m.is_some_and(|s| s <= state.settings.local_sigma_m);
        if !sharp && visit.views <= state.settings.local_views {
            state.current = Some(visit);
            outputs.suspended.0 = false;
            return true;
        }
        visit.end = if sharp { VisitEnd::Sigma } else { VisitEnd::Views };
        state.visits.push(visit);
    }
    let offset = cfg.start_camera_offset_m;
    let visited_radius = cfg.roi_edge_m / 2.0;
    loop {
        let tracks = outputs.tracked.tracks();
        // A track already as sharp as a visit would make it needs no visit.
        let unsettled = state.queued(&tracks, visited_radius);
        let next = next_node(&unsettled, &state.visited_m, visited_radius, &state.region, &view.view.camera_m, &offset)
            .map(|t| (t.mean_m, Some((t.id, t.class(), t.sigma_m()))));
        let next = next.or_else(|| {
            if !state.settings.stem_gaps {
                return None;
            }
            let nodes: Vec<Vector3<f64>> =
                tracks.iter().map(|t| t.mean_m).filter(|m| state.region.contains(m)).collect();
            let band = (state.region.min_m.z, state.region.max_m.z);
            stem_gaps(&nodes, band, STEM_SPACING_BOUNDS_M)
                .into_iter()
                .filter(|g| state.visited_m.iter().all(|v| (v - g).norm() > visited_radius))
                .min_by(|a, b| {
                    let d = |g: &Vector3<f64>| (g + offset - view.view.camera_m).norm();
                    d(a).total_cmp(&d(b))
                })
                .map(|g| (g, None))
        });
        let Some((centre_m, track)) = next else {
            return false;
        };
        state.visited_m.push(centre_m);
        let roi = Roi { centre_m, edge_m: cfg.roi_edge_m };
        let start = Viewpoint::new(centre_m + offset, centre_m);
        let mut visit = NodeVisit {
            track: track.map(|t| t.0),
            class: track.map(|t| t.1),
            roi_centre_m: centre_m.into(),
            first_view: view.index + 1,
            views: 0,
            sigma_m: track.map(|t| t.2),
            end: VisitEnd::Views,
        };
        let spec = match GridSpec::centred(roi.centre_m, Vector3::from(cfg.grid_size_m), cfg.grid_resolution_m) {
            Ok(s) if s.voxel_of(&start.camera_m).is_none() => s,
            Ok(_) => {
                visit.end = VisitEnd::StartInsideGrid;
                state.visits.push(visit);
                continue;
            }
            Err(e) => {
                // The settings were validated at load, so this is no visit's end but a bug's.
                outputs
                    .warnings
                    .write(TrialWarning::Plugin { plugin: "scan", message: format!("no grid at {centre_m:?}: {e}") });
                continue;
            }
        };
        if let Err(failure) = outputs.out.reach(reach, &start) {
            visit.end = VisitEnd::Unreachable(failure);
            state.visits.push(visit);
            continue;
        }
        let started = std::time::Instant::now();
        let mut grid = match VoxelGrid::new(spec, roi, cfg.fusion) {
            Ok(g) => g,
            Err(e) => {
                outputs
                    .warnings
                    .write(TrialWarning::Plugin { plugin: "scan", message: format!("no grid at {centre_m:?}: {e}") });
                continue;
            }
        };
        if let Some(log) = &state.frames {
            if let Err(e) = log.replay_into(&mut grid) {
                outputs.warnings.write(TrialWarning::Plugin {
                    plugin: "scan",
                    message: format!("replay at {centre_m:?} failed: {e}"),
                });
            }
        }
        state.replay_s += started.elapsed().as_secs_f64();
        let previous = std::mem::replace(&mut outputs.perception.grid, grid);
        if state.global_map.is_none() {
            state.global_map = Some(previous);
        }
        let half = Vector3::from(state.settings.local_camera_half_m);
        *outputs.constraints = ViewConstraints::around_start_within(&start, &spec, roi, half);
        outputs.roi_changed.write(RoiChanged { roi });
        outputs.scoring.0 = true;
        outputs.out.proposal = Some(start);
        state.current = Some(visit);
        return true;
    }
}

/// What the scan's evaluation reads besides the map.
#[derive(bevy::ecs::system::SystemParam)]
struct EvaluatedView<'w, 's> {
    trial: Res<'w, Trial>,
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
fn evaluate_scan(
    seen: EvaluatedView,
    mut state: ResMut<ScanState>,
    mut scan_log: ResMut<ScanLog>,
    mut log: ResMut<TrialLog>,
    mut commands: Commands,
    mut exit: MessageWriter<AppExit>,
) {
    let EvaluatedView { trial, truth, view, perception, tracked, visibility, detections, utility } = seen;
    let tracks = tracked.tracks();
    let cfg = &trial.0;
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
        utility: utility.utility.map_or(f64::NAN, |u| u.gain_bits),
        camera_m: view.view.camera_m.into(),
        target_m: view.view.target_m.into(),
        detections: detections.localized.len(),
        target_visible_fraction: f64::NAN,
        motion_failures: log.failures_before_tick(),
        scene_contact_ticks: Some(log.scene_contact_ticks),
        scene_parts_touched: Some(log.scene_parts_touched.len() as u32),
    };
    log.records.push(record);
    if k >= cfg.views || state.finished {
        if let Some(mut visit) = state.current.take() {
            visit.views = k + 1 - visit.first_view;
            visit.sigma_m = track.map(|t| t.sigma_m());
            visit.end = VisitEnd::Budget;
            state.visits.push(visit);
        }
        commands.insert_resource(log.result(cfg, true));
        exit.write(AppExit::Success);
    }
}

/// One reachable node of the plant, judged at the scan's end.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeReport {
    /// Node id in the plant.
    pub node: u32,
    /// Its class.
    pub class: NodeClass,
    /// Height of its junction, metres.
    pub height_m: f64,
    /// Localised within [`DETECTION_RADIUS_M`] with its class.
    pub found: bool,
    /// Distance to the nearest track of its class, metres.
    pub error_m: Option<f64>,
    /// Coverage of its 6 cm cube in % (every frame fused into the cube's own 2 mm grid).
    pub coverage: f64,
    /// Largest visible fraction of the node over the views taken (ground truth).
    pub best_visible: f64,
    /// View at which it was first found, if it was.
    pub found_at_view: Option<usize>,
    /// Whether the arm can view it at all ([`arm_can_view`]; absent in reports written before
    /// the check).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub viewable: Option<bool>,
    /// Whether one of those views has it in the detector's sight ([`arm_can_see`]; absent in
    /// reports written before the check).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub in_sight: Option<bool>,
}

/// A whole scan, judged against the plant's ground truth.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ScanReport {
    /// The settings.
    pub settings: ScanSettings,
    /// Every reachable node.
    pub nodes: Vec<NodeReport>,
    /// Tracks at the end.
    pub tracks: usize,
    /// Tracks that are no node of the plant (no node of their class within 2 cm).
    pub false_tracks: usize,
    /// The local phase's visits, in order.
    pub visits: Vec<NodeVisit>,
    /// Per-view metrics.
    pub views: Vec<ScanViewRecord>,
    /// Bytes of depth and labels kept in the frame log.
    pub frame_log_bytes: usize,
    /// Seconds spent re-fusing the log into the nodes' fine grids (inside the scan's time).
    pub replay_s: f64,
    /// The plant's nodes outside the region (not counted), and how many of them the arm could
    /// view all the same ([`arm_can_view`]; absent in reports written before the check).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outside_region: Option<OutsideRegion>,
}

/// The nodes a scan does not count ([`ScanReport::outside_region`]): those whose junction lies
/// below the region's band, above it, or beside the region within the band.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OutsideRegion {
    /// Below the band.
    pub below: NodeCount,
    /// Above the band.
    pub above: NodeCount,
    /// Within the band, outside the region's x–y extent.
    pub beside: NodeCount,
}

/// Some nodes, and how many of them the arm could view ([`arm_can_view`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct NodeCount {
    /// Nodes.
    pub nodes: usize,
    /// Of those, the ones the arm could view.
    pub viewable: usize,
}

impl ScanReport {
    /// Builds the report from a scan's world once it has ended: matches the tracks to the
    /// plant's nodes and fuses every frame into each reachable node's cube for its coverage.
    pub fn from_world(world: &World) -> Option<Self> {
        let truth = world.get_resource::<Scene>()?;
        let state = world.get_resource::<ScanState>()?;
        let scan_log = world.get_resource::<ScanLog>()?;
        let trial = world.get_resource::<Trial>()?;
        let tracks = nbv_sim::tracks_in(world);
        let all: Vec<(Vector3<f64>, NodeClass)> = truth.nodes.iter().map(|n| (n.position_m, n.class)).collect();
        let reachable: Vec<&NodeTruth> = scan_log.reachable.iter().map(|&id| &truth.nodes[id as usize]).collect();
        let matched = match_nodes(
            &reachable.iter().map(|n| (n.position_m, n.class)).collect::<Vec<_>>(),
            &tracks,
            DETECTION_RADIUS_M,
        );
        let coverage = cube_coverage(state.frames(), &reachable, &trial.0);
        let nodes = reachable
            .iter()
            .zip(&matched)
            .zip(&coverage)
            .zip(&scan_log.best_visible)
            .enumerate()
            .map(|(i, (((n, m), c), b))| NodeReport {
                node: n.id,
                class: n.class,
                height_m: n.position_m.z,
                found: m.found,
                error_m: m.error_m,
                coverage: *c,
                best_visible: *b,
                found_at_view: scan_log.first_found[i],
                viewable: scan_log.viewable.get(i).copied(),
                in_sight: scan_log.in_sight.get(i).copied(),
            })
            .collect();
        Some(Self {
            settings: state.settings,
            nodes,
            tracks: tracks.len(),
            false_tracks: false_tracks(&all, &tracks, DETECTION_RADIUS_M),
            visits: state.visits().cloned().collect(),
            views: scan_log.views.clone(),
            frame_log_bytes: state.frames().map_or(0, |f| f.bytes()),
            replay_s: state.replay_s(),
            outside_region: Some(scan_log.outside),
        })
    }
}

/// Coverage (%) of each node's 6 cm cube: every logged frame fused, in order, into a grid that is
/// just the cube at the trial's resolution (the same voxels and observed bits as the cube of a
/// trial's grid centred on the node: the voxel boundaries coincide and a voxel's observation
/// depends only on the rays that cross it).
fn cube_coverage(frames: Option<&FrameLog>, nodes: &[&nbv_sim::plant::NodeTruth], cfg: &TrialConfig) -> Vec<f64> {
    use rayon::prelude::*;
    let edge = nbv_sim::scene::F1_CUBE_EDGE_M;
    nodes
        .par_iter()
        .map(|n| {
            let Some(frames) = frames else { return 0.0 };
            let roi = Roi { centre_m: n.position_m, edge_m: edge };
            let Ok(spec) = GridSpec::centred(n.position_m, Vector3::repeat(edge), cfg.grid_resolution_m) else {
                return f64::NAN;
            };
            let Ok(mut grid) = VoxelGrid::new(spec, roi, cfg.fusion) else { return f64::NAN };
            match frames.replay_into(&mut grid) {
                Ok(()) => 100.0 * grid.roi_coverage(),
                Err(_) => f64::NAN,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A carrier that can put the camera anywhere below `max_z_m`.
    struct BelowCeiling {
        max_z_m: f64,
    }

    impl nbv_sim::planner::MotionCheck for BelowCeiling {
        fn check(&self, view: &Viewpoint) -> Result<(), nbv_sim::planner::MotionFailure> {
            if view.camera_m.z < self.max_z_m {
                Ok(())
            } else {
                Err(nbv_sim::planner::MotionFailure::Unreachable(nbv_core::motion::Unreachable::JointLimits {
                    solutions: 0,
                }))
            }
        }
    }

    #[test]
    fn a_node_is_viewable_when_some_probe_is_reachable_tilted_ones_included() {
        let reach = Reachability(std::sync::Arc::new(BelowCeiling { max_z_m: 1.5 }));
        let at = |z: f64| Vector3::new(0.65, 0.0, z);
        assert!(arm_can_view(&reach, &at(1.2)), "level probes reach it");
        // Level probes are at 1.6 m, above the ceiling; the one tilted up from 0.45 m below,
        // at 1.6 − 0.45 · sin 20° = 1.446 m, is under it.
        assert!(arm_can_view(&reach, &at(1.6)));
        // Every probe of a node at 1.7 m is at least 1.7 − 0.154 = 1.546 m high.
        assert!(!arm_can_view(&reach, &at(1.7)));
    }

    /// A 4 cm leaf node at 1.2 m behind a plate 0.1 m in front of it (at x = 0.55 m), the plate
    /// spanning y from `plate_y_m.0` to `.1` and 0.6 m of height, if any.
    fn in_sight_behind(plate_y_m: Option<(f64, f64)>, ceiling_m: f64) -> bool {
        use nbv_sim::plant::{MeshData, PartKind};
        let at = Vector3::new(0.65, 0.0, 1.2);
        let cube = MeshData::cuboid(&at, &Vector3::repeat(0.04));
        let plate = plate_y_m.map(|(lo, hi)| {
            MeshData::cuboid(&Vector3::new(0.55, (lo + hi) / 2.0, 1.2), &Vector3::new(0.002, hi - lo, 0.6))
        });
        let parts = std::iter::once((PartKind::LeafNode, Some(0), &cube))
            .chain(plate.as_ref().map(|p| (PartKind::Occluder, None, p)));
        let scene = SceneRaycaster::new(parts).unwrap();
        let reach = Reachability(std::sync::Arc::new(BelowCeiling { max_z_m: ceiling_m }));
        let camera = CameraIntrinsics::realsense_l515();
        arm_can_see(&reach, &node(0, at), &scene, &camera, &SimulatedDetectorParams::default())
    }

    #[test]
    fn a_node_is_in_sight_when_a_probe_the_arm_can_hold_sees_enough_of_it() {
        assert!(in_sight_behind(None, 2.0), "nothing in front");
        assert!(!in_sight_behind(Some((-0.3, 0.3)), 2.0), "a plate hides it from every probe");
        // A plate that hides it from straight in front but not from 40° to the side (those
        // probes' rays pass the plate's plane near y = −0.08 m).
        assert!(in_sight_behind(Some((-0.05, 0.3)), 2.0), "seen past the plate's edge");
        // Nothing in front, but the arm holds no probe: every one is above 1.0 m.
        assert!(!in_sight_behind(None, 1.0), "no probe the arm can hold");
    }

    fn node(id: u32, at: Vector3<f64>) -> nbv_sim::plant::NodeTruth {
        nbv_sim::plant::NodeTruth { id, class: NodeClass::Leaf, position_m: at, branch_start_m: at, part_ids: vec![] }
    }

    #[test]
    fn reachable_nodes_are_those_in_the_arms_band_around_the_stem() {
        let base = Vector3::new(0.65, 0.0, 0.0);
        let (lo, hi) = TARGET_HEIGHT_BAND_M;
        let region = scan_region(&base, 0.3, [lo, hi]);
        let nodes = [
            node(0, Vector3::new(0.65, 0.0, lo - 0.01)), // below the band
            node(1, Vector3::new(0.65, 0.0, lo)),        // on its lower edge
            node(2, Vector3::new(0.66, 0.02, 1.0)),
            node(3, Vector3::new(0.65, 0.0, hi)),        // on its upper edge
            node(4, Vector3::new(0.65, 0.0, hi + 0.01)), // above it
            node(5, Vector3::new(0.65, 0.31, 1.0)),      // beside the region
            node(6, Vector3::new(0.34, 0.0, 1.0)),       // in front of it
        ];
        assert_eq!(reachable_node_ids(&nodes, &region), vec![1, 2, 3]);
        // A taller region takes in the nodes above and below the band, not those beside it.
        let taller = scan_region(&base, 0.3, [lo - 0.05, hi + 0.05]);
        assert_eq!(reachable_node_ids(&nodes, &taller), vec![0, 1, 2, 3, 4]);
        // Reports written before the setting existed read back with the trials' band.
        let mut old = serde_json::to_value(ScanSettings::default()).unwrap();
        old.as_object_mut().unwrap().remove("region_height_m");
        assert_eq!(serde_json::from_value::<ScanSettings>(old).unwrap(), ScanSettings::default());
    }

    #[test]
    fn a_sweep_views_alternatives_look_at_its_point_from_the_two_distances() {
        let target = Vector3::new(0.65, 0.1, 1.7);
        let v = Viewpoint::new(target - Vector3::new(0.45, 0.0, 0.0), target);
        let alternatives = sweep_alternatives(&v, 0.45);
        // 2 distances × 5 turns × 3 tilts, less the view itself.
        assert_eq!(alternatives.len(), 29);
        assert!(alternatives.iter().all(|a| a.camera_m != v.camera_m && a.target_m == target));
        for a in &alternatives {
            let d = (a.target_m - a.camera_m).norm();
            assert!((d - 0.45).abs() < 1e-12 || (d - 0.35).abs() < 1e-12, "{d}");
        }
        // Tilts come first: the first alternative is the camera 20° below the point, looking up.
        let up = alternatives[0].target_m - alternatives[0].camera_m;
        assert!((up.z / up.norm() - 20f64.to_radians().sin()).abs() < 1e-12 && up.y == 0.0, "{up}");
    }

    #[test]
    fn settings_are_checked_field_by_field() {
        assert!(ScanSettings::default().validate().is_ok());
        type Mutation = fn(&mut ScanSettings);
        let nbv = |targets, yaw_deg, stride| GlobalPhase::NextBestView {
            targets,
            yaw_deg,
            stride,
            measure: GainMeasure::VoxelGain,
        };
        assert!(ScanSettings {
            global: GlobalPhase::next_best_view(GainMeasure::VoxelGain),
            ..ScanSettings::default()
        }
        .validate()
        .is_ok());
        let global: [(&str, GlobalPhase); 4] = [
            ("scan.global.targets", nbv(0, 30.0, 16)),
            ("scan.global.yaw_deg", nbv(12, 90.0, 16)),
            ("scan.global.yaw_deg", nbv(12, f64::NAN, 16)),
            ("scan.global.stride", nbv(12, 30.0, 0)),
        ];
        for (field, g) in global {
            let err = ScanSettings { global: g, ..ScanSettings::default() }.validate().unwrap_err().to_string();
            assert!(err.contains(field), "{field}: {err}");
        }
        let cases: [(&str, Mutation); 8] = [
            ("scan.sweep_views", |s| s.sweep_views = 0),
            ("scan.sweep_standoff_m", |s| s.sweep_standoff_m = f64::NAN),
            ("scan.region_half_width_m", |s| s.region_half_width_m = 0.0),
            ("scan.region_height_m", |s| s.region_height_m = [1.0, 1.0]),
            ("scan.region_height_m", |s| s.region_height_m = [-0.1, 1.0]),
            ("scan.region_height_m", |s| s.region_height_m = [0.2, f64::INFINITY]),
            ("scan.local_sigma_m", |s| s.local_sigma_m = -0.001),
            ("scan.local_camera_half_m", |s| s.local_camera_half_m[2] = f64::INFINITY),
        ];
        for (field, mutate) in cases {
            let mut s = ScanSettings::default();
            mutate(&mut s);
            let err = s.validate().unwrap_err().to_string();
            assert!(err.contains(field), "{field}: {err}");
        }
    }

    #[test]
    fn a_scan_needs_a_plant() {
        let config = TrialConfig::occlusion(None);
        let err = prepare_scan(&config, ScanSettings::default()).err().expect("refused").to_string();
        assert!(err.contains("scene") && err.contains("plant"), "{err}");
    }
}
