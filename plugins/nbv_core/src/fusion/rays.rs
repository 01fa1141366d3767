//! A frame's pixel segments: from the camera to each measured point, or to the maximum range.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::camera::CameraIntrinsics;
use crate::frame::DepthImage;
use crate::grid::GridSpec;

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

/// What the voxel tests need of one image row's segments, filled by [`FrameRays::fill_row`].
pub(super) struct RowSegments<'a> {
    /// Per pixel, 1 / (segment end − camera), componentwise.
    pub(super) inv_d: &'a mut [[f64; 3]],
    /// Per pixel, the segment's length (metres) as `f32`; −∞ without a segment.
    pub(super) lengths: &'a mut [f32],
    /// Per pixel, (end − grid minimum) / resolution: the grid coordinates of the end point
    /// (only meaningful where the segment ends on a surface).
    pub(super) end_grid: &'a mut [[f64; 3]],
    /// Per pixel, what its segment is.
    pub(super) kind: &'a mut [SegmentKind],
}

/// What a pixel's segment is, in [`RowSegments`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum SegmentKind {
    /// No segment: an unmeasurable pixel, or no return when free space is not marked.
    None,
    /// Free space to the maximum range (no return).
    Free,
    /// Ends on a measured surface.
    Hit,
}

impl FrameRays<'_> {
    /// Fills row `v` of the per-pixel segment data, the same bits as [`Self::segment`] gives.
    /// `ray_x[u]` is the x of pixel column u's unit-depth ray (`pixel_ray(u, ·).x`); `grid`
    /// places the end points in grid coordinates.
    ///
    /// The loop has no branches, so the compiler vectorises it; on x86-64 with AVX2 it runs a
    /// copy compiled for AVX2 (the same IEEE operations, so the same bits: no FMA is enabled).
    pub(super) fn fill_row(&self, v: usize, ray_x: &[f64], grid: &GridSpec, out: RowSegments<'_>) {
        #[cfg(target_arch = "x86_64")]
        if super::use_avx2() {
            // SAFETY: the CPU has AVX2, checked just above.
            unsafe { self.fill_row_avx2(v, ray_x, grid, out) };
            return;
        }
        self.fill_row_body(v, ray_x, grid, out);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn fill_row_avx2(&self, v: usize, ray_x: &[f64], grid: &GridSpec, out: RowSegments<'_>) {
        self.fill_row_body(v, ray_x, grid, out);
    }

    #[inline(always)]
    fn fill_row_body(&self, v: usize, ray_x: &[f64], grid: &GridSpec, out: RowSegments<'_>) {
        let k = self.intrinsics;
        let w = self.depth.width as usize;
        let depth = &self.depth.depth_m[v * w..(v + 1) * w];
        let ry = k.pixel_ray(0.0, v as f64).y;
        let (min_d, max_d, free) = (k.min_depth_m, k.max_depth_m, self.free_space_on_no_return);
        let (rot, origin) = (&self.rot, &self.origin);
        let n = w.min(ray_x.len()).min(out.inv_d.len()).min(out.lengths.len());
        let n = n.min(out.end_grid.len()).min(out.kind.len());
        for u in 0..n {
            let z = depth[u] as f64;
            let in_range = z >= min_d && z <= max_d;
            let valid = !z.is_nan() && (in_range || free);
            let zs = if in_range { z } else { max_d };
            // As in `segment`: end = origin + R · (ray · z).
            let ray = Vector3::new(ray_x[u], ry, 1.0);
            let end = origin + rot * (ray * zs);
            let d = end - origin;
            out.inv_d[u] = [1.0 / d.x, 1.0 / d.y, 1.0 / d.z];
            let len = d.norm() as f32;
            out.lengths[u] = if valid { len } else { f32::NEG_INFINITY };
            out.end_grid[u] = [
                (end.x - grid.min_m.x) / grid.resolution_m,
                (end.y - grid.min_m.y) / grid.resolution_m,
                (end.z - grid.min_m.z) / grid.resolution_m,
            ];
            out.kind[u] = if !valid {
                SegmentKind::None
            } else if in_range {
                SegmentKind::Hit
            } else {
                SegmentKind::Free
            };
        }
    }
}
