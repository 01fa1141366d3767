//! The app as a library, in-process: a trial prepared through `nbv_lab` gives the binary's
//! numbers bit for bit, and another crate can add its own systems beside the trial's plugins.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use bevy::prelude::*;
use nbv_lab::trial::{self, PlannerKind, RecordTarget, RunOptions};
use nbv_sim::config::TrialConfig;
use nbv_sim::{CurrentView, NbvSet};

mod common;

fn small_trial() -> TrialConfig {
    let mut config = TrialConfig::default_plant();
    config.views = 2;
    config.planner = PlannerKind::Gradient.with_defaults();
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
        warnings.write(nbv_sim::TrialWarning(format!("instrument saw view {}", view.index)));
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
    let ours: Vec<&String> = result.warnings.iter().filter(|w| w.starts_with("instrument")).collect();
    assert_eq!(ours, ["instrument saw view 0", "instrument saw view 1", "instrument saw view 2"]);
}

#[test]
fn a_planner_plugin_may_come_before_the_sim() {
    // The planners seed their streams from the trial when the app runs, not when they are
    // built, so the order of the plugins does not matter.
    let mut config = small_trial();
    config.planner = PlannerKind::Sampling.with_defaults();
    config.robot = nbv_sim::config::RobotConfig::free_camera();
    let expected = trial::prepare(config.clone(), &options(), Arc::new(AtomicBool::new(false))).unwrap().run().unwrap();
    let mut app = App::new();
    app.add_plugins(MinimalPlugins);
    let nbv_sim::config::PlannerConfig::Sampling(params) = config.planner else { unreachable!() };
    app.add_plugins(planner_sampling::SamplingPlannerPlugin { params });
    app.add_plugins((nbv_sim::NbvSimPlugin::new(config).unwrap(), nbv_sim::FreeCameraPlugin));
    let (_, result) = nbv_sim::run_trial(&mut app);
    let result = result.expect("the trial ends with a result");
    assert_eq!(serde_json::to_value(&result.views).unwrap(), serde_json::to_value(&expected.views).unwrap());
}

#[test]
fn a_trial_that_shows_no_images_computes_no_gain_image() {
    // The gain image costs the voxel gain a second march per view; only the recorder with
    // images asks for it, and a trial without one scores the same value without it.
    let mut config = small_trial();
    config.planner = PlannerKind::Screened.with_defaults();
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
    assert_eq!(utility.map(f64::to_bits), result.views.last().map(|v| v.utility.to_bits()));
}
