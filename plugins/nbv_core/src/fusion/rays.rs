//! A frame's pixel segments: from the camera to each measured point, or to the maximum range.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::camera::CameraIntrinsics;
use crate::frame::DepthImage;

/// One pixel's segment: from the camera to its measured point, or to the maximum range.
#[derive(Clone, Copy)]
pub(super) struct PixelSegment {
    /// End point (metres, world).
    pub(super) end: Vector3<f64>,
    /// The segment ends on a measured surface (its end voxel is hit).
    pub(super) is_hit: bool,
}

/// What a frame's segments are computed from; every use recomputes them the same way, so all
/// agree bit for bit without storing 33 MB of end points.
pub(super) struct FrameRays<'a> {
    pub(super) intrinsics: &'a CameraIntrinsics,
    pub(super) depth: &'a DepthImage,
    pub(super) rot: nalgebra::Matrix3<f64>,
    pub(super) origin: Vector3<f64>,
    pub(super) free_space_on_no_return: bool,
}

impl FrameRays<'_> {
    /// The segment of pixel (u, v) at index `p`, or `None` for an unmeasurable pixel (NaN) or
    /// one without a return when free space is not marked.
    // Always inlined: returned through memory, the end point's halves were read back before
    // their stores retired (a store-forwarding stall, ~30 % of the per-pixel pass in `perf`).
    #[inline(always)]
    pub(super) fn segment(&self, u: usize, v: usize, p: usize) -> Option<PixelSegment> {
        let k = self.intrinsics;
        let z = self.depth.depth_m[p] as f64;
        let ray = k.pixel_ray(u as f64, v as f64);
        if z.is_nan() {
            None
        } else if z >= k.min_depth_m && z <= k.max_depth_m {
            Some(PixelSegment { end: self.origin + self.rot * (ray * z), is_hit: true })
        } else if self.free_space_on_no_return {
            Some(PixelSegment { end: self.origin + self.rot * (ray * k.max_depth_m), is_hit: false })
        } else {
            None
        }
    }

    /// Every pixel's segment, in parallel.
    pub(super) fn for_each(&self, f: impl Fn(PixelSegment) + Sync) {
        let w = self.depth.width as usize;
        (0..self.depth.height as usize).into_par_iter().for_each(|v| {
            for u in 0..w {
                if let Some(s) = self.segment(u, v, v * w + u) {
                    f(s);
                }
            }
        });
    }
}
