//! Closed-form inverse kinematics for a 6-axis arm with a spherical wrist (the IRB 1200's).
//!
//! The geometry is read from the model at zero joints, not hard-coded: joint 1 rotates about z
//! of the shoulder frame, joints 2 and 3 about parallel y axes in the arm plane, and joints
//! 4, 5, 6 (axes x, y, x) intersect at the wrist centre W. Then
//! 1. W follows from the camera pose (W is fixed in the flange frame);
//! 2. joint 1 points the arm plane at W (two choices: front and back);
//! 3. joints 2 and 3 place W with a planar two-link solve (elbow up or down);
//! 4. joints 4, 5, 6 are the x-y-x Euler angles of the remaining rotation (two choices).
//!
//! Up to eight solutions; each is checked against forward kinematics before it is returned, so
//! an inconsistency can only lose a solution, never return a wrong one. Joints whose range
//! spans more than 2π are offered at the turn (±2π) nearest the current joints.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Vector2, Vector3};

use crate::model::{ArmModel, JointMotion, Joints, DOF};
use crate::RobotError;

/// The solver's miss (its type lives with the carriers' answers, as its text is one of them).
pub use nbv_core::motion::OutOfReach;

/// Tolerance of the FK check of each IK solution (metres and radians).
pub const IK_TOLERANCE: f64 = 1e-7;

/// The arm's geometry as the closed-form solver needs it.
#[derive(Clone, Debug, PartialEq)]
pub struct WristIk {
    /// Shoulder frame: joint 1's frame at zero, in the root frame.
    shoulder: Isometry3<f64>,
    /// Joint 2's position in the arm plane (x, z), shoulder frame.
    joint2: Vector2<f64>,
    /// Upper arm: joint 2 → joint 3 at zero joints (x, z).
    upper: Vector2<f64>,
    /// Forearm: joint 3 → wrist centre at zero joints (x, z).
    fore: Vector2<f64>,
    /// Wrist centre in the camera frame.
    wrist_in_camera: Vector3<f64>,
    /// Rotation from link 6 to the camera frame.
    camera_in_link6: Rotation3<f64>,
    /// Index of link 4 (child of joint 4).
    link4: usize,
}

/// Angle of a vector in the x-z plane measured from +z towards +x (a rotation about +y adds to it).
fn plane_angle(v: &Vector2<f64>) -> f64 {
    v.x.atan2(v.y)
}

/// Rotates (x, z) about +y by `a`.
fn rot_y(v: &Vector2<f64>, a: f64) -> Vector2<f64> {
    let (s, c) = a.sin_cos();
    Vector2::new(c * v.x + s * v.y, -s * v.x + c * v.y)
}

/// Wraps to (−π, π].
fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

impl WristIk {
    /// Reads the solver's geometry from a model; errors when the arm is not of this kind.
    pub fn new(model: &ArmModel) -> Result<Self, RobotError> {
        let unsupported = |why: String| RobotError::Kinematics(format!("closed-form IK needs {why}"));
        let axes: Vec<(Vector3<f64>, usize)> = model
            .joints
            .iter()
            .filter_map(|j| match j.motion {
                JointMotion::Revolute { axis, index } => Some((axis.into_inner(), index)),
                JointMotion::Fixed => None,
            })
            .collect();
        let expected = [Vector3::z(), Vector3::y(), Vector3::y(), Vector3::x(), Vector3::y(), Vector3::x()];
        for (axis, index) in &axes {
            if (axis - expected[*index]).norm() > 1e-9 {
                return Err(unsupported(format!(
                    "joint axes z, y, y, x, y, x in the joint frames; {} has {:?}",
                    model.joint_names[*index],
                    axis.as_slice()
                )));
            }
        }
        let zero = [0.0; DOF];
        let poses = model.link_poses(&zero);
        let l = model.actuated_links;
        let shoulder = poses[l[0]];
        // Joint origins of joints 2..=6 must not be rotated relative to their parents at zero, so
        // that all axes are expressed in one frame (true for ABB's URDFs).
        for k in 1..DOF {
            let r = shoulder.rotation.inverse() * poses[l[k]].rotation;
            if r.angle() > 1e-9 {
                return Err(unsupported(format!(
                    "joint frames 2–6 aligned with joint 1's at zero; {} is rotated",
                    model.joint_names[k]
                )));
            }
        }
        let local =
            |link: usize| shoulder.inverse_transform_point(&Point3::from(poses[link].translation.vector)).coords;
        let (p2, p3, w, p4, p6) = (local(l[1]), local(l[2]), local(l[4]), local(l[3]), local(l[5]));
        for (name, p) in [("joint 2", p2), ("joint 3", p3), ("the wrist centre", w)] {
            if p.y.abs() > 1e-9 {
                return Err(unsupported(format!("no lateral offset; {name} is {:.4} m off the arm plane", p.y)));
            }
        }
        // A shoulder offset a1 (p2.x) is supported by the plane solve below; a lateral one was
        // refused above.
        // Wrist: joint 4's and joint 6's x axes must pass through joint 5's origin.
        for (name, p) in [("joint 4", p4), ("joint 6", p6)] {
            if (p.y - w.y).abs() > 1e-9 || (p.z - w.z).abs() > 1e-9 {
                return Err(unsupported(format!("a spherical wrist; the axis of {name} misses the wrist centre")));
            }
        }
        let camera0 = poses[model.camera_link];
        let wrist_world = poses[l[4]].translation.vector;
        let wrist_in_camera = camera0.inverse_transform_point(&Point3::from(wrist_world)).coords;
        let camera_in_link6 = (poses[l[5]].rotation.inverse() * camera0.rotation).to_rotation_matrix();
        Ok(Self {
            shoulder,
            joint2: Vector2::new(p2.x, p2.z),
            upper: Vector2::new(p3.x - p2.x, p3.z - p2.z),
            fore: Vector2::new(w.x - p3.x, w.z - p3.z),
            wrist_in_camera,
            camera_in_link6,
            link4: l[3],
        })
    }

    /// Reach of the wrist centre from joint 2: (min, max), metres.
    pub fn wrist_reach_m(&self) -> (f64, f64) {
        let (a, b) = (self.upper.norm(), self.fore.norm());
        ((a - b).abs(), a + b)
    }

    /// Every joint vector (limits not applied) whose camera frame is at `camera` (root frame).
    /// `current` resolves singular choices (joint 1 over the wrist, joint 4 at joint 5 = 0).
    pub fn solve(
        &self,
        model: &ArmModel,
        camera: &Isometry3<f64>,
        current: &Joints,
    ) -> Result<Vec<Joints>, OutOfReach> {
        let wrist_root = camera.transform_point(&Point3::from(self.wrist_in_camera));
        let w = self.shoulder.inverse_transform_point(&wrist_root).coords;
        let rho = (w.x * w.x + w.y * w.y).sqrt();
        let shoulder_choices: Vec<(f64, f64)> = if rho < 1e-9 {
            vec![(current[0], 0.0)]
        } else {
            let a = w.y.atan2(w.x);
            vec![(a, rho), (wrap(a + std::f64::consts::PI), -rho)]
        };
        let (a, b) = (self.upper, self.fore);
        let (ca, cb) = (a.dot(&b), a.x * b.y - a.y * b.x);
        let r = (ca * ca + cb * cb).sqrt();
        let phi = cb.atan2(ca);
        let mut out = Vec::new();
        let mut nearest_miss = f64::INFINITY;
        for (q1, x_plane) in shoulder_choices {
            let target = Vector2::new(x_plane, w.z) - self.joint2;
            let d2 = target.norm_squared();
            // |a + R(q3) b|² = |a|² + |b|² + 2 (ca cos q3 + cb sin q3) = d² → cos(q3 − φ) = k / r.
            let k = (d2 - a.norm_squared() - b.norm_squared()) / 2.0;
            let c = k / r;
            if c.abs() > 1.0 + 1e-12 {
                nearest_miss = nearest_miss.min(c.abs());
                continue;
            }
            let delta = c.clamp(-1.0, 1.0).acos();
            for q3 in [phi + delta, phi - delta] {
                let p = a + rot_y(&b, q3);
                let q2 = plane_angle(&target) - plane_angle(&p);
                let partial = [q1, q2, q3, 0.0, 0.0, 0.0];
                let r4 = model.link_poses(&partial)[self.link4].rotation.to_rotation_matrix();
                let m: Matrix3<f64> =
                    (r4.inverse() * camera.rotation.to_rotation_matrix() * self.camera_in_link6.inverse()).into_inner();
                for (q4, q5, q6) in xyx_euler(&m, current[3]) {
                    out.push([wrap(q1), wrap(q2), wrap(q3), wrap(q4), wrap(q5), wrap(q6)]);
                }
            }
        }
        if out.is_empty() {
            let (min_m, max_m) = self.wrist_reach_m();
            return Err(OutOfReach { wrist_distance_m: (Vector2::new(rho, w.z) - self.joint2).norm(), min_m, max_m });
        }
        // Keep only solutions that forward kinematics confirms.
        out.retain(|q| {
            let p = model.camera_pose(q);
            (p.translation.vector - camera.translation.vector).norm() < IK_TOLERANCE
                && p.rotation.angle_to(&camera.rotation) < IK_TOLERANCE
        });
        Ok(out)
    }
}

/// x-y-x Euler angles (α, β, γ) with M = Rx(α) Ry(β) Rx(γ): both branches, or one with α = `q4`
/// when β ≈ 0 or π (only α ± γ is defined there).
fn xyx_euler(m: &Matrix3<f64>, q4: f64) -> Vec<(f64, f64, f64)> {
    let s = (m[(1, 0)].powi(2) + m[(2, 0)].powi(2)).sqrt();
    if s < 1e-10 {
        // M = Rx(α ± γ) (β = 0) or Rx(α) Ry(π) Rx(γ).
        let beta = if m[(0, 0)] > 0.0 { 0.0 } else { std::f64::consts::PI };
        let total = m[(2, 1)].atan2(m[(1, 1)]);
        let gamma = if beta == 0.0 { total - q4 } else { q4 - total };
        return vec![(q4, beta, gamma)];
    }
    let beta = s.atan2(m[(0, 0)]);
    let alpha = m[(1, 0)].atan2(-m[(2, 0)]);
    let gamma = m[(0, 1)].atan2(m[(0, 2)]);
    vec![(alpha, beta, gamma), (alpha + std::f64::consts::PI, -beta, gamma + std::f64::consts::PI)]
}

/// Shifts each joint by whole turns to the value nearest `current` within its limits; `None`
/// when some joint has no turn inside its limits.
pub fn nearest_turns(model: &ArmModel, q: &Joints, current: &Joints) -> Option<Joints> {
    let mut out = *q;
    for k in 0..DOF {
        let lim = &model.limits[k];
        let mut best: Option<f64> = None;
        for turns in -2..=2 {
            let v = q[k] + turns as f64 * std::f64::consts::TAU;
            if v >= lim.lower_rad - 1e-9 && v <= lim.upper_rad + 1e-9 {
                let v = v.clamp(lim.lower_rad, lim.upper_rad);
                if best.is_none_or(|b| (v - current[k]).abs() < (b - current[k]).abs()) {
                    best = Some(v);
                }
            }
        }
        out[k] = best?;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xyx_decomposition_reproduces_the_matrix() {
        for (a, b, c) in [(0.3, 0.7, -1.2), (-2.0, -1.1, 2.5), (1.0, 1e-13, 0.5)] {
            let m = (Rotation3::from_axis_angle(&Vector3::x_axis(), a)
                * Rotation3::from_axis_angle(&Vector3::y_axis(), b)
                * Rotation3::from_axis_angle(&Vector3::x_axis(), c))
            .into_inner();
            for (x, y, z) in xyx_euler(&m, 0.2) {
                let back = Rotation3::from_axis_angle(&Vector3::x_axis(), x)
                    * Rotation3::from_axis_angle(&Vector3::y_axis(), y)
                    * Rotation3::from_axis_angle(&Vector3::x_axis(), z);
                assert!((back.into_inner() - m).norm() < 1e-9, "{a} {b} {c}");
            }
        }
    }
}
