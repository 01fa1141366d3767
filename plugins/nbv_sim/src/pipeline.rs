//! The per-tick systems and the resources they share.

use bevy::prelude::*;
use serde::{Deserialize, Serialize};

use nbv_core::camera::Viewpoint;
use nbv_core::detection::{label_image, localize_mask, InstanceMask};
use nbv_core::fusion::fuse_depth;
use nbv_core::grid::VoxelGrid;
use nbv_core::metrics::{node_detected, reconstruction_f1};
use nbv_core::motion::MotionFailure;
use nbv_core::tracker::{update_tracks, Detection3d, Track, TrackerParams};
use nbv_core::utility::{GainImage, Utility, UtilityRequest};
use nbv_core::CoreError;

use crate::config::TrialConfig;
use crate::detector::{node_visibility, DetectorInput, NodeVisibility};
use crate::planner::{target_track, PlannerOutput, ScoredMeasure, ViewConstraints};
use crate::scene::{Scene, F1_CUBE_EDGE_M};
use crate::sensor::{render_frame, RgbdFrame};
use crate::{ActiveDetector, RunningPlanner, StopSignal, Trial, TrialSeed, UtilitySettings, ViewBudget};

/// Minimum masked pixels with depth to localise a detection.
const MIN_LOCALIZE_POINTS: usize = 20;
/// A target counts as detected within this distance of the truth (paper: 2 cm).
const DETECTION_RADIUS_M: f64 = 0.02;

/// The camera's view, ξ_k and k: a component of the one [`SensorCamera`] entity, whose
/// `Transform` follows it. Systems read it with `Single<&CurrentView>`.
#[derive(Component, Clone, Copy, Debug)]
pub struct CurrentView {
    /// The viewpoint ξ_k.
    pub view: Viewpoint,
    /// The view index k (0 is the predefined start view).
    pub index: usize,
}

/// The camera's carrier touches scene parts this tick: the arm's links against the part
/// entities' colliders (sent by the carrier, at most once per tick; the free camera never does).
#[derive(Message, Debug, Clone, PartialEq, Eq)]
pub struct SceneContact {
    /// The touched parts' indices ([`crate::scene::ScenePart::index`]), ascending.
    pub parts: Vec<u32>,
}

/// Counts the ticks in which the carrier touched the scene and the parts it touched (one system
/// owns the counts).
pub(crate) fn count_scene_contacts(mut contacts: MessageReader<SceneContact>, mut log: ResMut<TrialLog>) {
    let mut touched = false;
    for contact in contacts.read() {
        touched = true;
        log.scene_parts_touched.extend(&contact.parts);
    }
    log.scene_contact_ticks += touched as u32;
}

/// `act` asks the camera's carrier to take the camera to the next view (a message; exactly one
/// per planned view, the current view itself when the camera is to stay).
#[derive(Message, Debug, Clone, Copy)]
pub struct MoveRequested {
    /// The viewpoint to reach.
    pub goal: Viewpoint,
}

/// The carrier has brought the camera to the requested view.
#[derive(Message, Debug, Clone, Copy)]
pub struct MoveArrived {
    /// The viewpoint reached.
    pub reached: Viewpoint,
    /// Length of the camera's path, metres.
    pub path_m: f64,
}

/// The carrier cannot take the camera to the requested view; the camera stays where it is.
#[derive(Message, Debug, Clone)]
pub struct MoveRefused {
    /// Why: out of reach, a collision on the way, or a malformed request.
    pub reason: crate::planner::MotionFailure,
}

/// True from a [`MoveRequested`] until its [`MoveArrived`] or [`MoveRefused`] is applied: no view
/// is taken while the camera moves (owned by the sim's motion systems).
#[derive(Resource, Default, Debug, Clone, Copy)]
pub struct MoveInFlight(pub bool);

/// True on ticks where a view is taken (the camera is at rest); decided at the end of
/// [`crate::NbvSet::Move`] and constant for the rest of the tick.
#[derive(Resource, Default, Debug, Clone, Copy)]
pub struct ViewTick(pub bool);

/// Run condition: a view is taken this tick.
pub fn view_tick(tick: Res<ViewTick>) -> bool {
    tick.0
}

/// The frame rendered this tick.
#[derive(Resource, Default)]
pub struct SensorFrame(pub Option<RgbdFrame>);

/// This tick's detections: masks, their 3D estimates and the tracks they joined.
#[derive(Resource, Default, Debug, Clone)]
pub struct DetectionsThisView {
    /// Instance masks from the detector.
    pub masks: Vec<InstanceMask>,
    /// 3D estimates, one per localisable mask.
    pub localized: Vec<Detection3d>,
    /// Track id of each 3D estimate.
    pub track_ids: Vec<u32>,
}

/// The map: the 4D voxel grid. (The node tracker's tracks are entities, [`TrackedNode`].)
#[derive(Resource)]
pub struct Perception {
    /// The 4D voxel grid.
    pub grid: VoxelGrid,
}

/// The node tracker's settings: its gate, distance cap and measurement noise.
#[derive(Resource, Debug, Clone, Copy, Default)]
pub struct TrackerSettings(pub TrackerParams);

/// The tracked nodes, read as the tracker's tracks: what planners, the scan, the evaluation and
/// the recorder read ([`TrackedNode`] entities, the one copy of each track).
#[derive(bevy::ecs::system::SystemParam)]
pub struct TrackedNodes<'w, 's> {
    nodes: Query<'w, 's, &'static TrackedNode>,
}

impl TrackedNodes<'_, '_> {
    /// Every track, in id order (the order they started).
    pub fn tracks(&self) -> Vec<&Track> {
        sorted_tracks(self.nodes.iter())
    }
}

/// The tracks of a world's [`TrackedNode`] entities, in id order (for code holding the world,
/// such as a scan's report once the app has run).
pub fn tracks_in(world: &World) -> Vec<&Track> {
    match world.try_query::<&TrackedNode>() {
        Some(mut query) => sorted_tracks(query.iter(world)),
        None => Vec::new(),
    }
}

fn sorted_tracks<'a>(nodes: impl Iterator<Item = &'a TrackedNode>) -> Vec<&'a Track> {
    let mut tracks: Vec<&Track> = nodes.map(|n| &n.0).collect();
    tracks.sort_by_key(|t| t.id);
    tracks
}

/// Every node's true visibility in this view's frame (pixels seen and unoccluded), measured once
/// and shared by the simulated detector and the evaluation.
#[derive(Resource, Default, Debug, Clone)]
pub struct NodeVisibilityThisView(pub Vec<NodeVisibility>);

/// Whether [`ViewUtility`] carries the view's gain image. Computing it costs the voxel gain a
/// second march of every ray, so it is off unless something shows it: the Rerun recorder
/// turns it on when it logs images.
#[derive(Resource, Default, Clone, Copy, Debug, PartialEq, Eq)]
pub struct GainImageWanted(pub bool);

/// Whether each view's utility is scored ([`ViewUtility`]); a supervisor turns it off for views
/// no planner chose, on maps where it would cost more than the view (a scan's sweep, whose
/// "ROI" is the whole region).
#[derive(Resource, Clone, Copy, Debug, PartialEq, Eq)]
pub struct ViewScoring(pub bool);

impl Default for ViewScoring {
    fn default() -> Self {
        Self(true)
    }
}

/// The utility of the view taken in the planner's measure (I_s or G, evaluated on the map
/// before its frame was fused) and, when [`GainImageWanted`], its gain image.
#[derive(Resource, Default)]
pub struct ViewUtility {
    /// The utility's value, when evaluated (its `gradient` is not computed: zeros).
    pub utility: Option<Utility>,
    /// Per-ray gain image.
    pub gain_image: Option<GainImage>,
    /// The value is the planner's own evaluation of this view, not a second one (see
    /// [`PlannerOutput::evaluated`]).
    pub from_planner: bool,
}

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
    /// I_s of this view in bits, evaluated before fusing its frame.
    pub utility: f64,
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
    fn refused(&mut self, view: usize, planner: &str, reason: Refusal) -> TrialWarning {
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

fn result_of(trial: &TrialConfig, log: &TrialLog, completed: bool) -> TrialResult {
    TrialResult { trial: trial.clone(), views: log.records.clone(), warnings: log.warnings.clone(), completed }
}

pub(crate) fn sense(
    seed: Res<TrialSeed>,
    truth: Res<Scene>,
    camera: Single<(&SensorCamera, &CurrentView)>,
    mut frame: ResMut<SensorFrame>,
) {
    let (sensor, view) = *camera;
    frame.0 = Some(render_frame(
        &truth.raycaster,
        &sensor.intrinsics,
        &view.view.pose(),
        &sensor.depth_noise,
        nbv_core::seed::depth_noise_frame(seed.0, view.index as u64),
    ));
}

/// Measures every node's visibility in the frame just sensed.
pub(crate) fn measure_visibility(
    sensor: Single<&SensorCamera>,
    truth: Res<Scene>,
    frame: Res<SensorFrame>,
    mut visibility: ResMut<NodeVisibilityThisView>,
) {
    visibility.0 = frame.0.as_ref().map_or_else(Vec::new, |f| node_visibility(f, &sensor.intrinsics, &truth.raycaster));
}

/// What a detector looks at in a view: the scene, the camera and its view, its frame and the
/// nodes' visibility in it.
#[derive(bevy::ecs::system::SystemParam)]
pub(crate) struct SensedView<'w, 's> {
    truth: Res<'w, Scene>,
    camera: Single<'w, 's, (&'static SensorCamera, &'static CurrentView)>,
    frame: Res<'w, SensorFrame>,
    visibility: Res<'w, NodeVisibilityThisView>,
}

pub(crate) fn detect(
    sensed: SensedView,
    mut detector: ResMut<ActiveDetector>,
    mut out: ResMut<DetectionsThisView>,
    mut warnings: MessageWriter<TrialWarning>,
) {
    let SensedView { truth, camera, frame, visibility } = sensed;
    let Some(frame) = frame.0.as_ref() else { return };
    let (sensor, view) = *camera;
    let input = DetectorInput {
        frame,
        intrinsics: &sensor.intrinsics,
        scene: &truth.raycaster,
        visibility: &visibility.0,
        frame_index: view.index as u64,
    };
    let masks = match detector.0.detect(&input) {
        Ok(m) => m,
        Err(e) => {
            warnings.write(TrialWarning::Detector {
                view: view.index,
                detector: detector.0.name().to_owned(),
                error: e,
            });
            Vec::new()
        }
    };
    let localized = masks
        .iter()
        .filter_map(|m| localize_mask(m, &frame.depth, &sensor.intrinsics, &frame.pose, MIN_LOCALIZE_POINTS))
        .collect();
    *out = DetectionsThisView { masks, localized, track_ids: Vec::new() };
}

/// The planners' counters as they stand when this view is taken (its record's totals).
pub(crate) fn snapshot_counters(mut log: ResMut<TrialLog>) {
    log.calls_before_tick = log.utility_calls;
    log.failures_before_tick = log.motion_failures;
}

/// How views are scored: whether at all, in which measure, with or without the gain image.
#[derive(bevy::ecs::system::SystemParam)]
pub(crate) struct ScoringChoice<'w> {
    scoring: Res<'w, ViewScoring>,
    measure: Res<'w, ScoredMeasure>,
    image_wanted: Res<'w, GainImageWanted>,
}

/// The utility of the view being taken, in the planner's measure ([`ScoredMeasure`]), on the
/// map before its frame is fused: for the record and the gain image (not a planner call, so
/// not counted). Taken from the planner's evaluations of the last tick when one of them was
/// this request ([`PlannerOutput::evaluated`]).
pub(crate) fn score_view(
    settings: Res<UtilitySettings>,
    camera: Single<(&SensorCamera, &CurrentView)>,
    perception: Res<Perception>,
    choice: ScoringChoice,
    planner: Res<PlannerOutput>,
    mut utility: ResMut<ViewUtility>,
    mut warnings: MessageWriter<TrialWarning>,
) {
    let ScoringChoice { scoring, measure, image_wanted } = choice;
    if !scoring.0 {
        *utility = ViewUtility::default();
        return;
    }
    let (sensor, view) = *camera;
    let request = UtilityRequest::new(&perception.grid, &sensor.intrinsics, &view.view, &settings.0)
        .with_measure(measure.0)
        .value_only();
    // The value is the same bits with or without the image (the image is a pass of its own).
    let request = if image_wanted.0 { request.with_gain_image() } else { request };
    // A planner that ranked candidates by value has usually evaluated this very view on this
    // very map (the carrier arrives at the proposal exactly, and nothing is fused between the
    // plan and this score): its result is this one's, bit for bit.
    if let Some(u) = planner.evaluated(&request.key()) {
        *utility = ViewUtility { utility: Some(*u), gain_image: None, from_planner: true };
        return;
    }
    *utility = match request.evaluate() {
        Ok(e) => ViewUtility { utility: Some(e.utility), gain_image: e.gain_image, from_planner: false },
        Err(e) => {
            warnings.write(TrialWarning::Utility { view: view.index, error: e });
            ViewUtility::default()
        }
    };
}

pub(crate) fn fuse(
    camera: Single<(&SensorCamera, &CurrentView)>,
    frame: Res<SensorFrame>,
    detections: Res<DetectionsThisView>,
    mut perception: ResMut<Perception>,
    mut warnings: MessageWriter<TrialWarning>,
) {
    let Some(frame) = frame.0.as_ref() else { return };
    let (sensor, view) = *camera;
    let labels = label_image(sensor.intrinsics.pixel_count(), &detections.masks);
    let started = std::time::Instant::now();
    match fuse_depth(&mut perception.grid, &sensor.intrinsics, &frame.pose, &frame.depth, Some(&labels)) {
        Ok(stats) => debug!("view {}: fused in {:.1} ms: {stats:?}", view.index, started.elapsed().as_secs_f64() * 1e3),
        Err(e) => {
            warnings.write(TrialWarning::Fusion { view: view.index, error: e });
        }
    }
}

/// Runs the node tracker on this view's detections over the [`TrackedNode`] entities: fuses
/// the detections into the tracks they join and spawns an entity for each track that starts.
/// This system owns the entities; the tracker never ends a track, so none is despawned.
pub(crate) fn track(
    settings: Res<TrackerSettings>,
    mut detections: ResMut<DetectionsThisView>,
    mut nodes: Query<&mut TrackedNode>,
    mut commands: Commands,
    mut warnings: MessageWriter<TrialWarning>,
) {
    let mut tracks: Vec<&mut Track> = nodes.iter_mut().map(|n| &mut n.into_inner().0).collect();
    tracks.sort_by_key(|t| t.id);
    match update_tracks(&settings.0, &mut tracks, &detections.localized) {
        Ok((ids, started)) => {
            detections.track_ids = ids;
            for track in started {
                commands.spawn((Name::new(format!("track {}", track.id)), TrackedNode(track)));
            }
        }
        Err(e) => {
            warnings.write(TrialWarning::Tracker(e));
        }
    }
}

/// A tracked node: the one copy of a track of the node tracker, owned by the track stage,
/// which spawns it when the track starts and fuses every detection that joins it.
#[derive(Component, Debug, Clone)]
pub struct TrackedNode(pub nbv_core::tracker::Track);

/// The RGB-D camera: an entity whose `Transform` is the optical frame's pose (x right, y down,
/// z forward) at the current view. Its intrinsics and depth noise (the trial's, at spawn) are
/// the ones every stage renders, detects, scores, fuses and plans with: systems read them here.
#[derive(Component, Debug, Clone, Copy)]
pub struct SensorCamera {
    /// Pinhole intrinsics and depth range.
    pub intrinsics: nbv_core::camera::CameraIntrinsics,
    /// The depth image's noise model.
    pub depth_noise: crate::sensor::DepthNoise,
}

/// The camera entity at the start view: the sensor, its view and its pose.
pub(crate) fn camera_at_start(
    intrinsics: nbv_core::camera::CameraIntrinsics,
    depth_noise: crate::sensor::DepthNoise,
    start: Viewpoint,
) -> impl Bundle {
    (
        Name::new("camera"),
        SensorCamera { intrinsics, depth_noise },
        CurrentView { view: start, index: 0 },
        crate::convert::to_transform(&start.pose()),
    )
}

/// Puts the camera entity's `Transform` at its view once a move completes.
pub(crate) fn place_camera(mut camera: Query<(&CurrentView, &mut Transform), Changed<CurrentView>>) {
    for (view, mut t) in &mut camera {
        *t = crate::convert::to_transform(&view.view.pose());
    }
}

pub(crate) fn clear_planner_output(mut out: ResMut<PlannerOutput>) {
    *out = PlannerOutput::default();
}

/// What `act` sends: the move request to the carrier (and the flag that one is in flight), and
/// a warning when the proposal breaks the constraints.
#[derive(bevy::ecs::system::SystemParam)]
pub(crate) struct ActOutputs<'w> {
    requests: MessageWriter<'w, MoveRequested>,
    in_flight: ResMut<'w, MoveInFlight>,
    warnings: MessageWriter<'w, TrialWarning>,
}

/// Asks the camera's carrier for the planner's proposal after checking it against the
/// constraints; a proposal outside them is reported, counted, and the camera stays.
pub(crate) fn act(
    budget: Res<ViewBudget>,
    planner_name: Res<RunningPlanner>,
    constraints: Res<ViewConstraints>,
    planner: Res<PlannerOutput>,
    view: Single<&CurrentView>,
    mut log: ResMut<TrialLog>,
    mut out: ActOutputs,
) {
    log.utility_calls += planner.utility_calls;
    log.motion_failures += planner.motion_failures;
    if view.index >= budget.0 {
        return;
    }
    // The planner should have asked the constraints and the carrier already; a refusal here is
    // its mistake, counted once. The carrier's own answer comes back as a message.
    let next = match planner.proposal {
        Some(p) => match constraints.check(&p) {
            Ok(()) => p,
            Err(e) => {
                out.warnings.write(log.refused(view.index + 1, &planner_name.0, Refusal::Constraints(e)));
                view.view
            }
        },
        None => view.view,
    };
    out.requests.write(MoveRequested { goal: next });
    out.in_flight.0 = true;
}

/// Applies the carrier's answer: the camera is at the reached view (the view index advances)
/// after travelling its path, or, refused, stays where it is (the index advances too: the view
/// is taken again) and the refusal is counted.
pub(crate) fn complete_move(
    planner_name: Res<RunningPlanner>,
    mut arrivals: MessageReader<MoveArrived>,
    mut refusals: MessageReader<MoveRefused>,
    mut view: Single<&mut CurrentView>,
    mut in_flight: ResMut<MoveInFlight>,
    mut log: ResMut<TrialLog>,
    mut warnings: MessageWriter<TrialWarning>,
) {
    for a in arrivals.read() {
        view.view = a.reached;
        view.index += 1;
        log.camera_path_m += a.path_m;
        in_flight.0 = false;
    }
    for r in refusals.read() {
        warnings.write(log.refused(view.index + 1, &planner_name.0, Refusal::Carrier(r.reason.clone())));
        view.index += 1;
        in_flight.0 = false;
    }
}

/// The free camera's move: straight to the goal in one tick.
pub(crate) fn teleport_camera(
    view: Single<&CurrentView>,
    mut requests: MessageReader<MoveRequested>,
    mut arrivals: MessageWriter<MoveArrived>,
) {
    for r in requests.read() {
        arrivals.write(MoveArrived { reached: r.goal, path_m: (r.goal.camera_m - view.view.camera_m).norm() });
    }
}

/// Decides whether this tick takes a view (the camera is at rest).
pub(crate) fn decide_view_tick(in_flight: Res<MoveInFlight>, mut tick: ResMut<ViewTick>) {
    tick.0 = !in_flight.0;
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
        utility_calls: log.calls_before_tick,
        trajectory_m: log.camera_path_m,
        target_detected: detected,
        target_sigma_m: track.map(|t| t.sigma_m()),
        utility: utility.utility.map_or(f64::NAN, |u| u.gain_bits),
        camera_m: sensed.camera_m.into(),
        target_m: sensed.target_m.into(),
        detections: detections.localized.len(),
        target_visible_fraction: visible,
        motion_failures: log.failures_before_tick,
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
        commands.insert_resource(result_of(&trial.0, &log, true));
        exit.write(AppExit::Success);
    }
}
