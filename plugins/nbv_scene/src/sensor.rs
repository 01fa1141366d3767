//! The simulated RGB-D camera: colour, depth, part instance and class per pixel, by depth
//! buffering the scene's triangles (or, as the reference, by ray casting).

use nalgebra::{Isometry3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use nbv_core::camera::CameraIntrinsics;
use nbv_core::frame::DepthImage;

use crate::raster::{rasterize, NO_TRIANGLE};
use crate::raycast::{PartInfo, SceneRaycaster};

/// Gaussian depth noise with a standard deviation growing with range:
/// σ(z) = `sigma_at_zero_m` + `sigma_per_m2` · z² (z in metres).
///
/// The defaults (0.5 mm + 1.5 mm/m² · z², so 0.7 mm at 0.35 m and 1.3 mm at 0.75 m) stay within
/// the L515 data sheet's depth accuracy at these short ranges; set both to 0 for exact depth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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

/// Renders a frame from `pose` on all cores by depth-buffering the scene's triangles
/// ([`crate::raster`]); noise is seeded by (`seed`, row), so the result does not depend on the
/// number of threads.
pub fn render_frame(
    scene: &SceneRaycaster,
    intrinsics: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    noise: &DepthNoise,
    seed: u64,
) -> RgbdFrame {
    let buffer = rasterize(scene.triangles(), intrinsics, pose, max_ray_m(intrinsics));
    let w = intrinsics.width as usize;
    shade(scene.parts(), intrinsics, pose, noise, seed, |u, v, _, _| {
        let i = v * w + u;
        let t = buffer.triangle[i];
        (t != NO_TRIANGLE).then(|| SurfaceHit {
            z_m: buffer.depth_z_m[i],
            part: scene.triangle_part(t),
            normal: scene.triangle_normal(t),
        })
    })
}

/// The same frame as [`render_frame`], by casting one ray per pixel through the scene's BVH:
/// the reference the depth buffer is tested against (several times slower).
pub fn render_frame_by_rays(
    scene: &SceneRaycaster,
    intrinsics: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    noise: &DepthNoise,
    seed: u64,
) -> RgbdFrame {
    let origin = pose.translation.vector;
    let max_t = max_ray_m(intrinsics);
    shade(scene.parts(), intrinsics, pose, noise, seed, |_, _, d, ray_norm| {
        scene.cast(&origin, d, max_t).map(|hit| SurfaceHit {
            z_m: hit.distance_m / ray_norm,
            part: hit.part,
            normal: hit.normal,
        })
    })
}

/// Surfaces are looked for up to twice the maximum range, so that a surface just beyond it reads
/// as "no return" rather than as whatever lies behind.
/// One rendered image row: colour, depth (m), segmentation id and scene part per pixel.
type ImageRow = (Vec<[u8; 3]>, Vec<f32>, Vec<u16>, Vec<u32>);

fn max_ray_m(intrinsics: &CameraIntrinsics) -> f64 {
    intrinsics.max_depth_m * 2.0
}

/// The first surface a pixel sees.
struct SurfaceHit {
    /// Depth along the optical axis, metres.
    z_m: f64,
    /// Part index.
    part: u32,
    /// Unit surface normal (world; either side).
    normal: Vector3<f64>,
}

/// Turns per-pixel hits into a frame: range limits, seeded depth noise, shading and labels.
/// `hit(u, v, unit ray (world), norm of K⁻¹(u, v, 1))` gives the pixel's first surface.
fn shade(
    parts: &[PartInfo],
    intrinsics: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    noise: &DepthNoise,
    seed: u64,
    hit: impl Fn(usize, usize, &Vector3<f64>, f64) -> Option<SurfaceHit> + Sync,
) -> RgbdFrame {
    let w = intrinsics.width as usize;
    let h = intrinsics.height as usize;
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let light = Vector3::new(0.3, 0.4, 1.0).normalize();
    let rows: Vec<ImageRow> = (0..h)
        .into_par_iter()
        .map(|v| {
            let mut rng = ChaCha8Rng::seed_from_u64(nbv_core::seed::depth_noise_row(seed, v as u64));
            let mut color = vec![[0u8; 3]; w];
            let mut depth = vec![0f32; w];
            let mut seg = vec![0u16; w];
            let mut part = vec![NO_PART; w];
            for u in 0..w {
                let ray = intrinsics.pixel_ray(u as f64, v as f64);
                let n = ray.norm();
                let d = rot * (ray / n);
                let Some(surface) = hit(u, v, &d, n) else { continue };
                let kind = parts[surface.part as usize].kind;
                let mut z = surface.z_m;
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
                let normal = surface.normal;
                let shade = 0.35 + 0.65 * normal.dot(&light).abs().max(normal.dot(&d).abs() * 0.8);
                color[u] = kind.color().map(|c| (c as f64 * shade).min(255.0) as u8);
                seg[u] = kind.segmentation_id();
                part[u] = surface.part;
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

    /// The depth buffer sees what the ray caster sees: the same part at all but a few pixels
    /// (where a ray grazes a shared edge either neighbour is right), and the same depth to
    /// parry's single-precision hit distance.
    #[test]
    fn depth_buffer_matches_ray_casting_on_a_plant() {
        let truth = crate::scene::SceneTruth::build(&crate::config::TrialConfig::default_plant()).unwrap();
        let k = CameraIntrinsics::realsense_l515();
        for (i, pose) in [
            truth.start_view.pose(),
            Viewpoint::new(truth.start_view.camera_m + Vector3::new(0.0, 0.1, 0.1), truth.roi.centre_m).pose(),
        ]
        .iter()
        .enumerate()
        {
            let fast = render_frame(&truth.raycaster, &k, pose, &DepthNoise::NONE, 0);
            let reference = render_frame_by_rays(&truth.raycaster, &k, pose, &DepthNoise::NONE, 0);
            let mut different_part = 0;
            let mut hits = 0;
            let mut worst = 0.0f64;
            for p in 0..fast.part.len() {
                if fast.part[p] != reference.part[p] {
                    different_part += 1;
                    continue;
                }
                if fast.part[p] != NO_PART {
                    hits += 1;
                    let (a, b) = (fast.depth.depth_m[p], reference.depth.depth_m[p]);
                    if a.is_finite() && b.is_finite() {
                        worst = worst.max((a - b).abs() as f64);
                    }
                }
            }
            assert!(hits > 50_000, "view {i}: the plant fills part of the image ({hits} pixels)");
            assert!(different_part * 2000 < fast.part.len(), "view {i}: {different_part} pixels disagree");
            // Measured: 1 of 518 400 pixels disagrees and depths differ by ≤ 2e-5 m (parry works in
            // f32, and grazing triangles magnify its rounding). 0.1 mm is far below the 2 mm voxel
            // and the 0.7 mm depth noise.
            assert!(worst < 1e-4, "view {i}: depth differs by {worst} m");
        }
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
