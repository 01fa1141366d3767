//! The camera-carrier API from a robot plugin's point of view: the sim asks for each move with
//! a `MoveRequested` message and takes the carrier's `MoveArrived` or `MoveRefused` answer, so a
//! carrier that takes several ticks, or refuses, needs no shared state with the sim.

use bevy::prelude::*;
use nalgebra::Vector3;

use nbv_core::camera::Viewpoint;
use nbv_sim::config::TrialConfig;
use nbv_sim::planner::{planning_needed, MotionFailure, OutOfReach, PlannerOutput, Unreachable};
use nbv_sim::{
    CarrierSystems, CurrentView, MoveArrived, MoveRefused, MoveRequested, NbvSet, NbvSimPlugins, PlannerSystems,
    TrialResult, ViewTick,
};

fn slide(view: Single<&CurrentView>, mut out: ResMut<PlannerOutput>) {
    let v = view.view;
    out.proposal = Some(Viewpoint::new(v.camera_m + Vector3::new(0.0, 0.02, 0.0), v.target_m));
}

/// Takes three ticks per move and refuses every second request.
#[derive(Resource, Default)]
struct SlowCarrier {
    requests: usize,
    moving: Option<(Viewpoint, u32)>,
}

fn carry(
    view: Single<&CurrentView>,
    mut carrier: ResMut<SlowCarrier>,
    mut requests: MessageReader<MoveRequested>,
    mut arrivals: MessageWriter<MoveArrived>,
    mut refusals: MessageWriter<MoveRefused>,
) {
    for r in requests.read() {
        carrier.requests += 1;
        if carrier.requests.is_multiple_of(2) {
            let miss = OutOfReach { wrist_distance_m: 0.9, min_m: 0.2, max_m: 0.7 };
            refusals.write(MoveRefused { reason: MotionFailure::Unreachable(Unreachable::OutOfReach(miss)) });
        } else {
            carrier.moving = Some((r.goal, 0));
        }
    }
    if let Some((goal, ticks)) = carrier.moving.as_mut() {
        *ticks += 1;
        if *ticks == 3 {
            let path_m = (goal.camera_m - view.view.camera_m).norm();
            arrivals.write(MoveArrived { reached: *goal, path_m });
            carrier.moving = None;
        }
    }
}

fn small_trial(views: usize) -> TrialConfig {
    let mut cfg = TrialConfig::occlusion(Some(nbv_sim::config::OccluderSide::Top));
    cfg.camera = cfg.camera.downscaled(4);
    cfg.views = views;
    cfg.robot = nbv_sim::config::RobotConfig::free_camera();
    cfg
}

#[test]
fn a_carrier_answers_requests_with_arrivals_and_refusals() {
    let mut app = App::new();
    app.add_plugins(MinimalPlugins).add_plugins(NbvSimPlugins::new(small_trial(4)).unwrap());
    // This test's carrier is the only one: no FreeCameraPlugin.
    app.init_resource::<SlowCarrier>()
        .add_systems(Update, carry.in_set(NbvSet::Move).in_set(CarrierSystems))
        .add_systems(Update, slide.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
    let mut view_ticks = 0;
    let mut ticks = 0;
    while !app.world().contains_resource::<TrialResult>() {
        app.update();
        ticks += 1;
        assert!(ticks < 100, "the trial ends");
        view_ticks += app.world().resource::<ViewTick>().0 as usize;
    }
    let result = app.world_mut().remove_resource::<TrialResult>().unwrap();
    assert!(result.completed);
    assert_eq!(result.views.len(), 5);
    assert_eq!(view_ticks, 5, "no view is taken while the camera moves");
    assert_eq!(app.world().resource::<SlowCarrier>().requests, 4, "one request per planned view");
    // Requests 1 and 3 arrive (2 cm each), 2 and 4 are refused: the camera stays and the
    // refusal is counted and explained.
    let y: Vec<f64> = result.views.iter().map(|v| v.camera_m[1] - result.views[0].camera_m[1]).collect();
    for (got, want) in y.iter().zip([0.0, 0.02, 0.02, 0.04, 0.04]) {
        assert!((got - want).abs() < 1e-9, "{y:?}");
    }
    assert!((result.views[4].trajectory_m - 0.04).abs() < 1e-9);
    assert_eq!(result.views[4].motion_failures, 2);
    assert_eq!(result.warnings.len(), 2, "{:?}", result.warnings);
    assert!(result.warnings[0].message.contains("outside the reach 0.200–0.700 m"), "{:?}", result.warnings);
}
