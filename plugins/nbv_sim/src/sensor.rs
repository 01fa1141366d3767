//! The simulated RGB-D camera: colour, depth, part instance and class per pixel, by ray casting.

use nalgebra::{Isometry3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use nbv_core::camera::CameraIntrinsics;
use nbv_core::frame::DepthImage;

use crate::raycast::SceneRaycaster;

/// Gaussian depth noise with a standard deviation growing with range:
/// σ(z) = `sigma_at_zero_m` + `sigma_per_m2` · z² (z in metres).
///
/// The defaults (0.5 mm + 1.5 mm/m² · z², so 0.7 mm at 0.35 m and 1.3 mm at 0.75 m) stay within
/// the L515 data sheet's depth accuracy at these short ranges; set both to 0 for exact depth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthNoise {
    /// σ at zero range, metres.
    pub sigma_at_zero_m: f64,
    /// Growth of σ with squared range, 1/m.
    pub sigma_per_m2: f64,
}

impl Default for DepthNoise {
    fn default() -> Self {
        Self { sigma_at_zero_m: 0.0005, sigma_per_m2: 0.0015 }
    }
}

impl DepthNoise {
    /// No noise.
    pub const NONE: DepthNoise = DepthNoise { sigma_at_zero_m: 0.0, sigma_per_m2: 0.0 };

    /// σ at depth `z_m`.
    pub fn sigma_m(&self, z_m: f64) -> f64 {
        self.sigma_at_zero_m + self.sigma_per_m2 * z_m * z_m
    }
}

/// Marks a pixel without a surface in [`RgbdFrame::part`].
pub const NO_PART: u32 = u32::MAX;

/// One rendered frame.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbdFrame {
    /// sRGB colour per pixel.
    pub color: Vec<[u8; 3]>,
    /// Depth (z, metres; 0 = no surface within the maximum range, NaN = a surface nearer than
    /// the minimum range, which the sensor cannot measure).
    pub depth: DepthImage,
    /// Segmentation class per pixel ([`crate::plant::PartKind::segmentation_id`], 0 = none).
    pub segmentation: Vec<u16>,
    /// Part index per pixel ([`NO_PART`] = none), the instance image.
    pub part: Vec<u32>,
    /// The camera-to-world pose it was taken from.
    pub pose: Isometry3<f64>,
}

/// Renders a frame from `pose` on all cores; noise is seeded by (`seed`, row), so the result does
/// not depend on the number of threads.
pub fn render_frame(
    scene: &SceneRaycaster,
    intrinsics: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    noise: &DepthNoise,
    seed: u64,
) -> RgbdFrame {
    let w = intrinsics.width as usize;
    let h = intrinsics.height as usize;
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let origin = pose.translation.vector;
    let max_t = intrinsics.max_depth_m * 2.0;
    let light = Vector3::new(0.3, 0.4, 1.0).normalize();
    let rows: Vec<(Vec<[u8; 3]>, Vec<f32>, Vec<u16>, Vec<u32>)> = (0..h)
        .into_par_iter()
        .map(|v| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (v as u64).wrapping_mul(0xA24B_AED4_963E_E407));
            let mut color = vec![[0u8; 3]; w];
            let mut depth = vec![0f32; w];
            let mut seg = vec![0u16; w];
            let mut part = vec![NO_PART; w];
            for u in 0..w {
                let ray = intrinsics.pixel_ray(u as f64, v as f64);
                let n = ray.norm();
                let d = rot * (ray / n);
                let Some(hit) = scene.cast(&origin, &d, max_t) else { continue };
                let info = &scene.parts()[hit.part as usize];
                let mut z = hit.distance_m / n;
                let sigma = noise.sigma_m(z);
                if sigma > 0.0 {
                    let g: f64 = StandardNormal.sample(&mut rng);
                    z += sigma * g;
                }
                if z < intrinsics.min_depth_m {
                    // A surface too close to measure: "invalid", not "nothing there".
                    depth[u] = f32::NAN;
                } else if z <= intrinsics.max_depth_m {
                    depth[u] = z as f32;
                }
                let shade = 0.35 + 0.65 * hit.normal.dot(&light).abs().max(hit.normal.dot(&d).abs() * 0.8);
                let base = info.kind.color();
                color[u] = base.map(|c| (c as f64 * shade).min(255.0) as u8);
                seg[u] = info.kind.segmentation_id();
                part[u] = hit.part;
            }
            (color, depth, seg, part)
        })
        .collect();
    let mut frame = RgbdFrame {
        color: Vec::with_capacity(w * h),
        depth: DepthImage { width: intrinsics.width, height: intrinsics.height, depth_m: Vec::with_capacity(w * h) },
        segmentation: Vec::with_capacity(w * h),
        part: Vec::with_capacity(w * h),
        pose: *pose,
    };
    for (c, d, s, p) in rows {
        frame.color.extend(c);
        frame.depth.depth_m.extend(d);
        frame.segmentation.extend(s);
        frame.part.extend(p);
    }
    frame
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{MeshData, PartKind};
    use nbv_core::camera::Viewpoint;

    #[test]
    fn depth_of_a_known_box_matches_the_analytic_value() {
        // A box whose front face is the plane x = 0.40 m, camera at the origin looking along +x.
        let cube = MeshData::cuboid(&Vector3::new(0.45, 0.0, 0.0), &Vector3::new(0.1, 0.4, 0.3));
        let scene = SceneRaycaster::new([(PartKind::Occluder, None, &cube)]).unwrap();
        let k = CameraIntrinsics::realsense_l515();
        let vp = Viewpoint::new(Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0));
        let frame = render_frame(&scene, &k, &vp.pose(), &DepthNoise::NONE, 0);
        let mut checked = 0;
        for v in (0..k.height).step_by(7) {
            for u in (0..k.width).step_by(7) {
                let ray = k.pixel_ray(u as f64, v as f64);
                // Analytic: the face spans y ∈ [−0.2, 0.2], z ∈ [−0.15, 0.15] at x = 0.40. In
                // camera coordinates x_cam = −y_world and y_cam = −z_world, z_cam = x_world.
                let (yw, zw) = (-ray.x * 0.40, -ray.y * 0.40);
                let inside = yw.abs() < 0.199 && zw.abs() < 0.149;
                let d = frame.depth.at(u, v) as f64;
                if inside {
                    assert!((d - 0.40).abs() < 1e-3, "pixel ({u},{v}) depth {d}");
                    assert_eq!(frame.segmentation[(v * k.width + u) as usize], PartKind::Occluder.segmentation_id());
                    checked += 1;
                } else if yw.abs() > 0.201 || zw.abs() > 0.151 {
                    assert_eq!(d, 0.0, "pixel ({u},{v}) should see nothing");
                }
            }
        }
        assert!(checked > 1000);
    }

    #[test]
    fn noise_is_seeded_and_thread_independent() {
        let cube = MeshData::cuboid(&Vector3::new(0.45, 0.0, 0.0), &Vector3::new(0.1, 0.4, 0.3));
        let scene = SceneRaycaster::new([(PartKind::Occluder, None, &cube)]).unwrap();
        let k = CameraIntrinsics::realsense_l515().downscaled(4);
        let vp = Viewpoint::new(Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0));
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let a = one.install(|| render_frame(&scene, &k, &vp.pose(), &DepthNoise::default(), 5));
        let b = render_frame(&scene, &k, &vp.pose(), &DepthNoise::default(), 5);
        assert_eq!(a, b);
        let c = render_frame(&scene, &k, &vp.pose(), &DepthNoise::default(), 6);
        assert_ne!(a.depth, c.depth);
    }
}
