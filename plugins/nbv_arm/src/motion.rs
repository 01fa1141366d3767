//! Moving the camera with the arm: IK to the nearest valid solution, a joint-space path within
//! the velocity limits, and a collision check along it.

use nalgebra::Isometry3;

use nbv_core::motion::{InvalidMotion, MotionFailure, PathPoint, Unreachable};

use crate::collision::{ArmCollision, Contact};
use crate::ik::{nearest_turns, WristIk};
use crate::model::{ArmModel, Joints, DOF};

/// How the arm moves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionSettings {
    /// Fraction of each joint's velocity limit used, (0, 1].
    pub speed_fraction: f64,
    /// Largest joint change between two collision-checked configurations, radians. With links
    /// reaching at most ~1.2 m from an axis, 0.005 rad moves no point by more than 6 mm.
    pub check_step_rad: f64,
}

impl Default for MotionSettings {
    fn default() -> Self {
        Self { speed_fraction: 0.5, check_step_rad: 0.005 }
    }
}

/// A synchronous straight line in joint space: every joint starts and stops together.
#[derive(Clone, Debug, PartialEq)]
pub struct JointPath {
    /// Start joints, radians.
    pub start: Joints,
    /// Goal joints, radians.
    pub goal: Joints,
    /// Duration at the allowed joint speeds, seconds.
    pub duration_s: f64,
    /// Length of the camera's path along the motion, metres.
    pub camera_path_m: f64,
}

impl JointPath {
    /// Joints at time `t_s` (clamped to the path).
    pub fn at(&self, t_s: f64) -> Joints {
        let s = if self.duration_s > 0.0 { (t_s / self.duration_s).clamp(0.0, 1.0) } else { 1.0 };
        if s >= 1.0 {
            return self.goal;
        }
        std::array::from_fn(|k| self.start[k] + s * (self.goal[k] - self.start[k]))
    }
}

/// Plans arm motions to camera poses in the world.
pub struct ArmPlanner {
    /// The kinematic model.
    pub model: ArmModel,
    ik: WristIk,
    collision: ArmCollision,
    /// Root frame of the arm in the world.
    pub base: Isometry3<f64>,
    /// Motion settings.
    pub settings: MotionSettings,
}

fn pose_key(p: &Isometry3<f64>) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    [t.x, t.y, t.z, q.x, q.y, q.z, q.w]
}

impl ArmPlanner {
    /// A planner for `model` standing at `base`, checking against `collision`.
    pub fn new(
        model: ArmModel,
        base: Isometry3<f64>,
        collision: ArmCollision,
        settings: MotionSettings,
    ) -> Result<Self, crate::RobotError> {
        let ik = WristIk::new(&model)?;
        Ok(Self { model, ik, collision, base, settings })
    }

    /// Camera optical frame in the world at joints `q`.
    pub fn camera_pose(&self, q: &Joints) -> Isometry3<f64> {
        self.base * self.model.camera_pose(q)
    }

    /// Every link's pose in the world at joints `q`.
    pub fn link_poses_world(&self, q: &Joints) -> Vec<Isometry3<f64>> {
        self.model.link_poses(q).into_iter().map(|p| self.base * p).collect()
    }

    /// The first contact at joints `q`, if any.
    pub fn contact(&self, q: &Joints) -> Option<Contact> {
        self.collision.check(&self.model, q)
    }

    /// The collision model.
    pub fn collision(&self) -> &ArmCollision {
        &self.collision
    }

    /// IK solutions for a world camera pose within the joint limits, nearest to `current` first
    /// (by the time the move takes at full speed).
    pub fn solutions(&self, current: &Joints, camera_world: &Isometry3<f64>) -> Result<Vec<Joints>, MotionFailure> {
        if !pose_key(camera_world).iter().all(|x| x.is_finite()) {
            return Err(MotionFailure::Invalid(InvalidMotion::NonFinitePose));
        }
        let local = self.base.inverse() * camera_world;
        let raw =
            self.ik.solve(&self.model, &local, current).map_err(|miss| MotionFailure::Unreachable(miss.into()))?;
        let n_raw = raw.len();
        let mut sols: Vec<Joints> = raw.iter().filter_map(|q| nearest_turns(&self.model, q, current)).collect();
        if sols.is_empty() {
            return Err(MotionFailure::Unreachable(Unreachable::JointLimits { solutions: n_raw }));
        }
        let cost = |q: &Joints| self.move_time_s(current, q, 1.0);
        sols.sort_by(|a, b| cost(a).total_cmp(&cost(b)));
        sols.dedup_by(|a, b| a.iter().zip(b.iter()).all(|(x, y)| (x - y).abs() < 1e-9));
        Ok(sols)
    }

    /// Seconds to move from `a` to `b` at `fraction` of the velocity limits.
    pub fn move_time_s(&self, a: &Joints, b: &Joints, fraction: f64) -> f64 {
        (0..DOF).map(|k| (b[k] - a[k]).abs() / (self.model.limits[k].velocity_rad_s * fraction)).fold(0.0, f64::max)
    }

    /// Checks the straight joint-space path `a` → `b` (the goal included, the start — where the
    /// arm already is — not); returns the camera's path length, or the first contact and the
    /// fraction of the path where it happens (1 = at the goal).
    pub fn check_path(&self, a: &Joints, b: &Joints) -> Result<f64, (Contact, f64)> {
        let span = (0..DOF).map(|k| (b[k] - a[k]).abs()).fold(0.0, f64::max);
        let steps = ((span / self.settings.check_step_rad).ceil() as usize).max(1);
        // The goal first: most rejections happen there, and it is one check instead of a path.
        if let Some(c) = self.contact(b) {
            return Err((c, 1.0));
        }
        let mut length = 0.0;
        let mut last = self.camera_pose(a).translation.vector;
        for i in 0..=steps {
            let s = i as f64 / steps as f64;
            let q: Joints = std::array::from_fn(|k| a[k] + s * (b[k] - a[k]));
            if i > 0 && i < steps {
                if let Some(c) = self.contact(&q) {
                    return Err((c, s));
                }
            }
            let p = self.camera_pose(&q).translation.vector;
            length += (p - last).norm();
            last = p;
        }
        Ok(length)
    }

    /// Plans the motion from `current` to the world camera pose: the nearest IK solution whose
    /// path is collision-free (the others are tried in order of distance).
    pub fn plan(&self, current: &Joints, camera_world: &Isometry3<f64>) -> Result<JointPath, MotionFailure> {
        let sols = self.solutions(current, camera_world)?;
        let mut first_contact = None;
        for goal in sols {
            match self.check_path(current, &goal) {
                Ok(camera_path_m) => {
                    let duration_s = self.move_time_s(current, &goal, self.settings.speed_fraction);
                    return Ok(JointPath { start: *current, goal, duration_s, camera_path_m });
                }
                Err(c) => {
                    first_contact.get_or_insert(c);
                }
            }
        }
        let (contact, at) = first_contact.expect("at least one solution was tried");
        Err(MotionFailure::Collision { contact, at: PathPoint(at) })
    }
}
