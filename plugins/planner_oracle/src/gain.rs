//! The true gain of a view: how many ROI voxels not yet observed its rays would cross or end
//! in, cast against the real scene. Pure functions, without Bevy.
//!
//! A pixel's segment is the fusion's: from the camera to the surface it sees when that lies
//! within the camera's depth range, to the maximum range when it sees none (where the map marks
//! free space on no return), and no segment for a surface nearer than the minimum range. The
//! segment is walked with the fusion's own voxel traversal ([`traverse_segment`]), so a pixel
//! marks exactly the voxels its ray would mark in the map. Depth noise is left out: the oracle
//! knows the true surface.

use nalgebra::Vector3;

use nbv_core::camera::{CameraIntrinsics, Viewpoint};
use nbv_core::fusion::traverse_segment;
use nbv_core::grid::VoxelGrid;
use nbv_sim::raycast::SceneRaycaster;

/// Surfaces are looked for up to twice the maximum range, as the sensor does, so that one just
/// beyond it reads as no return.
const SEARCH_RANGE_FACTOR: f64 = 2.0;

/// The most pixels along an image axis that span no more than `spacing_m` at `distance_m` from
/// the camera (at least 1): the stride that casts rays `spacing_m` apart there.
pub fn pixel_stride(intrinsics: &CameraIntrinsics, distance_m: f64, spacing_m: f64) -> u32 {
    let pixels = spacing_m * intrinsics.fx.min(intrinsics.fy) / distance_m.max(1e-9);
    (pixels.floor() as u32).max(1)
}

/// The ROI voxels not yet observed in `grid` that the camera at `view` would observe, counting
/// the rays of every `stride`-th pixel along each image axis that fall within the ROI's
/// projection (`stride` 1: every ray of the sensor's image there).
pub fn true_roi_gain(
    scene: &SceneRaycaster,
    grid: &VoxelGrid,
    intrinsics: &CameraIntrinsics,
    view: &Viewpoint,
    stride: u32,
) -> usize {
    let spec = grid.spec();
    let roi_box = *grid.roi_box();
    if roi_box.is_empty() {
        return 0;
    }
    let res = spec.resolution_m;
    let corner = |v: [usize; 3]| spec.min_m + Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64) * res;
    let (lo, hi) = (corner(roi_box.lo), corner(roi_box.hi));
    let pose = view.pose();
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let origin = pose.translation.vector;
    let (w, h) = (intrinsics.width as i64, intrinsics.height as i64);
    // The pixels whose rays can reach the ROI: its projection's bounding box, or the whole image
    // when a corner lies behind the camera plane.
    let (u0, u1, v0, v1) = match intrinsics.project_box(&rot.transpose(), &origin, &lo, &hi, 1e-6) {
        Some((u0, u1, v0, v1)) => (
            (u0.floor() as i64).clamp(0, w),
            (u1.ceil() as i64 + 1).clamp(0, w),
            (v0.floor() as i64).clamp(0, h),
            (v1.ceil() as i64 + 1).clamp(0, h),
        ),
        None => (0, w, 0, h),
    };
    let dims = roi_box.dims();
    let mut counted = vec![false; roi_box.len()];
    let mut gain = 0;
    let free_on_no_return = grid.params().free_space_on_no_return;
    let stride = stride.max(1) as usize;
    for v in (v0..v1).step_by(stride) {
        for u in (u0..u1).step_by(stride) {
            let ray = intrinsics.pixel_ray(u as f64, v as f64);
            let norm = ray.norm();
            let dir = rot * ray / norm;
            let hit = scene.cast(&origin, &dir, intrinsics.max_depth_m * SEARCH_RANGE_FACTOR);
            let z = hit.map(|hit| hit.distance_m / norm);
            let end = match z {
                Some(z) if z < intrinsics.min_depth_m => continue,
                Some(z) if z <= intrinsics.max_depth_m => origin + rot * (ray * z),
                _ if free_on_no_return => origin + rot * (ray * intrinsics.max_depth_m),
                _ => continue,
            };
            // Only the stretch inside the ROI's box (padded by a voxel) can mark an ROI voxel.
            let Some((from, to)) =
                clip_to_box(&origin, &end, &(lo - Vector3::repeat(res)), &(hi + Vector3::repeat(res)))
            else {
                continue;
            };
            traverse_segment(spec, &from, &to, |idx, _| {
                let voxel = spec.unlinear(idx);
                if roi_box.contains(voxel) && !grid.is_observed(voxel) {
                    let local = (voxel[0] - roi_box.lo[0])
                        + dims[0] * ((voxel[1] - roi_box.lo[1]) + dims[1] * (voxel[2] - roi_box.lo[2]));
                    if !counted[local] {
                        counted[local] = true;
                        gain += 1;
                    }
                }
            });
        }
    }
    gain
}

/// The part of the segment `a`–`b` inside the box `[lo, hi]` (slab clipping), if any.
fn clip_to_box(
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    lo: &Vector3<f64>,
    hi: &Vector3<f64>,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let d = b - a;
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for k in 0..3 {
        if d[k].abs() < 1e-15 {
            if a[k] < lo[k] || a[k] > hi[k] {
                return None;
            }
        } else {
            let (u, v) = ((lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]);
            t0 = t0.max(u.min(v));
            t1 = t1.min(u.max(v));
        }
    }
    (t0 <= t1).then(|| (a + d * t0, a + d * t1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nbv_sim::config::{OccluderSide, TrialConfig};
    use nbv_sim::scene::SceneTruth;
    use nbv_sim::sensor::{render_frame_by_rays, DepthNoise};

    /// With every pixel's ray, the true gain is what fusing the view's noise-free frame adds to
    /// the ROI's observed voxels. Depth images hold `f32`, which moves a segment's end by up to
    /// about 0.1 µm, so a voxel on a surface's edge may fall either way: a 1 % tolerance.
    #[test]
    fn the_true_gain_is_what_fusing_the_noise_free_frame_adds() {
        let config = TrialConfig::occlusion(Some(OccluderSide::Left));
        let truth = SceneTruth::build(&config).unwrap();
        let intrinsics = config.camera.downscaled(4);
        let mut grid = VoxelGrid::new(truth.grid, truth.roi, config.fusion).unwrap();
        let observed = |g: &VoxelGrid| g.roi_box().iter().filter(|v| g.is_observed(*v)).count();
        let views = [
            truth.start_view,
            Viewpoint::new(truth.start_view.camera_m + Vector3::new(0.0, 0.15, 0.1), truth.roi.centre_m),
            Viewpoint::new(truth.start_view.camera_m + Vector3::new(0.0, -0.15, 0.1), truth.roi.centre_m),
        ];
        // From the start and from below, the camera sees into the ROI; from above, the box hides
        // it (a gain of nothing, which fusing confirms).
        let mut seen = Vec::new();
        for view in views {
            let gain = true_roi_gain(&truth.raycaster, &grid, &intrinsics, &view, 1);
            let before = observed(&grid);
            let frame = render_frame_by_rays(&truth.raycaster, &intrinsics, &view.pose(), &DepthNoise::NONE, 0);
            nbv_core::fusion::fuse_depth(&mut grid, &intrinsics, &frame.pose, &frame.depth, None).unwrap();
            let added = observed(&grid) - before;
            seen.push(added);
            assert!((gain as f64 - added as f64).abs() <= 0.01 * added as f64, "gain {gain}, fused {added}");
            // Rays 4 pixels apart still find most of it.
            let coarse = true_roi_gain(&truth.raycaster, &grid, &intrinsics, &view, 4);
            assert!(coarse < gain.max(1), "nothing is left to see from the same view: {coarse}");
        }
        assert!(seen[0] > 1000 && seen[1] == 0 && seen[2] > 1000, "{seen:?}");
    }

    #[test]
    fn rays_are_spaced_the_same_at_the_roi_whatever_the_image() {
        let paper = CameraIntrinsics::realsense_l515();
        assert_eq!(pixel_stride(&paper, 0.35, 0.002), 3);
        assert_eq!(pixel_stride(&paper, 0.70, 0.002), 1);
        assert_eq!(pixel_stride(&paper.downscaled(4), 0.35, 0.002), 1);
        assert_eq!(pixel_stride(&paper, 0.35, 0.0), 1);
    }
}
