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
mod detect;
mod evaluate;
mod fuse;
mod motion;
mod plan;
pub mod planner;
pub mod profile;
pub mod registry;
pub mod scene;
mod score;
mod sense;
mod track;
mod trial_log;

pub use nbv_scene::{
    config, detector, planner_spec, plant, plant_file, raster, raycast, sensor, ConfigError, SimError,
};

pub use detect::{DetectPlugin, DetectionsThisView, NodeVisibilityThisView};
pub use evaluate::{EvaluatePlugin, ViewRecord};
pub use fuse::{FusePlugin, Perception};
pub use motion::{
    view_tick, FreeCameraPlugin, MotionPlugin, MoveArrived, MoveInFlight, MoveRefused, MoveRequested, SceneContact,
    ViewTick,
};
pub use plan::PlanPlugin;
pub use score::{GainImageWanted, ScorePlugin, ViewScoring, ViewUtility};
pub use sense::{CurrentView, SensePlugin, SensorCamera, SensorFrame};
pub use track::{tracks_in, TrackPlugin, TrackedNode, TrackedNodes, TrackerSettings};
pub use trial_log::{Refusal, TrialLog, TrialResult, TrialWarning, WarningKind, WarningRecord};

use bevy::app::PluginGroupBuilder;

use config::TrialConfig;
use detector::{Detector, SimulatedDetector, SimulatedDetectorParams};
use planner::ViewConstraints;
use scene::{Scene, SceneTruth};

/// The per-tick stages, run in this order every tick; `Sense` to `Evaluate` only on view ticks.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash, strum::EnumIter)]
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

/// The smallest headless app for one trial of `config`: Bevy's minimal plugins, the
/// simulation, the free camera ([`FreeCameraPlugin`], no arm) and the planner `config.planner`
/// names in `registry`. Run it with [`run_trial`], as a planner crate's own tests do.
pub fn free_camera_trial(config: TrialConfig, registry: &registry::PlannerRegistry) -> Result<App, SimError> {
    let planner = registry.resolve(&config.planner).map_err(SimError::InvalidConfig)?;
    let sim = NbvSimPlugins::new(config)?;
    let mut app = App::new();
    app.add_plugins(MinimalPlugins).add_plugins((sim, FreeCameraPlugin));
    planner.add_to_app(&mut app);
    Ok(app)
}

/// The simulation of one trial, one plugin per stage: [`SensePlugin`], the trial's core (its
/// sets, settings, scene, log and warnings), [`MotionPlugin`], [`FusePlugin`], [`TrackPlugin`],
/// [`DetectPlugin`], [`ScorePlugin`], [`PlanPlugin`] and, unless left out, [`EvaluatePlugin`].
///
/// Add exactly one planner plugin and one carrier ([`FreeCameraPlugin`] or a robot's) besides
/// it: the planner fills [`NbvSet::Plan`], the carrier moves the camera in [`CarrierSystems`].
pub struct NbvSimPlugins {
    config: TrialConfig,
    scene: Arc<SceneTruth>,
    fuse: FusePlugin,
    detect: DetectPlugin,
    trial_evaluation: bool,
}

impl NbvSimPlugins {
    /// Validates the configuration and builds the scene, the map's layout and the detector, so
    /// that bad input fails here, before any app or file exists.
    pub fn new(config: TrialConfig) -> Result<Self, SimError> {
        config.validate()?;
        let truth = SceneTruth::build(&config)?;
        Self::with_scene(config, truth)
    }

    /// Like [`new`](Self::new) on a scene built (and possibly changed) by the caller: a
    /// whole-plant scan replaces the trial's ROI, grid and start view with its own.
    pub fn with_scene(config: TrialConfig, scene: SceneTruth) -> Result<Self, SimError> {
        config.validate()?;
        let fuse = FusePlugin::new(scene.grid, scene.roi, config.fusion)?;
        let detect =
            DetectPlugin { detector: SimulatedDetector::new(config.detector, nbv_core::seed::detector(config.seed))? };
        Ok(Self { config, scene: Arc::new(scene), fuse, detect, trial_evaluation: true })
    }

    /// Leaves out the trial's evaluation ([`EvaluatePlugin`]: per-view metrics around the one
    /// target, and the end of the run after `views` views): a supervisor plugin (the scan's)
    /// evaluates and ends the run instead, and keeps [`TrialLog::records`] for the recorder.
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

impl PluginGroup for NbvSimPlugins {
    fn build(self) -> PluginGroupBuilder {
        let Self { config, scene, fuse, detect, trial_evaluation } = self;
        let core = TrialCorePlugin { config: config.clone(), scene: Scene(scene.clone()) };
        let group = PluginGroupBuilder::start::<Self>()
            .add(SensePlugin {
                intrinsics: config.camera,
                depth_noise: config.depth_noise,
                start_view: scene.start_view,
            })
            .add(core)
            .add(MotionPlugin { constraints: ViewConstraints::around_start(&scene.start_view, &scene.grid, scene.roi) })
            .add(fuse)
            .add(TrackPlugin::default())
            .add(detect)
            .add(ScorePlugin)
            .add(PlanPlugin);
        if trial_evaluation {
            group.add(EvaluatePlugin)
        } else {
            group
        }
    }
}

/// What every stage shares: the schedule's sets, the trial's configuration and settings, its
/// scene, its log and warnings, and the stop signal (the first plugin of [`NbvSimPlugins`]).
pub struct TrialCorePlugin {
    config: TrialConfig,
    scene: Scene,
}

impl Plugin for TrialCorePlugin {
    fn build(&self, app: &mut App) {
        let cfg = self.config.clone();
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
            .insert_resource(self.scene.clone())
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
            .init_resource::<TrialLog>()
            .add_message::<TrialWarning>()
            .add_systems(Startup, scene::spawn_scene.in_set(SceneSpawnSystems))
            .add_systems(First, trial_log::stop_on_signal)
            .add_systems(Update, trial_log::snapshot_counters.in_set(NbvSet::Sense))
            .add_systems(Update, trial_log::collect_warnings.after(NbvSet::Act).before(NbvSet::Evaluate));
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
