//! The arm inside a Bevy app: link entities follow forward kinematics every tick, moves take
//! several ticks, and the camera is where the view says when a view is taken.

use bevy::prelude::*;
use bevy_rapier3d::prelude::Collider;
use nalgebra::{Isometry3, Vector3};

use nbv_core::camera::Viewpoint;
use nbv_robot::{Arm, ArmLink, ArmPlugin, ArmState};
use nbv_sim::config::TrialConfig;
use nbv_sim::convert::to_isometry;
use nbv_sim::planner::{planning_needed, PlannerOutput, Reachability};
use nbv_sim::{CurrentView, NbvSet, NbvSimPlugin, PlannerSystems, TrialResult, ViewTick};

/// Slides the camera 3 cm along +y per view, looking at the same point.
fn slide(view: Single<&CurrentView>, reach: Res<Reachability>, mut out: ResMut<PlannerOutput>) {
    let v = view.view;
    let next = Viewpoint::new(v.camera_m + Vector3::new(0.0, 0.03, 0.0), v.target_m);
    out.proposal = out.reachable(&reach, &next).then_some(next);
}

#[test]
fn links_follow_forward_kinematics_while_the_arm_moves_between_views() {
    let mut cfg = TrialConfig::default_plant();
    cfg.views = 3;
    let sim = NbvSimPlugin::new(cfg.clone()).unwrap();
    let arm = ArmPlugin::new(&cfg.robot, sim.scene()).unwrap();
    let mut app = App::new();
    app.add_plugins(MinimalPlugins).add_plugins(sim).add_plugins(arm);
    app.add_systems(Update, slide.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));

    let (mut ticks, mut moving_ticks, mut view_ticks) = (0, 0, 0);
    while !app.world().contains_resource::<TrialResult>() {
        app.update();
        ticks += 1;
        assert!(ticks < 500, "the trial ends");
        let world = app.world_mut();
        let state = world.resource::<ArmState>().clone();
        let planner = world.resource::<Arm>().0.clone();
        let fk = planner.link_poses_world(&state.joints);
        let mut links = world.query::<(Entity, &ArmLink, &Transform, Option<&ChildOf>, Option<&Collider>)>();
        let local: std::collections::HashMap<Entity, (Isometry3<f64>, Option<Entity>)> =
            links.iter(world).map(|(e, _, t, up, _)| (e, (to_isometry(t), up.map(|c| c.parent())))).collect();
        let mut with_collider = 0;
        let mut roots = 0;
        for (e, link, _, up, collider) in links.iter(world) {
            // The world pose composes the local poses up the ChildOf hierarchy.
            let (mut p, mut at) = local[&e];
            while let Some(parent) = at {
                let (pp, next) = local[&parent];
                p = pp * p;
                at = next;
            }
            assert!((p.translation.vector - fk[link.index].translation.vector).norm() < 1e-5);
            assert!(p.rotation.angle_to(&fk[link.index].rotation) < 1e-5);
            with_collider += collider.is_some() as usize;
            roots += up.is_none() as usize;
        }
        assert_eq!(with_collider, 9, "every link with geometry has a collider");
        assert_eq!(roots, 1, "the links form one tree");
        if state.active.is_some() {
            moving_ticks += 1;
        }
        if world.resource::<ViewTick>().0 {
            view_ticks += 1;
            // At a view the camera frame of the arm is the view's camera pose.
            let view = world.query::<&CurrentView>().single(world).unwrap().view;
            let cam = planner.camera_pose(&state.joints);
            assert!((cam.translation.vector - view.camera_m).norm() < 1e-6);
            assert!(cam.rotation.angle_to(&view.pose().rotation) < 1e-6);
        }
    }
    let result = app.world_mut().remove_resource::<TrialResult>().unwrap();
    assert!(result.completed);
    assert_eq!(result.views.len(), 4);
    assert_eq!(view_ticks, 4, "one view tick per view");
    assert!(moving_ticks >= 3, "each 3 cm move takes ticks of its own ({moving_ticks})");
    assert!(ticks > view_ticks + 2);
    assert_eq!(result.views[3].motion_failures, 0);
    let y: Vec<f64> = result.views.iter().map(|v| v.camera_m[1]).collect();
    assert!((y[3] - y[0] - 0.09).abs() < 1e-9, "three 3 cm slides: {y:?}");
}
