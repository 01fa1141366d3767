//! The planner API from a plugin author's point of view: a custom planner in a few lines, and
//! what happens when a planner misbehaves.

use bevy::prelude::*;
use nalgebra::Vector3;

use nbv_core::camera::Viewpoint;
use nbv_sim::config::TrialConfig;
use nbv_sim::planner::{planning_needed, PlannerOutput};
use nbv_sim::{CurrentView, FreeCameraPlugin, NbvSet, NbvSimPlugins, PlannerSystems, TrialResult};

/// The README's smallest planner: slide the camera 2 cm along +y every view.
struct SlidePlanner;

impl Plugin for SlidePlanner {
    fn build(&self, app: &mut App) {
        app.add_systems(Update, slide.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
    }
}

fn slide(view: Single<&CurrentView>, mut out: ResMut<PlannerOutput>) {
    let v = view.view;
    out.proposal = Some(Viewpoint::new(v.camera_m + Vector3::new(0.0, 0.02, 0.0), v.target_m));
}

/// The README's registration of it: the one impl a planner crate writes.
struct Slide;

impl nbv_sim::registry::Planner for Slide {
    const NAME: &'static str = "slide";
    const DISPLAY_NAME: &'static str = "Slide";
    const SUMMARY: &'static str = "Slide: 2 cm along +y per view, no utility call";
    const SEED_TAG: Option<u64> = None;
    type Params = nbv_sim::registry::NoParams;
    type Plugin = SlidePlanner;

    fn plugin(_: nbv_sim::registry::NoParams) -> SlidePlanner {
        SlidePlanner
    }
}

fn small_trial(views: usize) -> TrialConfig {
    let mut cfg = TrialConfig::occlusion(Some(nbv_sim::config::OccluderSide::Top));
    cfg.camera = cfg.camera.downscaled(4);
    cfg.views = views;
    cfg
}

fn run_with(planner: impl Plugin, cfg: TrialConfig) -> TrialResult {
    let mut app = App::new();
    app.add_plugins(MinimalPlugins)
        .add_plugins((NbvSimPlugins::new(cfg).unwrap(), FreeCameraPlugin))
        .add_plugins(planner);
    nbv_sim::run_trial(&mut app).1.expect("a result")
}

#[test]
fn a_custom_planner_plugin_drives_the_loop() {
    let result = run_with(SlidePlanner, small_trial(3));
    assert!(result.completed);
    assert_eq!(result.views.len(), 4);
    for (k, v) in result.views.iter().enumerate() {
        assert_eq!(v.view, k);
        assert!((v.trajectory_m - 0.02 * k as f64).abs() < 1e-9, "{k}: {}", v.trajectory_m);
    }
    assert!(result.warnings.is_empty(), "{:?}", result.warnings);
}

#[test]
fn a_registered_planner_adds_its_plugin_from_the_trial_configuration() {
    let registry = nbv_sim::registry::PlannerRegistry::new().with::<Slide>();
    let mut cfg = small_trial(2);
    cfg.planner = nbv_sim::config::PlannerSpec::named("slide");
    let choice = registry.resolve(&cfg.planner).unwrap();
    let mut app = App::new();
    app.add_plugins(MinimalPlugins).add_plugins((NbvSimPlugins::new(cfg).unwrap(), FreeCameraPlugin));
    choice.add_to_app(&mut app);
    let result = nbv_sim::run_trial(&mut app).1.expect("a result");
    assert!((result.views[2].trajectory_m - 0.04).abs() < 1e-9, "{}", result.views[2].trajectory_m);
    let err = registry.resolve(&nbv_sim::config::PlannerSpec::with_params("slide", serde_json::json!({"dy": 1})));
    assert_eq!(err.unwrap_err().field, "planner.slide.dy");
}

/// Proposes NaN, then a camera inside the plant, then nothing.
struct BadPlanner;

impl Plugin for BadPlanner {
    fn build(&self, app: &mut App) {
        app.add_systems(Update, bad.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
    }
}

fn bad(view: Single<&CurrentView>, mut out: ResMut<PlannerOutput>) {
    let v = view.view;
    out.proposal = match view.index {
        0 => Some(Viewpoint::new(Vector3::new(f64::NAN, 0.0, 1.0), v.target_m)),
        1 => Some(Viewpoint::new(v.target_m, v.target_m + Vector3::new(0.1, 0.0, 0.0))),
        _ => None,
    };
}

#[test]
fn nan_and_out_of_bounds_proposals_are_caught_and_the_trial_goes_on() {
    let result = run_with(BadPlanner, small_trial(3));
    assert!(result.completed);
    assert_eq!(result.views.len(), 4);
    assert_eq!(result.views.last().unwrap().motion_failures, 2);
    assert_eq!(result.warnings.len(), 2, "{:?}", result.warnings);
    assert!(result.warnings[0].message.contains("non-finite"), "{}", result.warnings[0]);
    assert!(result.warnings[1].message.contains("outside the camera region"), "{}", result.warnings[1]);
    // The camera never moved.
    assert!(result.views.iter().all(|v| v.trajectory_m == 0.0));
}

#[test]
fn tracked_nodes_and_the_camera_are_entities_of_the_world() {
    let mut cfg = TrialConfig::default_plant();
    cfg.camera = cfg.camera.downscaled(2);
    cfg.views = 3;
    cfg.robot = nbv_sim::config::RobotConfig::free_camera();
    let mut app = App::new();
    app.add_plugins(MinimalPlugins)
        .add_plugins((NbvSimPlugins::new(cfg).unwrap(), FreeCameraPlugin))
        .add_plugins(SlidePlanner);
    let result = nbv_sim::run_trial(&mut app).1.expect("a result");
    let world = app.world_mut();
    let mut entities: Vec<nbv_core::tracker::Track> =
        world.query::<&nbv_sim::TrackedNode>().iter(world).map(|n| n.0.clone()).collect();
    entities.sort_unstable_by_key(|t| t.id);
    assert!(!entities.is_empty(), "the plant's nodes are tracked");
    // The entities are the tracks, numbered as they started, each fused at least once.
    assert!(entities.iter().enumerate().all(|(i, t)| t.id as usize == i && t.updates >= 1), "{entities:?}");
    assert_eq!(nbv_sim::tracks_in(world).into_iter().cloned().collect::<Vec<_>>(), entities);
    // The record's target σ is read from them.
    let roi = world.resource::<nbv_sim::scene::Scene>().roi;
    let target = nbv_sim::planner::target_track(&entities, &roi);
    assert_eq!(result.views.last().unwrap().target_sigma_m, target.map(|t| t.sigma_m()));
    let truth = world.resource::<nbv_sim::scene::Scene>().clone();
    assert_eq!(
        world.query::<&nbv_sim::scene::ScenePart>().iter(world).count(),
        truth.parts.len(),
        "one entity per part"
    );
    let targets: Vec<u32> =
        world.query::<&nbv_sim::scene::NodeMarker>().iter(world).filter(|n| n.is_target).map(|n| n.id).collect();
    assert_eq!(targets, vec![truth.target.id]);
    let cameras: Vec<(Transform, GlobalTransform)> = world
        .query_filtered::<(&Transform, &GlobalTransform), With<nbv_sim::SensorCamera>>()
        .iter(world)
        .map(|(t, g)| (*t, *g))
        .collect();
    assert_eq!(cameras.len(), 1);
    let last = result.views.last().unwrap().camera_m;
    let off = |p: Vec3| p.as_dvec3().to_array().iter().zip(last).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(off(cameras[0].0.translation) < 1e-5, "the free camera's Transform is its pose in the world");
    assert!(off(cameras[0].1.translation()) < 1e-5, "and so is its propagated GlobalTransform");
}
