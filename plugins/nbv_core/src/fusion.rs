//! Fusing a depth + semantic frame into the [`VoxelGrid`] (paper §IV-B, OctoMap-style).
//!
//! Every pixel casts a ray from the camera to its measured point. The ray is clipped to the grid
//! and walked with the exact 3D-DDA of Amanatides & Woo (1987): each voxel it crosses gets a miss,
//! the voxel holding the measured point a hit. A pixel with no return (0, or a depth outside the
//! camera's range) marks free space up to the maximum range; an unmeasurable pixel (NaN) is
//! skipped.
//!
//! As in OctoMap's `insertPointCloud`, a voxel is updated at most once per frame, and a voxel that
//! is both hit and crossed in the same frame counts as hit. This makes the frame's effect the union
//! of per-ray sets, so the result is independent of the order in which rays run: rays are walked
//! on all cores into two shared bitsets, then the bitsets are applied voxel by voxel. The same
//! frames give the same grid bit for bit whatever the number of threads.

use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;

use crate::camera::CameraIntrinsics;
use crate::class::NodeClass;
use crate::frame::{DepthImage, PixelLabel};
use crate::grid::{GridSpec, VoxelGrid};
use crate::CoreError;

/// Per-frame hit and miss marks, one bit per voxel each.
pub(crate) struct FrameMarks {
    hit: Vec<AtomicU64>,
    miss: Vec<AtomicU64>,
    /// Per-pixel 1 / (segment end − camera), componentwise, of the last frame (kept to avoid
    /// re-allocating 12 MB per frame): all that the exact cube test needs of a segment.
    inv_d: Vec<[f64; 3]>,
    /// Per-pixel segment lengths (metres) as `f32`, −∞ without a segment: a 2 MB copy of the
    /// one field most voxel tests need, so they stay in cache (see [`length_at_least`]).
    lengths: Vec<f32>,
}

impl FrameMarks {
    pub(crate) fn new(voxels: usize) -> Self {
        let words = voxels.div_ceil(64);
        Self {
            hit: (0..words).map(|_| AtomicU64::new(0)).collect(),
            miss: (0..words).map(|_| AtomicU64::new(0)).collect(),
            inv_d: Vec::new(),
            lengths: Vec::new(),
        }
    }

    pub(crate) fn bytes(&self) -> usize {
        (self.hit.len() + self.miss.len()) * 8
            + self.inv_d.capacity() * std::mem::size_of::<[f64; 3]>()
            + self.lengths.capacity() * std::mem::size_of::<f32>()
    }

    fn clear(&mut self) {
        self.hit.par_iter_mut().for_each(|w| *w.get_mut() = 0);
        self.miss.par_iter_mut().for_each(|w| *w.get_mut() = 0);
    }

    #[inline]
    fn set(words: &[AtomicU64], idx: usize) {
        let w = &words[idx >> 6];
        let bit = 1u64 << (idx & 63);
        // Neighbouring rays cross the same voxels near the camera: a plain load first avoids
        // most of the (much slower) atomic read-modify-writes.
        if w.load(Ordering::Relaxed) & bit == 0 {
            w.fetch_or(bit, Ordering::Relaxed);
        }
    }

    /// Marks `len` consecutive voxels starting at `first` as missed (word-wise).
    fn set_run(&self, first: usize, len: usize) {
        let (mut i, end) = (first, first + len);
        while i < end {
            let w = i >> 6;
            let b0 = i & 63;
            let n = (64 - b0).min(end - i);
            let mask = if n == 64 { u64::MAX } else { ((1u64 << n) - 1) << b0 };
            let word = &self.miss[w];
            if word.load(Ordering::Relaxed) & mask != mask {
                word.fetch_or(mask, Ordering::Relaxed);
            }
            i += n;
        }
    }

    pub(crate) fn hit_word(&self, w: usize) -> u64 {
        self.hit[w].load(Ordering::Relaxed)
    }

    pub(crate) fn miss_word(&self, w: usize) -> u64 {
        self.miss[w].load(Ordering::Relaxed)
    }

    fn is_hit(&self, idx: usize) -> bool {
        self.hit[idx >> 6].load(Ordering::Relaxed) >> (idx & 63) & 1 == 1
    }

    fn is_miss(&self, idx: usize) -> bool {
        self.miss[idx >> 6].load(Ordering::Relaxed) >> (idx & 63) & 1 == 1
    }
}

/// What one fused frame did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FusionStats {
    /// Pixels with a valid depth return.
    pub valid_pixels: usize,
    /// Pixels that marked free space to the maximum range.
    pub free_rays: usize,
    /// Voxels updated as occupied.
    pub voxels_hit: usize,
    /// Voxels updated as free.
    pub voxels_missed: usize,
}

/// The voxels a segment crosses, in order, as `(voxel, is_endpoint_voxel)`.
///
/// The segment runs from `from` to `to` (metres) and is clipped to the grid. `is_endpoint_voxel`
/// is true only for the voxel containing `to`, when `to` lies inside the grid.
pub fn traverse_segment(spec: &GridSpec, from: &Vector3<f64>, to: &Vector3<f64>, mut visit: impl FnMut(usize, bool)) {
    let d = to - from;
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let gmax = spec.max_m();
    for k in 0..3 {
        if d[k].abs() < 1e-15 {
            if from[k] < spec.min_m[k] || from[k] >= gmax[k] {
                return;
            }
        } else {
            let a = (spec.min_m[k] - from[k]) / d[k];
            let b = (gmax[k] - from[k]) / d[k];
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
    }
    if t0 > t1 {
        return;
    }
    let end_inside = t1 >= 1.0 && spec.voxel_of(to).is_some();
    let res = spec.resolution_m;
    let dims = [spec.dims[0] as i64, spec.dims[1] as i64, spec.dims[2] as i64];
    let cell = |t: f64, k: usize| -> i64 {
        let g = ((from[k] + t * d[k] - spec.min_m[k]) / res).floor() as i64;
        g.clamp(0, dims[k] - 1)
    };
    let mut v = [cell(t0, 0), cell(t0, 1), cell(t0, 2)];
    let v_end = [cell(t1, 0), cell(t1, 1), cell(t1, 2)];
    let mut remaining = [0i64; 3];
    let mut step = [0i64; 3];
    let mut t_max = [f64::INFINITY; 3];
    let mut t_delta = [f64::INFINITY; 3];
    let stride = [1i64, dims[0], dims[0] * dims[1]];
    for k in 0..3 {
        remaining[k] = (v_end[k] - v[k]).abs();
        if d[k] > 0.0 {
            step[k] = 1;
            t_max[k] = ((spec.min_m[k] + (v[k] + 1) as f64 * res) - from[k]) / d[k];
            t_delta[k] = res / d[k];
        } else if d[k] < 0.0 {
            step[k] = -1;
            t_max[k] = ((spec.min_m[k] + v[k] as f64 * res) - from[k]) / d[k];
            t_delta[k] = -res / d[k];
        }
        if remaining[k] == 0 {
            t_max[k] = f64::INFINITY;
        }
    }
    let mut idx = v[0] + v[1] * stride[1] + v[2] * stride[2];
    let mut left = remaining[0] + remaining[1] + remaining[2];
    while left > 0 {
        visit(idx as usize, false);
        // Step along the axis whose boundary comes first, among axes that still have to move,
        // so the walk ends exactly in the end voxel despite rounding.
        let k = if t_max[0] <= t_max[1] {
            if t_max[0] <= t_max[2] {
                0
            } else {
                2
            }
        } else if t_max[1] <= t_max[2] {
            1
        } else {
            2
        };
        v[k] += step[k];
        idx += step[k] * stride[k];
        remaining[k] -= 1;
        t_max[k] = if remaining[k] == 0 { f64::INFINITY } else { t_max[k] + t_delta[k] };
        left -= 1;
    }
    visit(idx as usize, end_inside);
}

/// How the voxels crossed by the frame's rays are found. Both give the same set.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FusionMethod {
    /// Voxel-centric: each candidate voxel looks for one pixel ray that crosses it, with the
    /// exact segment–cube test the DDA implies (the default; ~5× faster on a full frame).
    #[default]
    VoxelCentric,
    /// Ray-centric: walk every ray with [`traverse_segment`] (the reference).
    RayWalk,
}

/// Fuses one depth frame (and optionally its per-pixel semantic labels) taken from `pose`.
///
/// `pose` maps camera-frame points (see [`crate::camera`]) to world coordinates. `labels`, when
/// given, has one entry per pixel; pixels without one are treated as background.
pub fn fuse_depth(
    grid: &mut VoxelGrid,
    intrinsics: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    depth: &DepthImage,
    labels: Option<&[PixelLabel]>,
) -> Result<FusionStats, CoreError> {
    fuse_depth_with(grid, intrinsics, pose, depth, labels, FusionMethod::default())
}

/// One pixel's segment: from the camera to its measured point, or to the maximum range.
#[derive(Clone, Copy)]
struct PixelSegment {
    /// End point (metres, world).
    end: Vector3<f64>,
    /// The segment ends on a measured surface (its end voxel is hit).
    is_hit: bool,
}

/// What a frame's segments are computed from; every use recomputes them the same way, so all
/// agree bit for bit without storing 33 MB of end points.
struct FrameRays<'a> {
    intrinsics: &'a CameraIntrinsics,
    depth: &'a DepthImage,
    rot: nalgebra::Matrix3<f64>,
    origin: Vector3<f64>,
    free_space_on_no_return: bool,
}

impl FrameRays<'_> {
    /// The segment of pixel (u, v) at index `p`, or `None` for an unmeasurable pixel (NaN) or
    /// one without a return when free space is not marked.
    // Always inlined: returned through memory, the end point's halves were read back before
    // their stores retired (a store-forwarding stall, ~30 % of the per-pixel pass in `perf`).
    #[inline(always)]
    fn segment(&self, u: usize, v: usize, p: usize) -> Option<PixelSegment> {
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
    fn for_each(&self, f: impl Fn(PixelSegment) + Sync) {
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

/// [`fuse_depth`] with an explicit [`FusionMethod`].
pub fn fuse_depth_with(
    grid: &mut VoxelGrid,
    intrinsics: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    depth: &DepthImage,
    labels: Option<&[PixelLabel]>,
    method: FusionMethod,
) -> Result<FusionStats, CoreError> {
    if depth.width != intrinsics.width || depth.height != intrinsics.height {
        return Err(CoreError::InvalidInput(format!(
            "depth image is {}×{} but the camera is {}×{}",
            depth.width, depth.height, intrinsics.width, intrinsics.height
        )));
    }
    if labels.is_some_and(|l| l.len() != depth.depth_m.len()) {
        return Err(CoreError::InvalidInput("label image size differs from the depth image".into()));
    }
    if !pose.translation.vector.iter().all(|v| v.is_finite()) || !pose.rotation.coords.iter().all(|v| v.is_finite()) {
        return Err(CoreError::InvalidInput(format!("camera pose is not finite: {pose:?}")));
    }
    grid.scratch.clear();
    let spec = *grid.spec();
    let roi_box = *grid.roi_box();
    let params = *grid.params();
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let origin = pose.translation.vector;
    let w = depth.width as usize;

    let rays = FrameRays { intrinsics, depth, rot, origin, free_space_on_no_return: params.free_space_on_no_return };
    // Per pixel, what the voxel tests need: the segment's inverse direction and its length as
    // `f32`; and, for the voxel-centric method, its hit voxel. One pass, row by row.
    let mut inv_d = std::mem::take(&mut grid.scratch.inv_d);
    inv_d.resize(depth.depth_m.len(), [0.0; 3]);
    let mut lengths = std::mem::take(&mut grid.scratch.lengths);
    lengths.resize(depth.depth_m.len(), 0.0);
    let marks = &grid.scratch;
    let mark_hits = method == FusionMethod::VoxelCentric;
    let (valid_pixels, free_rays) = inv_d
        .par_chunks_mut(w)
        .zip(lengths.par_chunks_mut(w))
        .enumerate()
        .map(|(v, (inv_row, len_row))| {
            let mut counts = (0, 0);
            for u in 0..w {
                let Some(s) = rays.segment(u, v, v * w + u) else {
                    len_row[u] = f32::NEG_INFINITY;
                    continue;
                };
                let d = s.end - origin;
                inv_row[u] = [1.0 / d.x, 1.0 / d.y, 1.0 / d.z];
                len_row[u] = d.norm() as f32;
                if s.is_hit {
                    // The voxel holding the measured point.
                    if let Some(v) = mark_hits.then(|| spec.voxel_of(&s.end)).flatten() {
                        FrameMarks::set(&marks.hit, spec.linear(v[0], v[1], v[2]));
                    }
                    counts.0 += 1;
                } else {
                    counts.1 += 1;
                }
            }
            counts
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    let mut stats = FusionStats { valid_pixels, free_rays, ..Default::default() };

    match method {
        FusionMethod::RayWalk => walk_rays(&spec, &rays, marks),
        FusionMethod::VoxelCentric => {
            let near_m = near_walk_m(&spec, intrinsics);
            walk_near_parts(&spec, &rays, marks, near_m);
            mark_crossed_voxels(&spec, &rays, &inv_d, &lengths, marks, near_m);
        }
    }

    // Node-labelled hits in the ROI (the only voxels whose semantics can change, see grid docs).
    let mut best: Vec<Option<(f32, NodeClass)>> = vec![None; roi_box.len()];
    if let Some(labels) = labels {
        // Labels first: most pixels are background, and their segments need not be recomputed.
        for (p, l) in labels.iter().enumerate() {
            let Some(class) = l.class else { continue };
            let Some(seg) = rays.segment(p % w, p / w, p) else { continue };
            if !seg.is_hit {
                continue;
            }
            let Some(vox) = spec.voxel_of(&seg.end) else { continue };
            if !roi_box.contains(vox) {
                continue;
            }
            // Highest score wins, ties to the fruit node (order-free).
            let li = roi_box.local_index(vox);
            let better = match best[li] {
                None => true,
                Some((s, c)) => l.score > s || (l.score == s && class < c),
            };
            if better {
                best[li] = Some((l.score, class));
            }
        }
    }
    let words = spec.voxel_count().div_ceil(64);
    for wi in 0..words {
        let h = marks.hit_word(wi);
        stats.voxels_hit += h.count_ones() as usize;
        stats.voxels_missed += (marks.miss_word(wi) & !h).count_ones() as usize;
    }

    grid.scratch.inv_d = inv_d;
    grid.scratch.lengths = lengths;
    grid.apply_occupancy_marks();
    let background = params.background_prob;
    let marks = &grid.scratch;
    let flags: Vec<(bool, bool)> = roi_box
        .iter()
        .map(|v| {
            let idx = spec.linear(v[0], v[1], v[2]);
            (marks.is_hit(idx), marks.is_miss(idx))
        })
        .collect();
    grid.apply_semantic(|v| {
        let l = roi_box.local_index(v);
        match best[l] {
            Some((score, class)) => Some((Some(class), score as f64)),
            None if flags[l].0 || flags[l].1 => Some((None, background)),
            None => None,
        }
    });
    Ok(stats)
}

/// Ray-centric marking: walk every segment.
fn walk_rays(spec: &GridSpec, rays: &FrameRays, marks: &FrameMarks) {
    rays.for_each(|seg| {
        traverse_segment(spec, &rays.origin, &seg.end, |idx, endpoint| {
            if endpoint && seg.is_hit {
                FrameMarks::set(&marks.hit, idx);
            } else {
                FrameMarks::set(&marks.miss, idx);
            }
        });
    });
}

/// Voxels nearer than this to the camera (metres) are found by walking rays, farther ones
/// voxel-centrically (see [`near_walk_m`]). Kept small because every pixel's ray pays for the
/// walk whenever the camera is this close to the grid, as it is at the edge of the occlusion
/// experiment's camera region: 5 mm instead of 60 mm cut fusion there from about 115 to 65 ms
/// per frame.
const NEAR_WALK_M: f64 = 0.005;

/// Longest pixel ray of unit depth (an image corner): distance per metre of depth.
fn max_ray_norm(k: &CameraIntrinsics) -> f64 {
    let (w, h) = (k.width as f64, k.height as f64);
    [(0.0, 0.0), (w - 1.0, 0.0), (0.0, h - 1.0), (w - 1.0, h - 1.0)]
        .iter()
        .map(|&(u, v)| k.pixel_ray(u, v).norm())
        .fold(1.0, f64::max)
}

/// Distance from the camera (metres) within which voxels are found by walking rays: at least
/// [`NEAR_WALK_M`], and beyond 2ρ·|ray|max (ρ the voxel's half diagonal; 4.5 mm for the L515 at
/// 2 mm), so that every voxel touching the camera plane, whose pixel rectangle is huge and badly
/// bounded, is walked rather than tested voxel-centrically.
fn near_walk_m(spec: &GridSpec, k: &CameraIntrinsics) -> f64 {
    let half_diag = 0.5 * 3f64.sqrt() * spec.resolution_m;
    NEAR_WALK_M.max(2.0 * half_diag * max_ray_norm(k) * (1.0 + 1e-6))
}

/// Walks the first `near_m` (plus a voxel diagonal) of every segment, marking crossed
/// voxels as missed. Every voxel nearer than `near_m` that a full segment crosses, it
/// crosses within that length; every voxel the truncated walk visits, the full segment crosses.
/// (The measured end voxels are hit anyway, and hits win.) Costs nothing when the camera is
/// farther than that from the grid.
fn walk_near_parts(spec: &GridSpec, rays: &FrameRays, marks: &FrameMarks, near_m: f64) {
    let origin = &rays.origin;
    let limit = near_m + 2.0 * 3f64.sqrt() * spec.resolution_m;
    let near_lo = spec.min_m - Vector3::repeat(limit);
    let near_hi = spec.max_m() + Vector3::repeat(limit);
    if !(0..3).all(|k| origin[k] > near_lo[k] && origin[k] < near_hi[k]) {
        return;
    }
    rays.for_each(|seg| {
        let len = (seg.end - origin).norm();
        let end = if len > limit { origin + (seg.end - origin) * (limit / len) } else { seg.end };
        traverse_segment(spec, origin, &end, |idx, _| FrameMarks::set(&marks.miss, idx));
    });
}

/// Relative slack that makes a bound on an `f32`-rounded segment length hold for the exact
/// `f64` length (rounding to the nearest `f32` moves a value by at most 2⁻²⁴ of it).
const F32_LENGTH_SLACK: f64 = 1.0 / (1u64 << 22) as f64;

/// A lower bound (metres) on the segment length stored as `l` in [`FrameMarks::lengths`].
#[inline(always)]
fn length_at_least(l: f32) -> f64 {
    l as f64 * (1.0 - F32_LENGTH_SLACK)
}

/// An upper bound (metres) on the segment length stored as `l` in [`FrameMarks::lengths`].
#[inline(always)]
fn length_at_most(l: f32) -> f64 {
    l as f64 * (1.0 + F32_LENGTH_SLACK)
}

/// The exact predicate of the ray walk — does the segment cross the cube `[lo, hi]` with
/// positive length? — with a precomputed inverse direction (no divisions).
#[inline]
fn prepared_crosses(o: &Vector3<f64>, inv_d: &[f64; 3], lo: &Vector3<f64>, hi: &Vector3<f64>) -> bool {
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for k in 0..3 {
        let inv = inv_d[k];
        if inv.is_infinite() {
            if o[k] < lo[k] || o[k] >= hi[k] {
                return false;
            }
        } else {
            let a = (lo[k] - o[k]) * inv;
            let b = (hi[k] - o[k]) * inv;
            // Plain comparisons: neither is NaN (inv is finite here), so they pick what
            // `f64::min`/`max` would, without those functions' NaN handling.
            let (near, far) = if a < b { (a, b) } else { (b, a) };
            t0 = if near > t0 { near } else { t0 };
            t1 = if far < t1 { far } else { t1 };
        }
    }
    t0 < t1
}

/// `x.clamp(lo, hi)` for finite values with lo ≤ hi, without `f64::clamp`'s assertion and NaN
/// handling (the same result for such inputs).
#[inline(always)]
fn clamp_finite(x: f64, lo: f64, hi: f64) -> f64 {
    if x < lo {
        lo
    } else if x > hi {
        hi
    } else {
        x
    }
}

/// `max(⌈x⌉, 0)`, without the libm call that `ceil` is on the baseline x86-64 target (no SSE4.1).
/// (Casts here and in the voxel loop go through `i64`: a saturating `f64 → u64` cast is about
/// twice the instructions, and every value cast is a non-negative integer below 2⁵².)
#[inline(always)]
fn ceil_non_negative(x: f64) -> f64 {
    const EXACT: f64 = (1u64 << 52) as f64; // at and above this every f64 is an integer
    if x > 0.0 {
        if x >= EXACT {
            x
        } else {
            let t = (x as i64) as f64;
            if t < x {
                t + 1.0
            } else {
                t
            }
        }
    } else {
        0.0 // also for NaN
    }
}

/// `min(⌊x⌋, max)` for an integer `max` in `[0, 2⁵²)`, except that any negative result is −1
/// (callers only compare it with a non-negative lower bound); no libm call, like
/// [`ceil_non_negative`].
#[inline(always)]
fn floor_at_most(x: f64, max: f64) -> f64 {
    if x < max {
        if x >= 0.0 {
            (x as i64) as f64
        } else {
            -1.0
        }
    } else {
        max // also for NaN
    }
}

/// Voxel-centric marking of crossed voxels.
///
/// A pinhole ray crosses a convex cell only if its pixel lies inside the cell's projection, so
/// each voxel only needs the pixels in the bounding rectangle of its projected corners. Boxes of
/// 16³ voxels, and then the octants of undecided boxes down to 4³, are decided whole when they
/// can be: skipped when they project outside the image or lie farther from the camera than every
/// segment in their rectangle reaches (per-8 × 8-pixel-tile bounds on the segment lengths),
/// marked when every segment there reaches past them. Inside an undecided 4³ box, each voxel
/// first tries the pixel nearest to its centre's projection (usually enough), then the rest of
/// its rectangle. Every decision uses the exact segment–cube predicate of the ray walk, or a
/// bound that implies it, so the marked set is the same.
///
/// On the bench frame (`nbv bench`) the octant split took the instructions per frame from 0.97 G
/// to 0.73 G: a surface cuts a 16³ box, but most of its octants lie wholly in front or behind.
fn mark_crossed_voxels(
    spec: &GridSpec,
    rays: &FrameRays,
    inv_d: &[[f64; 3]],
    lengths: &[f32],
    marks: &FrameMarks,
    near_m: f64,
) {
    let (k, rot, origin) = (rays.intrinsics, &rays.rot, &rays.origin);
    const TILE: usize = 8;
    const BLOCK: usize = 16;
    const LEAF: usize = 4;
    let (w, h) = (k.width as usize, k.height as usize);
    let (tw, th) = (w.div_ceil(TILE), h.div_ceil(TILE));
    // Bounds on the shortest and longest segment per pixel tile (pixels without a segment have
    // length −∞, so every test against them fails).
    let tile_range: Vec<(f64, f64)> = (0..tw * th)
        .into_par_iter()
        .map(|t| {
            let (tx, ty) = (t % tw, t / tw);
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            for v in ty * TILE..((ty + 1) * TILE).min(h) {
                for &l in &lengths[v * w + tx * TILE..v * w + ((tx + 1) * TILE).min(w)] {
                    lo = lo.min(l);
                    hi = hi.max(l);
                }
            }
            (length_at_least(lo), length_at_most(hi))
        })
        .collect();
    let rect_range = |u0: usize, u1: usize, v0: usize, v1: usize| {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for ty in v0 / TILE..=v1 / TILE {
            for tx in u0 / TILE..=u1 / TILE {
                let (a, b) = tile_range[ty * tw + tx];
                lo = lo.min(a);
                hi = hi.max(b);
            }
        }
        (lo, hi)
    };
    let rect_max = |u0: usize, u1: usize, v0: usize, v1: usize| rect_range(u0, u1, v0, v1).1;
    // Beyond this depth the ray through the nearest pixel centre may miss a voxel's inscribed
    // ball: it passes within z·(√2/2)/f of the voxel centre, which must stay below res/2.
    let f_min = k.fx.min(k.fy);
    let sure_depth = spec.resolution_m * f_min / std::f64::consts::SQRT_2 * (1.0 - 1e-9);
    let rt = rot.transpose();
    // Pixel rectangle (inclusive, clipped) of pixel centres inside the projection of a world box.
    let rect_of = |lo: &Vector3<f64>, hi: &Vector3<f64>| -> Option<(usize, usize, usize, usize)> {
        let Some((u0, u1, v0, v1)) = k.project_box(&rt, origin, lo, hi, 1e-9) else {
            return Some((0, w - 1, 0, h - 1));
        };
        let (a, b) = (u0.ceil().max(0.0), u1.floor().min(w as f64 - 1.0));
        let (c, d) = (v0.ceil().max(0.0), v1.floor().min(h as f64 - 1.0));
        (a <= b && c <= d).then_some((a as usize, b as usize, c as usize, d as usize))
    };
    // The block lies nearer than `sure_depth` and projects at least a pixel inside the image.
    let block_inside = |lo: &Vector3<f64>, hi: &Vector3<f64>| -> bool {
        let near = (0..8).all(|n| {
            let c = Vector3::new(
                if n & 1 == 0 { lo.x } else { hi.x },
                if n & 2 == 0 { lo.y } else { hi.y },
                if n & 4 == 0 { lo.z } else { hi.z },
            );
            (rt * (c - origin)).z < sure_depth
        });
        near && k
            .project_box(&rt, origin, lo, hi, 1e-6)
            .is_some_and(|(u0, u1, v0, v1)| u0 >= 1.0 && v0 >= 1.0 && u1 <= w as f64 - 2.0 && v1 <= h as f64 - 2.0)
    };
    let res = spec.resolution_m;
    // Decides a whole box of voxels `[vlo, vhi)` when it can: nothing in it is crossed, or
    // everything is (then marks it). Returns true when the box is undecided.
    let undecided = |vlo: [usize; 3], vhi: [usize; 3]| -> bool {
        let blo = spec.min_m + Vector3::new(vlo[0] as f64, vlo[1] as f64, vlo[2] as f64) * res;
        let bhi = spec.min_m + Vector3::new(vhi[0] as f64, vhi[1] as f64, vhi[2] as f64) * res;
        let Some((u0, u1, v0, v1)) = rect_of(&blo, &bhi) else { return false };
        let closest = Vector3::from_fn(|a, _| origin[a].clamp(blo[a], bhi[a]));
        let (shortest, longest) = rect_range(u0, u1, v0, v1);
        if (closest - origin).norm() >= longest {
            return false;
        }
        // Whole-box acceptance: every voxel's nearest-pixel ray passes through its inscribed
        // ball (all of the box is nearer than `sure_depth` and projects well inside the
        // image) and every segment in the rectangle reaches past the box's farthest point.
        let farthest =
            Vector3::from_fn(
                |a, _| if (origin[a] - blo[a]).abs() > (origin[a] - bhi[a]).abs() { blo[a] } else { bhi[a] },
            );
        if (farthest - origin).norm() < near_m {
            return false;
        }
        if (farthest - origin).norm() < shortest && block_inside(&blo, &bhi) {
            for vk in vlo[2]..vhi[2] {
                for vj in vlo[1]..vhi[1] {
                    let first = spec.linear(vlo[0], vj, vk);
                    marks.set_run(first, vhi[0] - vlo[0]);
                }
            }
            return false;
        }
        true
    };
    // Every voxel of the box `[vlo, vhi)`, one at a time.
    // Camera-frame offsets of one voxel step along each grid axis (incremental projection).
    let (ax, ay, az) =
        (rt * Vector3::new(res, 0.0, 0.0), rt * Vector3::new(0.0, res, 0.0), rt * Vector3::new(0.0, 0.0, res));
    let half_diag = 0.5 * 3f64.sqrt() * res;
    // Camera-frame half extents of a voxel's bounding box (≤ ρ on each axis), padded for
    // rounding: every point of a voxel lies within pc ± ext.
    let ext = (ax.abs() + ay.abs() + az.abs()) * (0.5 * (1.0 + 1e-9));
    let each_voxel = |vlo: [usize; 3], vhi: [usize; 3]| {
        let first_centre = spec.centre_of(vlo);
        let pc_first = rt * (first_centre - origin);
        for vk in vlo[2]..vhi[2] {
            for vj in vlo[1]..vhi[1] {
                let mut pc = pc_first + ay * (vj - vlo[1]) as f64 + az * (vk - vlo[2]) as f64;
                let mut lo = spec.min_m + Vector3::new(vlo[0] as f64, vj as f64, vk as f64) * res;
                let mut idx = spec.linear(vlo[0], vj, vk);
                for _vi in vlo[0]..vhi[0] {
                    let hi = lo + Vector3::repeat(res);
                    let closest = Vector3::new(
                        clamp_finite(origin.x, lo.x, hi.x),
                        clamp_finite(origin.y, lo.y, hi.y),
                        clamp_finite(origin.z, lo.z, hi.z),
                    );
                    let reach = (closest - origin).norm();
                    if reach < near_m {
                        // Done by `walk_near_parts`.
                        pc += ax;
                        lo.x += res;
                        idx += 1;
                        continue;
                    }
                    // A segment shorter than the distance to the cube cannot cross it (pixels
                    // without one have length −∞); the compact length array says so first.
                    let crosses =
                        |p: usize| length_at_most(lengths[p]) > reach && prepared_crosses(origin, &inv_d[p], &lo, &hi);
                    let crossed = 'test: {
                        if pc.z <= half_diag.max(ext.z) {
                            // The cube touches the camera plane. Rays only reach its part with
                            // depth ≤ 2ρ, at most 2ρ·|ray|max from the camera, nearer than
                            // `near_m` ≤ `reach`: nothing crosses it.
                            break 'test false;
                        }
                        let inv_z = 1.0 / pc.z;
                        let (uc, vc) = (k.fx * pc.x * inv_z + k.cx, k.fy * pc.y * inv_z + k.cy);
                        // The pixel nearest to the projected centre first: usually enough.
                        let (un, vn) = (uc + 0.5, vc + 0.5);
                        if !(un >= 0.0 && vn >= 0.0 && un < w as f64 && vn < h as f64) {
                            // Centre outside the image: if the cube overlaps the image at all,
                            // the border pixel nearest to the centre is the likeliest to see it.
                            let p = (vn.clamp(0.0, h as f64 - 1.0) as i64 as usize) * w
                                + un.clamp(0.0, w as f64 - 1.0) as i64 as usize;
                            if crosses(p) {
                                break 'test true;
                            }
                        } else {
                            // Truncation is ⌊·⌋ here (both are ≥ 0), without a libm call.
                            let (ui, vi) = (un as i64 as usize, vn as i64 as usize);
                            let p = vi * w + ui;
                            // Sufficient: the ray passes strictly inside the voxel's inscribed ball
                            // and the segment reaches the ball's centre plane.
                            let (du, dv) = ((ui as f64 - uc) / k.fx, (vi as f64 - vc) / k.fy);
                            let off = pc.z * (du * du + dv * dv).sqrt();
                            let dist = pc.norm();
                            if off < 0.5 * res * (1.0 - 1e-9) && length_at_least(lengths[p]) > dist {
                                break 'test true;
                            }
                            if crosses(p) {
                                break 'test true;
                            }
                        }
                        // Otherwise every pixel within the projection of the voxel's camera-frame
                        // bounding box (z > 0 on all of it): x/z is monotonic in x and in z, so
                        // its extremes are at the box's corners, picked by the sign of x (and
                        // likewise for y). Half a pixel-millionth of slack for rounding.
                        let (iz_near, iz_far) = (1.0 / (pc.z - ext.z), 1.0 / (pc.z + ext.z));
                        let extreme = |lo: f64, hi: f64| {
                            (
                                lo * if lo >= 0.0 { iz_far } else { iz_near },
                                hi * if hi >= 0.0 { iz_near } else { iz_far },
                            )
                        };
                        let (xl, xh) = extreme(pc.x - ext.x, pc.x + ext.x);
                        let (yl, yh) = extreme(pc.y - ext.y, pc.y + ext.y);
                        let (a, b) = (
                            ceil_non_negative(k.fx * xl + k.cx - 1e-6),
                            floor_at_most(k.fx * xh + k.cx + 1e-6, w as f64 - 1.0),
                        );
                        let (c, d) = (
                            ceil_non_negative(k.fy * yl + k.cy - 1e-6),
                            floor_at_most(k.fy * yh + k.cy + 1e-6, h as f64 - 1.0),
                        );
                        if a > b || c > d {
                            break 'test false;
                        }
                        let (mut a, mut b, mut c, mut d) =
                            (a as i64 as usize, b as i64 as usize, c as i64 as usize, d as i64 as usize);
                        if (b - a + 1) * (d - c + 1) > 64 {
                            // Seen at a grazing angle the box bound is loose: use the corners.
                            let Some(r) = rect_of(&lo, &hi) else { break 'test false };
                            (a, b, c, d) = (r.0.max(a), r.1.min(b), r.2.max(c), r.3.min(d));
                            if a > b || c > d {
                                break 'test false;
                            }
                        }
                        if reach >= rect_max(a, b, c, d) {
                            break 'test false;
                        }
                        (c..=d).any(|v| (a..=b).any(|u| crosses(v * w + u)))
                    };
                    if crossed {
                        FrameMarks::set(&marks.miss, idx);
                    }
                    pc += ax;
                    lo.x += res;
                    idx += 1;
                }
            }
        }
    };
    // Blocks of BLOCK³ voxels; an undecided box is split into its eight octants, each decided
    // whole if it can be (a surface usually cuts only some of them), down to boxes of
    // LEAF³ voxels, which go voxel by voxel.
    let nb = spec.dims.map(|d| d.div_ceil(BLOCK));
    (0..nb[0] * nb[1] * nb[2]).into_par_iter().for_each(|b| {
        let bi = [b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1])];
        let vlo = bi.map(|x| x * BLOCK);
        let vhi = [0, 1, 2].map(|a| ((bi[a] + 1) * BLOCK).min(spec.dims[a]));
        // Depth-first, so at most 7 pending octants per level.
        let mut pending = vec![(vlo, vhi, BLOCK)];
        while let Some((vlo, vhi, size)) = pending.pop() {
            if !undecided(vlo, vhi) {
                continue;
            }
            if size <= LEAF {
                each_voxel(vlo, vhi);
                continue;
            }
            let half = size / 2;
            let mid = [0, 1, 2].map(|a| (vlo[a] + half).min(vhi[a]));
            for octant in 0..8 {
                let olo = [0, 1, 2].map(|a| if octant >> a & 1 == 0 { vlo[a] } else { mid[a] });
                let ohi = [0, 1, 2].map(|a| if octant >> a & 1 == 0 { mid[a] } else { vhi[a] });
                if (0..3).all(|a| olo[a] < ohi[a]) {
                    pending.push((olo, ohi, half));
                }
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{FusionParams, Roi};
    use rand::{Rng, SeedableRng};

    fn spec() -> GridSpec {
        GridSpec::centred(Vector3::zeros(), Vector3::new(0.05, 0.04, 0.06), 0.002).unwrap()
    }

    /// Voxels whose box the segment crosses with positive length (brute force).
    fn brute_force(spec: &GridSpec, a: &Vector3<f64>, b: &Vector3<f64>) -> Vec<usize> {
        let mut out = Vec::new();
        for idx in 0..spec.voxel_count() {
            let v = spec.unlinear(idx);
            let lo = spec.centre_of(v) - Vector3::repeat(spec.resolution_m / 2.0);
            let hi = lo + Vector3::repeat(spec.resolution_m);
            let (mut t0, mut t1) = (0.0f64, 1.0f64);
            let d = b - a;
            let mut ok = true;
            for k in 0..3 {
                if d[k].abs() < 1e-15 {
                    ok &= a[k] >= lo[k] && a[k] < hi[k];
                } else {
                    let p = (lo[k] - a[k]) / d[k];
                    let q = (hi[k] - a[k]) / d[k];
                    t0 = t0.max(p.min(q));
                    t1 = t1.min(p.max(q));
                }
            }
            if ok && t1 - t0 > 1e-9 {
                out.push(idx);
            }
        }
        out.sort();
        out
    }

    #[test]
    fn a_ray_visits_exactly_the_voxels_it_crosses() {
        let spec = spec();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..200 {
            let a = Vector3::from_fn(|_, _| rng.random_range(-0.05..0.05));
            let b = Vector3::from_fn(|_, _| rng.random_range(-0.05..0.05));
            let mut seen = Vec::new();
            let mut endpoints = 0;
            traverse_segment(&spec, &a, &b, |idx, end| {
                seen.push(idx);
                endpoints += end as usize;
            });
            let mut sorted = seen.clone();
            sorted.sort();
            sorted.dedup();
            assert_eq!(sorted.len(), seen.len(), "case {case}: a voxel visited twice");
            assert_eq!(sorted, brute_force(&spec, &a, &b), "case {case}: {a:?} -> {b:?}");
            let end_in = spec.voxel_of(&b).is_some();
            assert_eq!(endpoints, end_in as usize, "case {case}");
            if end_in {
                let v = spec.voxel_of(&b).unwrap();
                assert_eq!(*seen.last().unwrap(), spec.linear(v[0], v[1], v[2]));
            }
        }
    }

    #[test]
    fn fusing_a_wall_marks_free_space_then_the_hit() {
        let spec = spec();
        let roi = Roi { centre_m: Vector3::zeros(), edge_m: 0.02 };
        let mut grid = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
        let k = CameraIntrinsics::realsense_l515().downscaled(40);
        // Camera 0.2 m in front (−x) looking along +x at a wall at x = 0.01.
        let vp = crate::camera::Viewpoint::new(Vector3::new(-0.2, 0.0, 0.0), Vector3::zeros());
        let pose = vp.pose();
        let mut depth = DepthImage::new(k.width, k.height);
        for d in depth.depth_m.iter_mut() {
            *d = 0.211;
        }
        let stats = fuse_depth(&mut grid, &k, &pose, &depth, None).unwrap();
        assert_eq!(stats.valid_pixels, k.pixel_count());
        // Points along the ray of the pixel nearest the image centre.
        let ray = k.pixel_ray((k.width / 2) as f64, (k.height / 2) as f64);
        let at = |z: f64| spec.voxel_of(&(pose * nalgebra::Point3::from(ray * z)).coords).unwrap();
        let (hit, free, behind) = (at(0.211), at(0.19), at(0.222));
        assert!((grid.occupancy_prob(hit) - 0.7).abs() < 1e-3);
        assert!((grid.occupancy_prob(free) - 0.4).abs() < 1e-3);
        assert_eq!(grid.occupancy_prob(behind), 0.5);
        assert!(grid.is_observed(free) && !grid.is_observed(behind));
        // Repeated frames converge to the clamps and never leave (0, 1).
        for _ in 0..30 {
            fuse_depth(&mut grid, &k, &pose, &depth, None).unwrap();
        }
        assert!((grid.occupancy_prob(hit) - 0.971).abs() < 1e-3);
        assert!((grid.occupancy_prob(free) - 0.1192).abs() < 1e-3);
        assert!(grid.roi_coverage() > 0.0 && grid.roi_coverage() < 1.0);
    }

    #[test]
    fn fusion_is_identical_on_one_or_many_threads() {
        let spec = spec();
        let roi = Roi { centre_m: Vector3::zeros(), edge_m: 0.02 };
        let k = CameraIntrinsics::realsense_l515().downscaled(8);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut depth = DepthImage::new(k.width, k.height);
        for d in depth.depth_m.iter_mut() {
            *d = if rng.random_bool(0.1) { 0.0 } else { rng.random_range(0.15..0.3) };
        }
        let labels: Vec<PixelLabel> = (0..k.pixel_count())
            .map(|_| PixelLabel {
                class: [None, Some(NodeClass::Fruit), Some(NodeClass::Leaf)][rng.random_range(0..3)],
                score: rng.random_range(0.5..0.99),
            })
            .collect();
        let vp = crate::camera::Viewpoint::new(Vector3::new(-0.2, 0.01, 0.02), Vector3::zeros());
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut g = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
                fuse_depth(&mut g, &k, &vp.pose(), &depth, Some(&labels)).unwrap();
                let occ: Vec<i16> = g.occupancy_raw().to_vec();
                let sem: Vec<(Option<NodeClass>, u64)> = g
                    .roi_box()
                    .iter()
                    .map(|v| {
                        let (c, p) = g.semantic(v);
                        (c, p.to_bits())
                    })
                    .collect();
                (occ, sem)
            })
        };
        assert_eq!(run(1), run(4));
    }

    #[test]
    fn voxel_centric_and_ray_walk_fusion_agree_exactly() {
        let spec = GridSpec::centred(Vector3::zeros(), Vector3::new(0.1, 0.08, 0.12), 0.002).unwrap();
        let roi = Roi { centre_m: Vector3::zeros(), edge_m: 0.03 };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // Small images exercise the per-voxel search, the full-resolution one the whole-block
        // acceptance (its pixels are dense enough).
        for case in 0..9 {
            // Cases 7 and 8: the camera 3 mm in front of the grid's face (the edge of a camera
            // region), in 5 mm voxels (where 2ρ·|ray|max, 11 mm, sets the near walk) and in 2 mm.
            let spec = if case == 7 {
                GridSpec::centred(Vector3::zeros(), Vector3::new(0.1, 0.08, 0.12), 0.005).unwrap()
            } else {
                spec
            };
            let k = if (4..6).contains(&case) {
                CameraIntrinsics::realsense_l515()
            } else {
                CameraIntrinsics::realsense_l515().downscaled(3)
            };
            let cam =
                Vector3::new(-0.25 + 0.02 * case as f64, rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05));
            let vp = if case == 5 {
                // Looking past the grid's side: the camera plane cuts through the grid.
                crate::camera::Viewpoint::new(Vector3::new(-0.062, -0.2, 0.0), Vector3::new(-0.01, 0.1, 0.01))
            } else if case == 6 {
                // Inside the grid: voxels all around and behind the camera.
                crate::camera::Viewpoint::new(Vector3::new(-0.02, 0.01, -0.03), Vector3::new(0.05, 0.0, 0.02))
            } else if case >= 7 {
                crate::camera::Viewpoint::new(Vector3::new(-0.053, 0.01, 0.0), Vector3::new(0.05, -0.01, 0.01))
            } else {
                crate::camera::Viewpoint::new(cam, Vector3::new(0.0, rng.random_range(-0.01..0.01), 0.0))
            };
            let mut depth = DepthImage::new(k.width, k.height);
            for (p, d) in depth.depth_m.iter_mut().enumerate() {
                *d = if case >= 4 {
                    // A smooth surface behind the grid's front half, with holes.
                    let u = (p % k.width as usize) as f32;
                    if rng.random_bool(0.02) {
                        0.0
                    } else {
                        0.27 + 0.01 * (u / 40.0).sin() + rng.random_range(-0.001..0.001)
                    }
                } else if rng.random_bool(0.15) {
                    0.0
                } else {
                    rng.random_range(0.15..0.32)
                };
            }
            let fuse = |method| {
                let mut g = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
                let stats = fuse_depth_with(&mut g, &k, &vp.pose(), &depth, None, method).unwrap();
                (stats, g.occupancy_raw().to_vec())
            };
            let (sa, a) = fuse(FusionMethod::VoxelCentric);
            let (sb, b) = fuse(FusionMethod::RayWalk);
            assert_eq!(sa, sb, "case {case}");
            assert!(sa.voxels_missed > 1000, "case {case}: {sa:?}");
            let differ = a.iter().zip(&b).filter(|(x, y)| x != y).count();
            assert_eq!(differ, 0, "case {case}: {differ} voxels differ");
        }
    }

    #[test]
    fn voxel_centric_fusion_is_exact_on_the_bench_scene() {
        // Full resolution, the paper's 2 mm grid and clutter, from random views 0.12–0.6 m
        // away: every shortcut of the voxel-centric method (box and octant decisions, the
        // nearest-pixel test, the f32 length bounds, the bounding-box pixel rectangle) is hit.
        let scene = crate::synthetic::SyntheticScene::cluttered_roi();
        let k = CameraIntrinsics::realsense_l515();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..4 {
            let dist = if case == 0 { 0.12 } else { rng.random_range(0.15..0.6) };
            let (az, el): (f64, f64) = (rng.random_range(-2.0..2.0), rng.random_range(-0.8..0.8));
            let cam = scene.roi.centre_m + Vector3::new(-az.cos() * el.cos(), az.sin() * el.cos(), el.sin()) * dist;
            let target = scene.roi.centre_m + Vector3::from_fn(|_, _| rng.random_range(-0.05..0.05));
            let view = crate::camera::Viewpoint::new(cam, target);
            let depth = scene.render_depth(&k, &view);
            let (mut a, mut b) = (scene.paper_grid(), scene.paper_grid());
            let sa = fuse_depth_with(&mut a, &k, &view.pose(), &depth, None, FusionMethod::VoxelCentric).unwrap();
            let sb = fuse_depth_with(&mut b, &k, &view.pose(), &depth, None, FusionMethod::RayWalk).unwrap();
            assert!(sa.voxels_missed > 100_000, "case {case}: the view sees the grid ({sa:?})");
            assert_eq!(sa, sb, "case {case}");
            assert!(a.occupied_voxels(0.0).eq(b.occupied_voxels(0.0)), "case {case}: the grids differ");
        }
    }
}
