//! The pinhole RGB-D camera model and the look-at viewpoint parametrisation ξ = {p_c, p_t}.
//!
//! This is the only place in the project where the camera model lives: the renderer, the
//! fusion, the utility and the recorder all go through [`CameraIntrinsics`] and [`Viewpoint`].
//!
//! # Conventions
//! - World frame: right-handed, metres, **+z up** (the floor is z = 0).
//! - Camera (optical) frame: **+z forward** along the viewing direction, **+x right**, **+y down**
//!   in the image, as in OpenCV and ROS `*_optical_frame`s. Pixel (u, v) has its centre at
//!   integer coordinates; u grows to the right, v downwards.
//! - Depth images hold the z-distance along the optical axis in metres (as the RealSense does),
//!   not the Euclidean range.
//! - Roll is not controlled by ξ: the camera's x axis is kept horizontal (perpendicular to world
//!   +z), so the image's "down" points as much towards the floor as the viewing direction allows.
//!   When the viewing direction is (nearly) vertical the world +x axis is used as the reference
//!   instead, so the rotation stays defined everywhere.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::{ConfigError, CoreError};

/// Pinhole intrinsics and depth range of an RGB-D camera (pixels and metres).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraIntrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, in pixels.
    pub fx: f64,
    /// Focal length along y, in pixels.
    pub fy: f64,
    /// Principal point x, in pixels.
    pub cx: f64,
    /// Principal point y, in pixels.
    pub cy: f64,
    /// Nearest measurable depth in metres.
    pub min_depth_m: f64,
    /// Farthest measurable depth in metres.
    pub max_depth_m: f64,
}

impl Default for CameraIntrinsics {
    fn default() -> Self {
        Self::realsense_l515()
    }
}

impl CameraIntrinsics {
    /// The Intel RealSense L515 used in the paper: 960 × 540, depth 0.10–0.75 m.
    pub fn realsense_l515() -> Self {
        Self {
            width: 960,
            height: 540,
            fx: 685.50,
            fy: 685.64,
            cx: 485.36,
            cy: 270.73,
            min_depth_m: 0.10,
            max_depth_m: 0.75,
        }
    }

    /// The same camera with every image dimension divided by `factor` (intrinsics scaled too).
    pub fn downscaled(&self, factor: u32) -> Self {
        let f = factor.max(1) as f64;
        Self {
            width: (self.width / factor.max(1)).max(1),
            height: (self.height / factor.max(1)).max(1),
            fx: self.fx / f,
            fy: self.fy / f,
            cx: (self.cx + 0.5) / f - 0.5,
            cy: (self.cy + 0.5) / f - 0.5,
            ..*self
        }
    }

    /// Checks that the numbers describe a usable camera; the error names the field.
    pub fn validate(&self) -> Result<(), CoreError> {
        for (field, size) in [("width", self.width), ("height", self.height)] {
            if size == 0 {
                return Err(ConfigError::new(field, "must be at least 1 pixel").into());
            }
        }
        for (field, f) in [("fx", self.fx), ("fy", self.fy)] {
            ConfigError::require_positive(field, f)?;
        }
        for (field, c) in [("cx", self.cx), ("cy", self.cy)] {
            if !c.is_finite() {
                return Err(ConfigError::new(field, format!("must be finite, got {c}")).into());
            }
        }
        ConfigError::require_positive("min_depth_m", self.min_depth_m)?;
        ConfigError::require_above_m("max_depth_m", self.max_depth_m, "min_depth_m", self.min_depth_m)?;
        Ok(())
    }

    /// Number of pixels in one image.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Direction through pixel (u, v) in the camera frame, scaled so that its z component is 1.
    ///
    /// Multiplying it by a z-depth gives the 3D point in the camera frame.
    #[inline]
    pub fn pixel_ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Projects a point in the camera frame to pixel coordinates; `None` behind the camera.
    #[inline]
    pub fn project(&self, p_cam: &Vector3<f64>) -> Option<(f64, f64)> {
        if p_cam.z <= 1e-9 {
            return None;
        }
        Some((self.fx * p_cam.x / p_cam.z + self.cx, self.fy * p_cam.y / p_cam.z + self.cy))
    }

    /// Continuous pixel bounds (u0, u1, v0, v1) of the projection of the world box `[lo, hi]`
    /// seen from a camera at `origin` with world-to-camera rotation `world_to_camera`, or `None`
    /// when a corner lies within `min_depth_m` of the camera plane (the projection is unbounded).
    /// The box is convex, so its projection lies inside these bounds.
    pub fn project_box(
        &self,
        world_to_camera: &Matrix3<f64>,
        origin: &Vector3<f64>,
        lo: &Vector3<f64>,
        hi: &Vector3<f64>,
        min_depth_m: f64,
    ) -> Option<(f64, f64, f64, f64)> {
        let (mut u0, mut u1, mut v0, mut v1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for corner in crate::geometry::box_corners(lo, hi) {
            let pc = world_to_camera * (corner - origin);
            if pc.z <= min_depth_m {
                return None;
            }
            let (u, v) = (self.fx * pc.x / pc.z + self.cx, self.fy * pc.y / pc.z + self.cy);
            u0 = u0.min(u);
            u1 = u1.max(u);
            v0 = v0.min(v);
            v1 = v1.max(v);
        }
        Some((u0, u1, v0, v1))
    }
}

/// A 5-DoF viewpoint ξ = {p_c, p_t}: the camera at `camera_m` looking at `target_m` (metres, world).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Viewpoint {
    /// Camera position p_c in metres.
    pub camera_m: Vector3<f64>,
    /// Looked-at target position p_t in metres.
    pub target_m: Vector3<f64>,
}

/// The derivative of the camera's rotation matrix with respect to the six components of ξ.
///
/// `d_rotation[k]` is ∂R/∂ξ_k for ξ = (p_c.x, p_c.y, p_c.z, p_t.x, p_t.y, p_t.z).
#[derive(Clone, Copy, Debug)]
pub struct RotationJacobian {
    /// ∂R/∂ξ_k, one 3×3 matrix per component of ξ.
    pub d_rotation: [Matrix3<f64>; 6],
}

impl Viewpoint {
    /// Builds a viewpoint from camera and target positions in metres.
    pub fn new(camera_m: Vector3<f64>, target_m: Vector3<f64>) -> Self {
        Self { camera_m, target_m }
    }

    /// ξ = (p_c, p_t), metres.
    pub fn xi(&self) -> Vector6<f64> {
        Vector6::new(
            self.camera_m.x,
            self.camera_m.y,
            self.camera_m.z,
            self.target_m.x,
            self.target_m.y,
            self.target_m.z,
        )
    }

    /// The viewpoint ξ = (p_c, p_t) stands for, metres.
    pub fn from_xi(xi: &Vector6<f64>) -> Self {
        Self::new(xi.fixed_rows::<3>(0).into_owned(), xi.fixed_rows::<3>(3).into_owned())
    }

    /// Fails on a NaN/infinite component or when camera and target coincide.
    pub fn validate(&self) -> Result<(), CoreError> {
        if !self.xi().iter().all(|v| v.is_finite()) {
            return Err(CoreError::InvalidViewpoint(format!("non-finite viewpoint {self:?}")));
        }
        if (self.target_m - self.camera_m).norm() < 1e-6 {
            return Err(CoreError::InvalidViewpoint(format!("camera and target coincide at {:?}", self.camera_m)));
        }
        Ok(())
    }

    /// Unit viewing direction (camera → target).
    pub fn forward(&self) -> Vector3<f64> {
        (self.target_m - self.camera_m).normalize()
    }

    /// Rotation camera frame → world frame (columns: camera x, y, z axes in world coordinates).
    pub fn rotation(&self) -> Matrix3<f64> {
        look_at_rotation(&(self.target_m - self.camera_m)).0
    }

    /// The camera-to-world pose.
    pub fn pose(&self) -> Isometry3<f64> {
        let r = Rotation3::from_matrix_unchecked(self.rotation());
        Isometry3::from_parts(Translation3::from(self.camera_m), UnitQuaternion::from_rotation_matrix(&r))
    }

    /// Rotation and its exact derivative with respect to ξ (used by the utility gradient).
    pub fn rotation_with_jacobian(&self) -> (Matrix3<f64>, RotationJacobian) {
        let (r, d_dir) = look_at_rotation(&(self.target_m - self.camera_m));
        // The rotation depends on ξ only through the direction vector w = p_t − p_c:
        // ∂w/∂p_c = −I and ∂w/∂p_t = +I.
        let mut d_rotation = [Matrix3::zeros(); 6];
        for k in 0..3 {
            d_rotation[k] = -d_dir[k];
            d_rotation[k + 3] = d_dir[k];
        }
        (r, RotationJacobian { d_rotation })
    }

    /// Transforms a world point into the camera frame.
    pub fn world_to_camera(&self, p_world: &Vector3<f64>) -> Vector3<f64> {
        self.rotation().transpose() * (p_world - self.camera_m)
    }
}

/// Look-at rotation for direction `w` (not necessarily unit) and ∂R/∂w_k for k = x, y, z.
///
/// R = [x y z] with z = w/|w|, x = normalize(z × up), y = z × x, up = world +z (or world +x when
/// z is within ~0.6° of vertical).
fn look_at_rotation(w: &Vector3<f64>) -> (Matrix3<f64>, [Matrix3<f64>; 3]) {
    let n = w.norm().max(1e-12);
    let z = w / n;
    let up = if z.z.abs() > 0.99995 { Vector3::x() } else { Vector3::z() };
    let a = z.cross(&up);
    let an = a.norm().max(1e-12);
    let x = a / an;
    let y = z.cross(&x);
    let r = Matrix3::from_columns(&[x, y, z]);

    let mut d = [Matrix3::zeros(); 3];
    for (k, dk) in d.iter_mut().enumerate() {
        let e = Vector3::ith(k, 1.0);
        // d(w/|w|) = (I − z zᵀ) e / |w|
        let dz = (e - z * z[k]) / n;
        let da = dz.cross(&up);
        let dx = (da - x * x.dot(&da)) / an;
        let dy = dz.cross(&x) + z.cross(&dx);
        *dk = Matrix3::from_columns(&[dx, dy, dz]);
    }
    (r, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_axes_follow_the_documented_convention() {
        let vp = Viewpoint::new(Vector3::new(0.0, 0.0, 1.0), Vector3::new(1.0, 0.0, 1.0));
        let r = vp.rotation();
        assert!((r.column(2) - Vector3::x()).norm() < 1e-12, "z forward");
        assert!((r.column(0) + Vector3::y()).norm() < 1e-12, "x right is world -y when looking along +x");
        assert!((r.column(1) + Vector3::z()).norm() < 1e-12, "y down is world -z");
        assert!((r.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn projection_inverts_pixel_ray() {
        let k = CameraIntrinsics::realsense_l515();
        let p = k.pixel_ray(123.0, 456.0) * 0.4;
        let (u, v) = k.project(&p).unwrap();
        assert!((u - 123.0).abs() < 1e-9 && (v - 456.0).abs() < 1e-9);
    }

    #[test]
    fn rotation_jacobian_matches_finite_differences() {
        let vp = Viewpoint::new(Vector3::new(0.3, -0.4, 1.1), Vector3::new(0.0, 0.1, 0.9));
        let (_, jac) = vp.rotation_with_jacobian();
        let h = 1e-6;
        for k in 0..6 {
            let mut a = vp.xi();
            a[k] += h;
            let rp = Viewpoint::from_xi(&a).rotation();
            a[k] -= 2.0 * h;
            let rm = Viewpoint::from_xi(&a).rotation();
            let fd = (rp - rm) / (2.0 * h);
            assert!((fd - jac.d_rotation[k]).norm() < 1e-6, "component {k}: {fd} vs {}", jac.d_rotation[k]);
        }
    }

    #[test]
    fn vertical_view_is_well_defined() {
        let vp = Viewpoint::new(Vector3::new(0.0, 0.0, 1.0), Vector3::new(0.0, 0.0, 0.0));
        let r = vp.rotation();
        assert!(r.iter().all(|v| v.is_finite()));
        assert!((r.determinant() - 1.0).abs() < 1e-9);
    }
}
