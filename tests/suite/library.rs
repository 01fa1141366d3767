//! The app as a library, in-process: a trial prepared through `nbv_lab` gives the binary's
//! numbers bit for bit, another crate can add its own systems beside the trial's plugins, and
//! a planner of another crate runs through the registry as the app's own do.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use bevy::prelude::*;
use nbv_lab::planners::PlannerRegistryExt;
use nbv_lab::trial::{self, RecordTarget, RunOptions};
use nbv_sim::config::TrialConfig;
use nbv_sim::{CurrentView, NbvSet};

use crate::common;

/// The app's planner called `name`, with its defaults.
fn default_spec(name: &str) -> nbv_sim::config::PlannerSpec {
    nbv_lab::planners::builtin().default_spec(name)
}

fn small_trial() -> TrialConfig {
    let mut config = TrialConfig::default_plant();
    config.views = 2;
    config.planner = default_spec("gradient");
    config
}

fn options() -> RunOptions {
    RunOptions { record: RecordTarget::None, log_images: false, with_logging: false, single_threaded: true }
}

#[test]
fn a_trial_run_in_process_gives_the_binarys_numbers() {
    let config = small_trial();
    let result = trial::prepare(config.clone(), &options(), Arc::new(AtomicBool::new(false))).unwrap().run().unwrap();
    assert_eq!(result.views.len(), 3);
    assert!(result.completed);

    let dir = common::scratch_dir("library");
    let (config_path, metrics_path) = (dir.join("trial.json"), dir.join("m.json"));
    std::fs::write(&config_path, serde_json::to_string(&config).unwrap()).unwrap();
    let out = common::run(&[
        "run",
        "--config",
        config_path.to_str().unwrap(),
        "--no-record",
        "--metrics",
        metrics_path.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let from_binary = common::metrics(&metrics_path);
    assert_eq!(from_binary["views"], serde_json::to_value(&result.views).unwrap());
}

/// Counts the views a trial planned, as a user's instrument would.
#[derive(Resource, Default)]
struct ViewsSeen(Vec<usize>);

fn note_view(
    view: Single<&CurrentView, Changed<CurrentView>>,
    mut seen: ResMut<ViewsSeen>,
    mut warnings: MessageWriter<nbv_sim::TrialWarning>,
) {
    if seen.0.last() != Some(&view.index) {
        seen.0.push(view.index);
        warnings
            .write(nbv_sim::TrialWarning::Plugin { plugin: "instrument", message: format!("saw view {}", view.index) });
    }
}

#[test]
fn a_plugin_of_another_crate_runs_beside_the_trial() {
    let mut prepared = trial::prepare(small_trial(), &options(), Arc::new(AtomicBool::new(false))).unwrap();
    prepared.add_plugins(|app: &mut App| {
        app.init_resource::<ViewsSeen>().add_systems(Update, note_view.after(NbvSet::Plan).before(NbvSet::Act));
    });
    let (result, seen) = prepared.run_then(|world| std::mem::take(&mut world.resource_mut::<ViewsSeen>().0)).unwrap();
    assert_eq!(result.views.len(), 3);
    assert_eq!(seen, vec![0, 1, 2], "the instrument saw every view the trial recorded");
    // Its warnings reach the trial's result, in order, through the one collecting system.
    let ours: Vec<&str> =
        result.warnings.iter().filter(|w| w.message.starts_with("instrument")).map(|w| w.message.as_str()).collect();
    assert_eq!(ours, ["instrument: saw view 0", "instrument: saw view 1", "instrument: saw view 2"]);
    assert!(result
        .warnings
        .iter()
        .filter(|w| w.message.starts_with("instrument"))
        .all(|w| w.kind == nbv_sim::WarningKind::Plugin));
}

#[test]
fn a_planner_plugin_may_come_before_the_sim() {
    // The planners seed their streams from the trial when the app runs, not when they are
    // built, so the order of the plugins does not matter.
    let mut config = small_trial();
    config.planner = default_spec("sampling");
    config.robot = nbv_sim::config::RobotConfig::free_camera();
    let expected = trial::prepare(config.clone(), &options(), Arc::new(AtomicBool::new(false))).unwrap().run().unwrap();
    let mut app = App::new();
    app.add_plugins(MinimalPlugins);
    nbv_lab::planners::builtin().resolve(&config.planner).unwrap().add_to_app(&mut app);
    app.add_plugins((nbv_sim::NbvSimPlugins::new(config).unwrap(), nbv_sim::FreeCameraPlugin));
    let (_, result) = nbv_sim::run_trial(&mut app);
    let result = result.expect("the trial ends with a result");
    assert_eq!(serde_json::to_value(&result.views).unwrap(), serde_json::to_value(&expected.views).unwrap());
}

#[test]
fn a_trial_that_shows_no_images_computes_no_gain_image() {
    // The gain image costs the voxel gain a second march per view; only the recorder with
    // images asks for it, and a trial without one scores the same value without it.
    let mut config = small_trial();
    config.planner = default_spec("screened");
    let prepared = trial::prepare(config, &options(), Arc::new(AtomicBool::new(false))).unwrap();
    let (result, (wanted, image, utility)) = prepared
        .run_then(|world| {
            let scored = world.resource::<nbv_sim::ViewUtility>();
            (
                world.resource::<nbv_sim::GainImageWanted>().0,
                scored.gain_image.is_some(),
                scored.utility.as_ref().map(|u| u.value),
            )
        })
        .unwrap();
    assert!(!wanted && !image);
    assert_eq!(utility.map(f64::to_bits), result.views.last().and_then(|v| v.utility).map(f64::to_bits));
}

/// A planner written in this test crate, as a user's own crate would: it moves the camera
/// `step_m` straight towards the ROI centre each view, without a utility call.
struct Approach;

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
struct ApproachParams {
    /// How far the camera moves towards the ROI per view, metres.
    step_m: f64,
}

impl Default for ApproachParams {
    fn default() -> Self {
        Self { step_m: 0.01 }
    }
}

impl nbv_sim::registry::Planner for Approach {
    const NAME: &'static str = "approach";
    const DISPLAY_NAME: &'static str = "Approach";
    const SUMMARY: &'static str = "Approach: straight towards the ROI, no utility call";
    const SEED_TAG: Option<u64> = None;
    type Params = ApproachParams;
    type Plugin = ApproachPlugin;

    fn plugin(params: ApproachParams) -> ApproachPlugin {
        ApproachPlugin(params)
    }

    fn validate(params: &ApproachParams) -> Result<(), nbv_sim::ConfigError> {
        nbv_sim::ConfigError::require_positive("step_m", params.step_m)
    }
}

#[derive(Resource, Clone)]
struct ApproachPlugin(ApproachParams);

impl Plugin for ApproachPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(self.clone()).add_systems(
            Update,
            plan_approach
                .in_set(NbvSet::Plan)
                .in_set(nbv_sim::PlannerSystems)
                .run_if(nbv_sim::planner::planning_needed),
        );
    }
}

fn plan_approach(
    inputs: nbv_sim::planner::PlannerInputs,
    params: Res<ApproachPlugin>,
    mut out: ResMut<nbv_sim::planner::PlannerOutput>,
) {
    let current = inputs.view.view;
    let centre = inputs.constraints.roi.centre_m;
    let towards = (centre - current.camera_m).normalize() * params.0.step_m;
    let next = inputs.constraints.project(&nbv_core::camera::Viewpoint::new(current.camera_m + towards, centre));
    out.proposal = out.reachable(&inputs.reach, &next).then_some(next);
}

#[test]
fn a_planner_of_another_crate_runs_through_the_registry() {
    let planners = nbv_lab::planners::builtin().with::<Approach>();
    assert_eq!(planners.names().last(), Some(&"approach"));
    let mut config = small_trial();
    config.robot = nbv_sim::config::RobotConfig::free_camera();
    config.planner = nbv_sim::config::PlannerSpec::with_params("approach", serde_json::json!({"step_m": 0.02}));
    let stop = || Arc::new(AtomicBool::new(false));
    let result = trial::prepare_with(&planners, config.clone(), &options(), stop()).unwrap().run().unwrap();
    assert_eq!(result.views.len(), 3);
    let centre = nalgebra::Vector3::from(result.views[0].target_m);
    let distances: Vec<f64> =
        result.views.iter().map(|v| (nalgebra::Vector3::from(v.camera_m) - centre).norm()).collect();
    for pair in distances.windows(2) {
        assert!((pair[0] - pair[1] - 0.02).abs() < 1e-9, "each view is 2 cm closer: {distances:?}");
    }
    assert_eq!(result.views.last().unwrap().utility_calls, 0);
    // The result records the planner as the registry read it.
    assert_eq!(serde_json::to_value(&result.trial.planner).unwrap(), serde_json::json!({"approach": {"step_m": 0.02}}));
    // Its parameters are checked like the app's own planners', the field named.
    config.planner = nbv_sim::config::PlannerSpec::with_params("approach", serde_json::json!({"step_m": 0.0}));
    let err = trial::prepare_with(&planners, config.clone(), &options(), stop()).err().unwrap();
    assert!(format!("{err:#}").contains("planner.approach.step_m: must be a positive finite number, got 0"), "{err:#}");
    // The app's own registry does not know it.
    let err = trial::prepare(config, &options(), stop()).err().unwrap();
    assert!(format!("{err:#}").contains("unknown planner \"approach\""), "{err:#}");
}

#[test]
fn sampling_nbv_spends_one_utility_call_per_candidate() {
    for (params, per_view) in [(serde_json::json!({}), 10), (serde_json::json!({"candidates": 3}), 3)] {
        let mut config = small_trial();
        config.planner = nbv_sim::config::PlannerSpec::with_params("sampling", params.clone());
        let result = trial::prepare(config, &options(), Arc::new(AtomicBool::new(false))).unwrap().run().unwrap();
        // The record counts the calls so far.
        let calls: Vec<u64> = result.views.windows(2).map(|w| w[1].utility_calls - w[0].utility_calls).collect();
        assert_eq!(calls, [per_view; 2], "{params}: calls spent on views 1 and 2");
    }
}

/// Per view: the score's (value, gain) bits and whether it was the planner's evaluation, and a
/// fresh evaluation of the same request on the same map.
#[derive(Resource, Default)]
struct ScoresSeen {
    fresh: Vec<(u64, u64)>,
    scored: Vec<((u64, u64), bool)>,
}

/// Before the frame is fused: the view's utility evaluated anew, as the score would.
fn evaluate_view_afresh(
    trial: Res<nbv_sim::Trial>,
    view: Single<&CurrentView>,
    perception: Res<nbv_sim::Perception>,
    measure: Res<nbv_sim::planner::ScoredMeasure>,
    mut seen: ResMut<ScoresSeen>,
) {
    let cfg = &trial.0;
    let request = nbv_core::utility::UtilityRequest::new(&perception.grid, &cfg.camera, &view.view, &cfg.utility)
        .with_measure(measure.0)
        .value_only();
    let u = request.evaluate().unwrap().utility;
    seen.fresh.push((u.value.to_bits(), u.gain_bits.to_bits()));
}

fn note_score(scored: Res<nbv_sim::ViewUtility>, mut seen: ResMut<ScoresSeen>) {
    let u = scored.utility.as_ref().expect("every view is scored");
    seen.scored.push(((u.value.to_bits(), u.gain_bits.to_bits()), scored.from_planner));
}

#[test]
fn a_view_the_planner_evaluated_is_scored_with_its_evaluation_bit_for_bit() {
    // SamplingNBV proposes one of the candidates it evaluated, on the map the next view is
    // scored on; GradientNBV evaluates only the view it stands at, never the next.
    for (planner, reused) in [("sampling", [false, true, true]), ("gradient", [false; 3])] {
        let mut config = small_trial();
        config.planner = default_spec(planner);
        let mut prepared = trial::prepare(config, &options(), Arc::new(AtomicBool::new(false))).unwrap();
        prepared.add_plugins(|app: &mut App| {
            app.init_resource::<ScoresSeen>()
                .add_systems(Update, evaluate_view_afresh.in_set(NbvSet::Detect))
                .add_systems(Update, note_score.in_set(NbvSet::Track));
        });
        let (result, seen) =
            prepared.run_then(|world| std::mem::take(&mut *world.resource_mut::<ScoresSeen>())).unwrap();
        let from_planner: Vec<bool> = seen.scored.iter().map(|s| s.1).collect();
        assert_eq!(from_planner, reused, "{planner}: the scores taken from the planner's evaluations");
        let scored: Vec<(u64, u64)> = seen.scored.iter().map(|s| s.0).collect();
        assert_eq!(scored, seen.fresh, "{planner}: the scores are a fresh evaluation's bits");
        assert!(scored.iter().any(|s| f64::from_bits(s.1) > 0.0), "{planner}: some view has a gain to compare");
        let recorded: Vec<u64> =
            result.views.iter().map(|v| v.utility.map_or(f64::NAN.to_bits(), f64::to_bits)).collect();
        assert_eq!(recorded, scored.iter().map(|s| s.1).collect::<Vec<_>>(), "{planner}: and they are recorded");
    }
}
