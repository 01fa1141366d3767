//! The arm inside a Bevy app: link entities follow forward kinematics every tick, moves take
//! several ticks, and the camera is where the view says when a view is taken.

use bevy::prelude::*;
use bevy_rapier3d::prelude::Collider;
use nalgebra::Vector3;

use nbv_core::camera::Viewpoint;
use nbv_robot::{Arm, ArmLink, ArmPlugin, ArmState};
use nbv_sim::config::TrialConfig;
use nbv_sim::convert::to_isometry;
use nbv_sim::planner::{planning_needed, PlannerOutput, Reachability};
use nbv_sim::{CurrentView, NbvSet, NbvSimPlugins, PlannerSystems, SensorCamera, TrialResult, ViewTick};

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
    let sim = NbvSimPlugins::new(cfg.clone()).unwrap();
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
        let state = world.query::<&ArmState>().single(world).unwrap().clone();
        let planner = world.resource::<Arm>().0.clone();
        let fk = planner.link_poses_world(&state.joints);
        let mut links = world.query::<(&ArmLink, &GlobalTransform, &ChildOf, Option<&Collider>)>();
        let mut arm_query = world.query_filtered::<Entity, With<ArmState>>();
        let arm = arm_query.single(world).unwrap();
        let link_entities: Vec<Entity> = world.query_filtered::<Entity, With<ArmLink>>().iter(world).collect();
        let mut with_collider = 0;
        let mut under_arm = 0;
        for (link, global, up, collider) in links.iter(world) {
            // Bevy's propagation composes the local poses up the ChildOf hierarchy (f32).
            let p = to_isometry(&global.compute_transform());
            assert!((p.translation.vector - fk[link.index].translation.vector).norm() < 1e-5);
            assert!(p.rotation.angle_to(&fk[link.index].rotation) < 1e-5);
            with_collider += collider.is_some() as usize;
            under_arm += (up.parent() == arm) as usize;
            assert!(up.parent() == arm || link_entities.contains(&up.parent()), "a link's parent is a link or the arm");
        }
        assert_eq!(with_collider, 9, "every link with geometry has a collider");
        assert_eq!(under_arm, 1, "the links form one tree below the arm's entity");
        // The camera rides on the optical frame: its world pose is that link's, at every tick.
        let (camera_parent, camera_global) = world
            .query_filtered::<(&ChildOf, &GlobalTransform), With<SensorCamera>>()
            .single(world)
            .map(|(c, g)| (c.parent(), to_isometry(&g.compute_transform())))
            .unwrap();
        let optical = world.get::<ArmLink>(camera_parent).expect("the camera's parent is a link").index;
        assert_eq!(optical, planner.model.camera_link);
        let cam = planner.camera_pose(&state.joints);
        assert!((camera_global.translation.vector - cam.translation.vector).norm() < 1e-5);
        if state.active.is_some() {
            moving_ticks += 1;
        }
        if world.resource::<ViewTick>().0 {
            view_ticks += 1;
            // At a view the camera frame of the arm is the view's camera pose.
            let view = world.query::<&CurrentView>().single(world).unwrap().view;
            assert!((cam.translation.vector - view.camera_m).norm() < 1e-6);
            assert!(cam.rotation.angle_to(&view.pose().rotation) < 1e-6);
            assert!((camera_global.translation.vector - view.camera_m).norm() < 1e-5);
            assert!(camera_global.rotation.angle_to(&view.pose().rotation) < 1e-5);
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

/// A part put where the arm's upper arm is touches it at every tick; the trial counts those
/// ticks in its view records. The default scene is clear of the arm.
#[test]
fn ticks_in_which_the_arm_touches_a_scene_part_are_counted() {
    let run = |with_part: bool| {
        let mut cfg = TrialConfig::default_plant();
        cfg.views = 2;
        let sim = NbvSimPlugins::new(cfg.clone()).unwrap();
        let arm = ArmPlugin::new(&cfg.robot, sim.scene()).unwrap();
        let elbow = arm.planner().link_poses_world(&arm.start_joints())[3].translation.vector;
        let mut app = App::new();
        app.add_plugins(MinimalPlugins).add_plugins(sim).add_plugins(arm);
        app.add_systems(Update, slide.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
        if with_part {
            app.world_mut().spawn((
                nbv_sim::scene::ScenePart { index: 9999, kind: nbv_sim::plant::PartKind::Occluder, node: None },
                Collider::ball(0.05),
                Transform::from_xyz(elbow.x as f32, elbow.y as f32, elbow.z as f32),
            ));
        }
        let result = nbv_sim::run_trial(&mut app).1.expect("a result");
        let parts: Vec<u32> = result.views.iter().map(|v| v.scene_parts_touched.expect("counted")).collect();
        (result.views.iter().map(|v| v.scene_contact_ticks.expect("counted")).collect::<Vec<u32>>(), parts)
    };
    let (clear, parts) = run(false);
    assert!(clear.iter().chain(&parts).all(|&t| t == 0), "the default trial's arm touches nothing");
    let (touching, parts) = run(true);
    assert_eq!(parts, vec![1; touching.len()], "one part touched, counted once");
    assert!(touching[0] >= 1, "the start pose touches the part: {touching:?}");
    assert!(touching.windows(2).all(|w| w[1] > w[0]), "and every move's ticks add to the count: {touching:?}");
}

/// Whether the arm can hold the camera at a view at all does not depend on where the arm is,
/// though whether it can move there now may; a view it can move to is one it can hold.
#[test]
fn the_views_the_arm_can_hold_are_the_same_from_every_start() {
    let mut cfg = TrialConfig::default_plant();
    cfg.views = 3;
    let sim = NbvSimPlugins::new(cfg.clone()).unwrap();
    let target = sim.scene().roi.centre_m;
    let arm = ArmPlugin::new(&cfg.robot, sim.scene()).unwrap();
    let mut app = App::new();
    app.add_plugins(MinimalPlugins).add_plugins(sim).add_plugins(arm);
    app.add_systems(Update, slide.in_set(NbvSet::Plan).in_set(PlannerSystems).run_if(planning_needed));
    app.update();
    let at_start = app.world().resource::<Reachability>().clone();
    let start_joints = app.world_mut().query::<&ArmState>().single(app.world()).unwrap().joints;
    let result = nbv_sim::run_trial(&mut app).1.expect("a result");
    assert_eq!(result.views.len(), 4);
    let at_end = app.world().resource::<Reachability>().clone();
    let end_joints = app.world_mut().query::<&ArmState>().single(app.world()).unwrap().joints;
    assert!(start_joints.iter().zip(&end_joints).any(|(a, b)| (a - b).abs() > 1e-3), "the arm moved");

    // Cameras in front of, beside and above the target: some the arm holds, some out of reach.
    let mut held = 0;
    let mut views = 0;
    for dz in [-0.6, -0.3, 0.0, 0.3, 0.6, 0.9] {
        for dy in [-0.4, 0.0, 0.4] {
            for dx in [-0.5, -0.35, -0.2] {
                let v = Viewpoint::new(target + Vector3::new(dx, dy, dz), target);
                let can = at_start.0.can_hold(&v);
                assert_eq!(can, at_end.0.can_hold(&v), "{v:?}");
                for reach in [&at_start, &at_end] {
                    assert!(reach.0.check(&v).is_err() || can, "a view the arm moves to is one it holds: {v:?}");
                }
                held += usize::from(can);
                views += 1;
            }
        }
    }
    assert!(held > 0 && held < views, "{held} of {views} held");
}

#[test]
fn the_scene_is_spawned_before_the_arm_whatever_else_starts_up() {
    // rapier pairs colliders in the order they were made, and parry's test of a grazing pair can
    // depend on that order: so the parts come first, whichever plugin is added first and
    // whatever other start-up systems there are.
    let cfg = TrialConfig::default_plant();
    for arm_first in [false, true] {
        let sim = NbvSimPlugins::new(cfg.clone()).unwrap();
        let arm = ArmPlugin::new(&cfg.robot, sim.scene()).unwrap();
        let mut app = App::new();
        app.add_plugins(MinimalPlugins);
        if arm_first {
            app.add_plugins(arm).add_plugins(sim);
        } else {
            app.add_plugins(sim).add_plugins(arm);
        }
        app.add_systems(Startup, |_: Res<nbv_sim::TrialSeed>, _: Commands| {});
        app.update();
        let world = app.world_mut();
        let parts: Vec<u32> = world
            .query_filtered::<Entity, With<nbv_sim::scene::ScenePart>>()
            .iter(world)
            .map(|e| e.index_u32())
            .collect();
        let links: Vec<u32> =
            world.query_filtered::<Entity, With<ArmLink>>().iter(world).map(|e| e.index_u32()).collect();
        assert!(!parts.is_empty() && !links.is_empty());
        assert!(parts.iter().max() < links.iter().min(), "arm first: {arm_first}");
    }
}
