//! # nbv_sim
//!
//! Bevy plugins of the gradient-nbv simulation: they run the pure scene, sensor and detector of
//! `nbv_scene` (re-exported here) and the perception of `nbv_core` (fusion and tracking) as
//! systems, evaluate each view, and offer the planner and camera-carrier APIs.
//!
//! Every tick runs the system sets of [`NbvSet`] in this fixed order:
//! move → sense → detect → fuse → track → measure → plan → act → evaluate → record.
//! `Move` runs every tick: the camera's carrier (the free camera, or the arm of `nbv_robot`)
//! advances towards the goal `act` set. The sets from `Sense` to `Evaluate` run only on view
//! ticks, when the camera is at rest ([`view_tick`]); `Record` runs every tick, so a replay
//! shows the arm moving between views. With the free camera every other tick is a view tick.
//! `Record` runs in `PostUpdate`, after Bevy's transform propagation, so recorders read every
//! entity's `GlobalTransform` as of this tick (the plugin adds `TransformPlugin` when the app
//! has none).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use bevy::prelude::*;

pub mod convert;
mod pipeline;
pub mod planner;
pub mod profile;
pub mod registry;
pub mod scene;

pub use nbv_scene::{
    config, detector, planner_spec, plant, plant_file, raster, raycast, sensor, ConfigError, SimError,
};

pub use pipeline::{
    tracks_in, view_tick, CurrentView, DetectionsThisView, GainImageWanted, MoveArrived, MoveInFlight, MoveRefused,
    MoveRequested, NodeVisibilityThisView, Perception, Refusal, SceneContact, SensorCamera, SensorFrame, TrackedNode,
    TrackedNodes, TrackerSettings, TrialLog, TrialResult, TrialWarning, ViewRecord, ViewScoring, ViewTick, ViewUtility,
};

use config::TrialConfig;
use detector::{Detector, SimulatedDetector, SimulatedDetectorParams};
use planner::{PlannerOutput, Reachability, ViewConstraints};
use scene::{Scene, SceneTruth};

/// The per-tick stages, run in this order every tick; `Sense` to `Evaluate` only on view ticks.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NbvSet {
    /// The camera's carrier moves towards the goal (every tick); then the view tick is decided.
    Move,
    /// Render the RGB-D frame from the current view.
    Sense,
    /// Detect nodes and localise them in 3D.
    Detect,
    /// Fuse depth and semantics into the voxel grid.
    Fuse,
    /// Update the node tracker.
    Track,
    /// Compute the view's metrics (a trial's), before planning: a planner driven from outside
    /// (the Python package's) sees view k's metrics when it chooses view k + 1.
    Measure,
    /// Planner plugins propose the next view.
    Plan,
    /// Check the proposal and hand it to the camera's carrier as the goal.
    Act,
    /// End the trial after its last view (a supervisor, the scan's, evaluates its views here).
    Evaluate,
    /// Stream the tick to recorders (in `PostUpdate`, after `TransformSystems::Propagate`).
    Record,
}

/// The trial's configuration as written (a resource): what its result and its recording keep,
/// and what a driver from outside is shown. The stages read their own settings instead: the
/// camera entity's [`SensorCamera`], [`ViewBudget`], [`TrialSeed`], [`UtilitySettings`],
/// [`MapLayout`], [`DetectorSettings`] and [`RunningPlanner`].
#[derive(Resource, Clone, Debug)]
pub struct Trial(pub TrialConfig);

/// How many views the trial takes after view 0: planning stops, and the trial ends, at the last.
#[derive(Resource, Clone, Copy, Debug, PartialEq, Eq)]
pub struct ViewBudget(pub usize);

/// The trial's seed, from which each of its random streams derives ([`nbv_core::seed`]).
#[derive(Resource, Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrialSeed(pub u64);

/// The utility's settings, with which the view scoring and the planners evaluate views.
#[derive(Resource, Clone, Copy, Debug, PartialEq)]
pub struct UtilitySettings(pub nbv_core::utility::UtilityConfig);

/// How a map is laid out around an ROI, and view 0 with it: what the trial's map was built
/// from, and what a whole-plant scan builds each node's map from.
#[derive(Resource, Clone, Copy, Debug, PartialEq)]
pub struct MapLayout {
    /// The voxel grid's extent, metres.
    pub grid_size_m: [f64; 3],
    /// The voxel edge, metres.
    pub grid_resolution_m: f64,
    /// The ROI cube's edge, metres.
    pub roi_edge_m: f64,
    /// The fusion's parameters.
    pub fusion: nbv_core::grid::FusionParams,
    /// View 0's camera from the ROI's centre, metres.
    pub start_camera_offset_m: nalgebra::Vector3<f64>,
}

/// The simulated detector's parameters: what it takes to detect a node (a scan's reachability
/// asks the same of the arm's views).
#[derive(Resource, Clone, Copy, Debug, PartialEq)]
pub struct DetectorSettings(pub SimulatedDetectorParams);

/// The planner the trial runs, by its registered name: the warnings name it.
#[derive(Resource, Clone, Debug, PartialEq, Eq)]
pub struct RunningPlanner(pub String);

/// The node detector in use.
#[derive(Resource)]
pub struct ActiveDetector(pub Box<dyn Detector>);

/// Set from outside (for example by a Ctrl-C handler) to end the trial cleanly after this tick.
#[derive(Resource, Clone, Default)]
pub struct StopSignal(pub Arc<AtomicBool>);

impl StopSignal {
    /// True once a stop was requested.
    pub fn requested(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// Drives `app` tick by tick (`app.update()`) until the trial ends, then takes its
/// [`TrialResult`] from the world. The app stays alive, so its world can still be read.
pub fn run_trial(app: &mut App) -> (AppExit, Option<TrialResult>) {
    while app.plugins_state() == bevy::app::PluginsState::Adding {
        bevy::tasks::tick_global_task_pools_on_main_thread();
    }
    app.finish();
    app.cleanup();
    let exit = loop {
        app.update();
        if let Some(exit) = app.should_exit() {
            break exit;
        }
    };
    (exit, app.world_mut().remove_resource::<TrialResult>())
}

/// The free camera as the camera's carrier: it jumps straight to each requested viewpoint in
/// one tick (no reach limits, no collisions). Add it, or a robot's carrier plugin that answers
/// [`MoveRequested`] with [`MoveArrived`] or [`MoveRefused`] (as `nbv_robot::ArmPlugin` does),
/// beside [`NbvSimPlugin`]: exactly one carrier per trial. A carrier also places the camera
/// entity ([`SensorCamera`]): the free camera writes its `Transform` at each view it reaches;
/// the arm parents it to its optical frame, so it rides along between views.
pub struct FreeCameraPlugin;

impl Plugin for FreeCameraPlugin {
    fn build(&self, app: &mut App) {
        // The free camera has no parent: its `Transform` is its pose in the world, put at each
        // view it reaches (a robot's carrier parents the camera to its optical frame instead).
        app.add_systems(Update, pipeline::teleport_camera.in_set(NbvSet::Move).in_set(CarrierSystems))
            .add_systems(Update, pipeline::place_camera.in_set(NbvSet::Move).after(pipeline::complete_move));
    }
}

/// The simulation: scene, sensor, detector, perception, motion and evaluation for one trial.
///
/// Add exactly one planner plugin and one carrier ([`FreeCameraPlugin`] or a robot's) besides
/// it: the planner fills [`NbvSet::Plan`], the carrier moves the camera in [`CarrierSystems`].
pub struct NbvSimPlugin {
    config: TrialConfig,
    scene: Arc<SceneTruth>,
    trial_evaluation: bool,
}

impl NbvSimPlugin {
    /// Validates the configuration and builds the scene, so that bad input fails here, before
    /// any app or file exists.
    pub fn new(config: TrialConfig) -> Result<Self, SimError> {
        config.validate()?;
        let truth = SceneTruth::build(&config)?;
        Ok(Self { config, scene: Arc::new(truth), trial_evaluation: true })
    }

    /// Like [`new`](Self::new) on a scene built (and possibly changed) by the caller: a
    /// whole-plant scan replaces the trial's ROI, grid and start view with its own.
    pub fn with_scene(config: TrialConfig, scene: SceneTruth) -> Result<Self, SimError> {
        config.validate()?;
        Ok(Self { config, scene: Arc::new(scene), trial_evaluation: true })
    }

    /// Leaves out the trial's evaluation (per-view metrics around the one target, and the end
    /// of the run after `views` views): a supervisor plugin (the scan's) evaluates and ends
    /// the run instead, and keeps [`TrialLog::records`] for the recorder.
    pub fn without_trial_evaluation(mut self) -> Self {
        self.trial_evaluation = false;
        self
    }

    /// The validated configuration.
    pub fn config(&self) -> &TrialConfig {
        &self.config
    }

    /// The scene built for the trial, so that other plugins can be set up from it (the arm's
    /// collision world, for one).
    pub fn scene(&self) -> &SceneTruth {
        &self.scene
    }
}

impl Plugin for NbvSimPlugin {
    fn build(&self, app: &mut App) {
        let cfg = self.config.clone();
        let truth = Scene(self.scene.clone());
        let grid = nbv_core::grid::VoxelGrid::new(truth.grid, truth.roi, cfg.fusion).expect("valid grid");
        let constraints = ViewConstraints::around_start(&truth.start_view, &truth.grid, truth.roi);
        let detector =
            SimulatedDetector::new(cfg.detector, nbv_core::seed::detector(cfg.seed)).expect("validated detector");
        app.world_mut().spawn(pipeline::camera_at_start(cfg.camera, cfg.depth_noise, truth.start_view));
        if !app.is_plugin_added::<TransformPlugin>() {
            app.add_plugins(TransformPlugin);
        }
        // A view's stages, in order; they run only on view ticks, after the carrier's move.
        let view_stages = (
            NbvSet::Sense,
            NbvSet::Detect,
            NbvSet::Fuse,
            NbvSet::Track,
            NbvSet::Measure,
            NbvSet::Plan,
            NbvSet::Act,
            NbvSet::Evaluate,
        );
        app.configure_sets(Update, (NbvSet::Move, view_stages.chain().run_if(view_tick)).chain())
            .configure_sets(PostUpdate, NbvSet::Record.after(bevy::transform::TransformSystems::Propagate))
            .insert_resource(constraints)
            .insert_resource(Perception { grid })
            .init_resource::<TrackerSettings>()
            .insert_resource(ActiveDetector(Box::new(detector)))
            .insert_resource(truth)
            .insert_resource(ViewBudget(cfg.views))
            .insert_resource(TrialSeed(cfg.seed))
            .insert_resource(UtilitySettings(cfg.utility))
            .insert_resource(MapLayout {
                grid_size_m: cfg.grid_size_m,
                grid_resolution_m: cfg.grid_resolution_m,
                roi_edge_m: cfg.roi_edge_m,
                fusion: cfg.fusion,
                start_camera_offset_m: cfg.start_camera_offset_m,
            })
            .insert_resource(DetectorSettings(cfg.detector))
            .insert_resource(RunningPlanner(cfg.planner.name.clone()))
            .insert_resource(Trial(cfg))
            .init_resource::<StopSignal>()
            .init_resource::<SensorFrame>()
            .init_resource::<DetectionsThisView>()
            .init_resource::<ViewUtility>()
            .init_resource::<GainImageWanted>()
            .init_resource::<ViewScoring>()
            .init_resource::<planner::ScoredMeasure>()
            .init_resource::<pipeline::NodeVisibilityThisView>()
            .init_resource::<PlannerOutput>()
            .init_resource::<planner::PlannerSuspended>()
            .add_message::<planner::RoiChanged>()
            .init_resource::<TrialLog>()
            .init_resource::<MoveInFlight>()
            .add_message::<MoveRequested>()
            .add_message::<MoveArrived>()
            .add_message::<MoveRefused>()
            .add_message::<TrialWarning>()
            .add_message::<SceneContact>()
            .insert_resource(ViewTick(true))
            .init_resource::<Reachability>()
            .add_systems(Startup, scene::spawn_scene.in_set(SceneSpawnSystems))
            .add_systems(First, pipeline::stop_on_signal)
            .add_systems(Update, (pipeline::snapshot_counters, pipeline::sense).in_set(NbvSet::Sense))
            .add_systems(Update, (pipeline::measure_visibility, pipeline::detect).chain().in_set(NbvSet::Detect))
            .add_systems(Update, (pipeline::score_view, pipeline::fuse).chain().in_set(NbvSet::Fuse))
            .add_systems(Update, pipeline::track.in_set(NbvSet::Track))
            .configure_sets(Update, SupervisorSystems.in_set(NbvSet::Plan).before(PlannerSystems))
            .add_systems(Update, pipeline::clear_planner_output.in_set(NbvSet::Plan).before(SupervisorSystems))
            .add_systems(Update, pipeline::act.in_set(NbvSet::Act))
            .add_systems(
                Update,
                (pipeline::complete_move, pipeline::decide_view_tick)
                    .chain()
                    .in_set(NbvSet::Move)
                    .after(CarrierSystems),
            )
            .add_systems(Update, pipeline::count_scene_contacts.in_set(NbvSet::Move).after(CarrierSystems))
            .add_systems(Update, pipeline::collect_warnings.after(NbvSet::Act).before(NbvSet::Evaluate));
        if self.trial_evaluation {
            app.add_systems(Update, pipeline::measure_view.in_set(NbvSet::Measure))
                .add_systems(Update, pipeline::end_trial.in_set(NbvSet::Evaluate));
        }
    }
}

/// The start-up set that spawns the scene's part and node entities. A plugin whose entities
/// meet the parts' (the arm's links: rapier pairs colliders in the order they were made, and
/// parry's test of a grazing pair can depend on that order) spawns them after it, so that the
/// world is built in one order whatever other start-up systems there are.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SceneSpawnSystems;

/// Camera carriers' motion systems go in this set (inside [`NbvSet::Move`]), before the view
/// tick is decided.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CarrierSystems;

/// A supervisor's systems go in this set (inside [`NbvSet::Plan`], after the planner output is
/// reset and before [`PlannerSystems`]): a whole-plant scan there picks the next node, swaps the
/// ROI and, on the views it plans itself, proposes and sets [`planner::PlannerSuspended`].
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SupervisorSystems;

/// Planner systems go in this set (inside [`NbvSet::Plan`]) so they run after the output reset.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PlannerSystems;
