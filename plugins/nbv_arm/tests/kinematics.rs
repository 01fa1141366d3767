//! Forward and inverse kinematics, motion and collision checks of the IRB 1200 model.

use std::f64::consts::{FRAC_PI_2, TAU};

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use parry3d::math::Vector as PVec;
use parry3d::shape::TriMesh;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use nbv_arm::collision::{ArmCollision, Contact};
use nbv_arm::ik::WristIk;
use nbv_arm::model::{ArmModel, Joints};
use nbv_arm::motion::{ArmPlanner, MotionSettings};
use nbv_core::motion::{InvalidMotion, MotionFailure, PathPoint, Unreachable};

fn tool0(m: &ArmModel, q: &Joints) -> Isometry3<f64> {
    m.link_poses(q)[m.link_index("tool0").unwrap()]
}

fn close(a: &Vector3<f64>, b: [f64; 3]) -> bool {
    (a - Vector3::from(b)).norm() < 1e-12
}

/// Hand-computed flange positions from the datasheet dimensions (root frame: pedestal foot,
/// base 0.385 m up, joint 2 at 0.7841 m).
#[test]
fn forward_kinematics_matches_hand_computed_poses() {
    let m = ArmModel::irb1200();
    let cases: [(Joints, [f64; 3]); 5] = [
        // Zero: upper arm up, forearm forward: x = 0.451 + 0.082, z = 0.7841 + 0.448 + 0.042.
        ([0.0; 6], [0.533, 0.0, 1.2741]),
        // Joint 1 a quarter turn: the same, pointing along +y.
        ([FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.533, 1.2741]),
        // Joint 2 forward 90°: upper arm along +x, forearm straight down.
        ([0.0, FRAC_PI_2, 0.0, 0.0, 0.0, 0.0], [0.448 + 0.042, 0.0, 0.7841 - 0.533]),
        // Joint 3 up 90°: forearm straight up, its 0.042 m offset now behind.
        ([0.0, 0.0, -FRAC_PI_2, 0.0, 0.0, 0.0], [-0.042, 0.0, 1.2321 + 0.533]),
        // Joint 5 down 90°: the flange points at the floor, 0.082 m below the wrist.
        ([0.0, 0.0, 0.0, 0.0, FRAC_PI_2, 0.0], [0.451, 0.0, 1.2741 - 0.082]),
    ];
    for (q, expected) in cases {
        let p = tool0(&m, &q);
        assert!(close(&p.translation.vector, expected), "{q:?}: {:?} vs {expected:?}", p.translation.vector.as_slice());
    }
    // Orientation: at zero tool0's z (out of the flange) is +x; with joint 5 at 90° it is −z.
    let z = |q: &Joints| tool0(&m, q).rotation * Vector3::z();
    assert!(close(&z(&[0.0; 6]), [1.0, 0.0, 0.0]));
    assert!(close(&z(&[0.0, 0.0, 0.0, 0.0, FRAC_PI_2, 0.0]), [0.0, 0.0, -1.0]));
    // The camera's optical frame is 36 mm in front of the flange, looking the same way.
    let cam = m.camera_pose(&[0.0; 6]);
    assert!(close(&cam.translation.vector, [0.569, 0.0, 1.2741]));
    assert!((cam.rotation * Vector3::z() - Vector3::x()).norm() < 1e-12);
}

fn random_joints(m: &ArmModel, rng: &mut impl Rng) -> Joints {
    std::array::from_fn(|k| {
        let l = m.limits[k];
        rng.random_range(l.lower_rad..l.upper_rad)
    })
}

fn same_angle(a: f64, b: f64) -> bool {
    let d = (a - b).rem_euclid(TAU);
    d.min(TAU - d) < 1e-6
}

/// IK of FK(q) returns q among its solutions, and every solution reproduces the pose within
/// 1e-6 m and 1e-6 rad (the solver itself verifies to 1e-7).
#[test]
fn inverse_kinematics_round_trips_on_random_poses() {
    let m = ArmModel::irb1200();
    let ik = WristIk::new(&m).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut found = 0;
    let trials = 2000;
    for _ in 0..trials {
        let q = random_joints(&m, &mut rng);
        if q[4].abs() < 1e-3 {
            continue; // wrist singularity: q4 and q6 are not individually defined
        }
        let pose = m.camera_pose(&q);
        let sols = ik.solve(&m, &pose, &q).unwrap();
        assert!(!sols.is_empty() && sols.len() <= 8, "{q:?}: {} solutions", sols.len());
        for s in &sols {
            let p = m.camera_pose(s);
            assert!((p.translation.vector - pose.translation.vector).norm() < 1e-6);
            assert!(p.rotation.angle_to(&pose.rotation) < 1e-6);
        }
        if sols.iter().any(|s| s.iter().zip(&q).all(|(a, b)| same_angle(*a, *b))) {
            found += 1;
        }
    }
    assert!(found as f64 >= 0.99 * trials as f64, "original joints recovered in {found} of {trials}");
}

#[test]
fn wrist_singularity_keeps_joint_4_and_still_reaches() {
    let m = ArmModel::irb1200();
    let ik = WristIk::new(&m).unwrap();
    let q = [0.2, 0.3, -0.5, 0.7, 0.0, -0.4];
    let pose = m.camera_pose(&q);
    let sols = ik.solve(&m, &pose, &q).unwrap();
    let s = sols.iter().find(|s| (s[4]).abs() < 1e-9).expect("a solution with joint 5 at zero");
    assert!((s[3] - 0.7).abs() < 1e-9, "joint 4 is kept from the current joints: {s:?}");
}

fn planner(scene: Option<TriMesh>) -> ArmPlanner {
    let m = ArmModel::irb1200();
    let mut c = ArmCollision::new(&m, Isometry3::identity(), 0.005);
    if let Some(s) = scene {
        c = c.with_scene(vec![parry3d::shape::SharedShape::new(s)]);
    }
    ArmPlanner::new(m, Isometry3::identity(), c, MotionSettings::default()).unwrap()
}

fn looking(camera: [f64; 3], dir: Vector3<f64>) -> Isometry3<f64> {
    let r = UnitQuaternion::rotation_between(&Vector3::z(), &dir).unwrap();
    Isometry3::from_parts(Vector3::from(camera).into(), r)
}

#[test]
fn unreachable_pose_is_reported_as_such() {
    let p = planner(None);
    let far = looking([1.5, 0.0, 1.0], Vector3::x());
    match p.plan(&[0.0; 6], &far) {
        Err(MotionFailure::Unreachable(Unreachable::OutOfReach(miss))) => {
            assert!(miss.wrist_distance_m > miss.max_m, "{miss:?}")
        }
        other => panic!("expected out of reach, got {other:?}"),
    }
    let nan = looking([f64::NAN, 0.0, 1.0], Vector3::x());
    assert_eq!(p.plan(&[0.0; 6], &nan).err(), Some(MotionFailure::Invalid(InvalidMotion::NonFinitePose)));
    // The solver's own miss says how far outside the reach the wrist centre would be.
    let m = ArmModel::irb1200();
    let miss = WristIk::new(&m).unwrap().solve(&m, &far, &[0.0; 6]).unwrap_err();
    assert!(miss.min_m < miss.max_m && miss.wrist_distance_m > miss.max_m, "{miss:?}");
}

/// A closed box as a triangle mesh (world coordinates).
fn box_mesh(centre: [f64; 3], half: f64) -> TriMesh {
    let c = Vector3::from(centre);
    let mut v = Vec::new();
    for i in 0..8 {
        let s = |b: usize| if i & (1 << b) != 0 { half } else { -half };
        let p = c + Vector3::new(s(0), s(1), s(2));
        v.push(PVec::new(p.x as f32, p.y as f32, p.z as f32));
    }
    let idx = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ];
    TriMesh::new(v, idx).unwrap()
}

#[test]
fn colliding_configurations_and_goals_are_detected() {
    // A 10 cm box right where the camera is at zero joints.
    let p = planner(Some(box_mesh([0.60, 0.0, 1.2741], 0.05)));
    assert_eq!(p.contact(&[0.0; 6]), Some(Contact::Scene("camera_link".into())));
    assert_eq!(
        p.contact(&[0.0, 1.0, 1.2, 0.0, 0.0, 0.0]),
        Some(Contact::SelfCollision("base_link".into(), "link_6".into()))
    );
    // A goal inside the box is refused as a collision, not as out of reach.
    let inside = looking([0.60, 0.0, 1.20], Vector3::x());
    let start = [0.8, 0.3, 0.2, 0.0, -0.5, 0.0];
    assert!(p.contact(&start).is_none());
    // The goal is checked first, so the contact is reported there.
    match p.plan(&start, &inside) {
        Err(MotionFailure::Collision { contact: Contact::Scene(_), at }) => assert_eq!(at, PathPoint(1.0)),
        other => panic!("expected a contact with the scene at the goal, got {other:?}"),
    }
    // A path from one side of the box to the other is refused although both ends are free.
    let a = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
    let b = [-0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert!(p.contact(&a).is_none() && p.contact(&b).is_none());
    assert!(p.check_path(&a, &b).is_err());
    // Without the box the same path is free.
    assert!(planner(None).check_path(&a, &b).is_ok());
}

#[test]
fn motion_stays_within_velocity_limits_and_picks_the_nearest_solution() {
    let p = planner(None);
    let start = [0.1, 0.2, -0.1, 0.3, 0.6, -0.2];
    let goal_q = [0.4, 0.1, 0.2, -0.2, 0.9, 0.5];
    let goal = p.model.camera_pose(&goal_q);
    let path = p.plan(&start, &goal).unwrap();
    assert!(path.goal.iter().zip(&goal_q).all(|(a, b)| (a - b).abs() < 1e-6), "{:?}", path.goal);
    let tick = 0.05;
    let ticks = (path.duration_s / tick).ceil() as usize;
    assert!(ticks >= 2, "a move of this size takes several ticks");
    let mut last = path.at(0.0);
    for i in 1..=ticks {
        let q = path.at(i as f64 * tick);
        for k in 0..6 {
            let limit = p.model.limits[k].velocity_rad_s * p.settings.speed_fraction * tick;
            assert!((q[k] - last[k]).abs() <= limit + 1e-12, "joint {k} too fast at tick {i}");
        }
        last = q;
    }
    assert_eq!(path.at(path.duration_s), path.goal);
    // The camera's path is at least the straight-line distance between the two poses.
    let straight = (goal.translation.vector - p.model.camera_pose(&start).translation.vector).norm();
    assert!(path.camera_path_m >= straight - 1e-9 && path.camera_path_m < 3.0 * straight);
    // Turning joint 6 by a full turn gives the same pose: the nearer turn is chosen.
    let q6 = [0.0, 0.2, 0.1, 0.0, 0.5, 3.0];
    let from = [0.0, 0.2, 0.1, 0.0, 0.5, -2.5];
    let plan = p.plan(&from, &p.model.camera_pose(&q6)).unwrap();
    assert!((plan.goal[5] - (3.0 - TAU)).abs() < 1e-6, "{:?}", plan.goal);
}
