//! Voxel-centric marking of crossed voxels: the default [`super::FusionMethod::VoxelCentric`].
//!
//! A pinhole ray crosses a convex cell only if its pixel lies inside the cell's projection, so
//! each voxel only needs the pixels in the bounding rectangle of its projected corners. Boxes of
//! 16³ voxels, and then the octants of undecided boxes down to 4³, are decided whole when they
//! can be: skipped when they project outside the image or lie farther from the camera than every
//! segment in their rectangle reaches (per-8 × 8-pixel-tile bounds on the segment lengths),
//! marked when every segment there reaches past them.
//!
//! An undecided 4³ box then builds a [`CandidateMask`] of its pixel rectangle, one bit per
//! pixel: *live* where the pixel's segment reaches the box, *through* where it passes the box
//! whole. (A plant's views are full of silhouettes: four in five undecided boxes lie between a
//! leaf edge and what is behind it, with no segment ending inside them, so the per-tile bounds
//! cannot decide them, but their pixels, one by one, mostly can.) Each voxel is then decided from
//! the bits inside its own rectangles: not crossed when no live pixel lies in its projected
//! bounding box; crossed when a through pixel lies in the square of pixels whose rays pass
//! inside its inscribed ball; crossed when its nearest pixel passes that ball test; and only the
//! rest by the exact test of each live pixel in its rectangle. A box whose every pixel passes
//! through is marked whole. Boxes too large on screen for a mask (near the camera) take the
//! older per-voxel screen ([`VoxelPass::screen_run`]) and full search. Every decision uses the
//! exact segment–cube predicate of the ray walk, or a bound that implies it, so the marked set
//! is the same as [`super::dda::walk_rays`]'s.
//!
//! Voxels within a few millimetres of the camera project to huge, badly bounded rectangles; they
//! are found by walking the first part of every ray instead ([`walk_near_parts`]).
//!
//! On the bench frame (`nbv bench`) the octant split took the instructions per frame from 0.97 G
//! to 0.73 G: a surface cuts a 16³ box, but most of its octants lie wholly in front or behind.
//! On a Random trial's frames (stage6, one worker thread, callgrind) the candidate masks took
//! fusion from 4.61 G to 2.11 G instructions.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use super::dda::traverse_segment;
use super::marks::FrameMarks;
use super::rays::FrameRays;
use crate::camera::CameraIntrinsics;
use crate::geometry::{box_corners, ceil_non_negative, distance_to_box, floor_at_most, line_box_interval};
use crate::grid::GridSpec;

/// Voxels nearer than this to the camera (metres) are found by walking rays, farther ones
/// voxel-centrically (see [`near_walk_m`]). Kept small because every pixel's ray pays for the
/// walk whenever the camera is this close to the grid, as it is at the edge of the occlusion
/// experiment's camera region: 5 mm instead of 60 mm cut fusion there from about 115 to 65 ms
/// per frame.
const NEAR_WALK_M: f64 = 0.005;

/// Pixel tiles over which segment-length bounds are kept (pixels per side).
const TILE: usize = 8;
/// Edge of the boxes the grid is first cut into (voxels).
const BLOCK: usize = 16;
/// Edge of the boxes tested voxel by voxel (voxels).
const LEAF: usize = 4;

/// Relative slack that makes a bound on an `f32`-rounded segment length hold for the exact
/// `f64` length (rounding to the nearest `f32` moves a value by at most 2⁻²⁴ of it).
const F32_LENGTH_SLACK: f64 = 1.0 / (1u64 << 22) as f64;

/// A lower bound (metres) on the segment length stored as `l` in [`FrameMarks`]' lengths.
#[inline(always)]
fn length_at_least(l: f32) -> f64 {
    l as f64 * (1.0 - F32_LENGTH_SLACK)
}

/// An upper bound (metres) on the segment length stored as `l` in [`FrameMarks`]' lengths.
#[inline(always)]
fn length_at_most(l: f32) -> f64 {
    l as f64 * (1.0 + F32_LENGTH_SLACK)
}

/// The exact predicate of the ray walk — does the segment from `o` (parameter 0 to 1) cross the
/// cube `[lo, hi]` with positive length? — with a precomputed inverse direction (no divisions).
#[inline]
fn segment_crosses(o: &Vector3<f64>, inv_d: &[f64; 3], lo: &Vector3<f64>, hi: &Vector3<f64>) -> bool {
    let Some((t0, t1)) = line_box_interval(o, inv_d, lo, hi) else { return false };
    let t0 = if 0.0 > t0 { 0.0 } else { t0 };
    let t1 = if 1.0 < t1 { 1.0 } else { t1 };
    t0 < t1
}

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
/// (The measured end voxels are hit anyway, and hits win.)
///
/// Nothing to do when the grid lies `near_m` or more from the camera: no voxel is then nearer,
/// and every voxel the walk would visit is one the voxel-centric pass decides exactly anyway.
/// (The node experiment keeps the camera 10 mm outside the grid, where walking all rays'
/// first 12 mm cost a tenth of a GradientNBV trial for voxels already marked.)
fn walk_near_parts(spec: &GridSpec, rays: &FrameRays, marks: &FrameMarks, near_m: f64) {
    let origin = &rays.origin;
    // With a margin far above the roundings, so that every voxel's own distance (computed
    // another way in the pass) is at least `near_m` too.
    if distance_to_box(origin, &spec.min_m, &spec.max_m()) >= near_m * (1.0 + 1e-6) {
        return;
    }
    let limit = near_m + 2.0 * 3f64.sqrt() * spec.resolution_m;
    rays.for_each(|seg| {
        let len = (seg.end - origin).norm();
        let end = if len > limit { origin + (seg.end - origin) * (limit / len) } else { seg.end };
        traverse_segment(spec, origin, &end, |idx, _| FrameMarks::set(&marks.miss, idx));
    });
}

/// Marks as missed every voxel that one of the frame's segments crosses (the voxels nearer than
/// the near-walk distance by walking, the rest voxel-centrically). `inv_d` and `lengths` are the
/// segments' inverse directions and `f32` lengths per pixel (−∞ without a segment).
pub(super) fn mark_crossed_voxels(
    spec: &GridSpec,
    rays: &FrameRays,
    inv_d: &[[f64; 3]],
    lengths: &[f32],
    marks: &FrameMarks,
) {
    let near_m = near_walk_m(spec, rays.intrinsics);
    walk_near_parts(spec, rays, marks, near_m);
    let pass = VoxelPass::new(spec, rays, inv_d, lengths, marks, near_m);
    // Blocks of BLOCK³ voxels; an undecided box is split into its eight octants, each decided
    // whole if it can be (a surface usually cuts only some of them), down to boxes of
    // LEAF³ voxels, which go voxel by voxel.
    let nb = spec.dims.map(|d| d.div_ceil(BLOCK));
    // Per worker: the pending boxes (depth-first, so at most 7 pending octants per level) and
    // the candidate mask the leaves reuse.
    let scratch = || (Vec::with_capacity(32), CandidateMask::default());
    (0..nb[0] * nb[1] * nb[2]).into_par_iter().for_each_init(scratch, |(pending, mask), b| {
        let bi = [b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1])];
        let vlo = bi.map(|x| x * BLOCK);
        let vhi = [0, 1, 2].map(|a| ((bi[a] + 1) * BLOCK).min(spec.dims[a]));
        pending.push((vlo, vhi, BLOCK));
        while let Some((vlo, vhi, size)) = pending.pop() {
            let Some(rect) = pass.undecided(vlo, vhi) else { continue };
            if size <= LEAF {
                pass.each_voxel(vlo, vhi, rect, mask);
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

/// What [`VoxelPass::screen_run`] decided about one voxel.
#[derive(Clone, Copy)]
enum Screen {
    Crossed,
    NotCrossed,
    /// Left to the full test, [`VoxelPass::voxel_crossed`].
    Undecided,
}

/// A run of [`LEAF`] voxels along x: per voxel its centre in the camera frame, its minimum
/// corner and the distance from the camera to its nearest point, computed by the same
/// operations, in the same order, as one voxel after another (so the exact test sees the same
/// cubes whichever way a voxel is decided).
struct RunVoxels {
    pc: [Vector3<f64>; LEAF],
    lo: [Vector3<f64>; LEAF],
    reach: [f64; LEAF],
}

impl RunVoxels {
    #[inline(always)]
    fn new(pass: &VoxelPass, pc0: Vector3<f64>, lo0: Vector3<f64>) -> Self {
        let (res, origin) = (pass.spec.resolution_m, &pass.origin);
        let (mut pc, mut lo) = ([pc0; LEAF], [lo0; LEAF]);
        for i in 1..LEAF {
            pc[i] = pc[i - 1] + pass.ax;
            lo[i] = lo[i - 1];
            lo[i].x += res;
        }
        let reach = std::array::from_fn(|i| distance_to_box(origin, &lo[i], &(lo[i] + Vector3::repeat(res))));
        Self { pc, lo, reach }
    }
}

/// Per voxel of a [`RunVoxels`], the pixel rectangles [`VoxelPass::each_voxel_masked`] decides
/// it from, clipped to the [`CandidateMask`]'s rectangle, as inclusive `[u_min, u_max, v_min,
/// v_max]` (empty when a minimum exceeds its maximum): `bbox` holds the projection of the voxel's
/// camera-frame bounding box, `square` the pixels whose rays pass inside its inscribed ball.
/// Computed lane by lane without branches (`i32` pixel indices, so that the roundings
/// vectorise), every rectangle errs on its safe side: `bbox` contains the projection, `square`
/// lies inside the ball test.
struct RunRects {
    testable: [bool; LEAF],
    bbox: [[i32; 4]; LEAF],
    square: [[i32; 4]; LEAF],
    /// The projected centres (pixels).
    uc: [f64; LEAF],
    vc: [f64; LEAF],
}

impl RunRects {
    #[inline(always)]
    fn new(pass: &VoxelPass, mask: &CandidateMask, voxels: &RunVoxels) -> Self {
        let (k, ext) = (pass.k, &pass.ext);
        let (u0, u1, v0, v1) = mask.rect;
        let (u0, u1, v0, v1) = (u0 as f64, u1 as f64, v0 as f64, v1 as f64);
        let plane = pass.half_diag.max(ext.z);
        // ⌈x⌉ within [lo, hi + 1] and ⌊x⌋ within [lo − 1, hi]: the clamp first keeps the casts
        // in range, and a clamp to integers commutes with the rounding.
        let ceil = |x: f64, lo: f64, hi: f64| {
            let x = clamp_to(x, lo, hi + 1.0);
            // SAFETY: x is finite and within i32's range.
            let t = unsafe { x.to_int_unchecked::<i32>() };
            t + i32::from((t as f64) < x)
        };
        let floor = |x: f64, lo: f64, hi: f64| {
            let x = clamp_to(x, lo - 1.0, hi);
            // SAFETY: as above.
            let t = unsafe { x.to_int_unchecked::<i32>() };
            t - i32::from((t as f64) > x)
        };
        let mut out = Self {
            testable: [false; LEAF],
            bbox: [[0; 4]; LEAF],
            square: [[0; 4]; LEAF],
            uc: [0.0; LEAF],
            vc: [0.0; LEAF],
        };
        for i in 0..LEAF {
            let pc = &voxels.pc[i];
            let testable = voxels.reach[i] >= pass.near_m && pc.z > plane;
            // Lanes that are not tested still compute, on a harmless depth.
            let z = if testable { pc.z } else { plane + 1.0 };
            let (iz_near, iz_far, inv_z) = (1.0 / (z - ext.z), 1.0 / (z + ext.z), 1.0 / z);
            // x/z is monotonic in x and in z over the bounding box (z > 0 on all of it), so its
            // extremes are at the corners picked by the signs (likewise y).
            let extreme = |lo: f64, hi: f64| {
                (lo * if lo >= 0.0 { iz_far } else { iz_near }, hi * if hi >= 0.0 { iz_near } else { iz_far })
            };
            let (xl, xh) = extreme(pc.x - ext.x, pc.x + ext.x);
            let (yl, yh) = extreme(pc.y - ext.y, pc.y + ext.y);
            out.bbox[i] = [
                ceil(k.fx * xl + k.cx - 1e-6, u0, u1),
                floor(k.fx * xh + k.cx + 1e-6, u0, u1),
                ceil(k.fy * yl + k.cy - 1e-6, v0, v1),
                floor(k.fy * yh + k.cy + 1e-6, v0, v1),
            ];
            let (uc, vc) = (k.fx * pc.x * inv_z + k.cx, k.fy * pc.y * inv_z + k.cy);
            // Pixels within (su, sv) of the projected centre pass, at the centre's depth,
            // within `square_half_m`·√2 < the ball test's radius of it.
            let (su, sv) = (k.fx * pass.square_half_m * inv_z, k.fy * pass.square_half_m * inv_z);
            out.square[i] =
                [ceil(uc - su, u0, u1), floor(uc + su, u0, u1), ceil(vc - sv, v0, v1), floor(vc + sv, v0, v1)];
            out.testable[i] = testable;
            out.uc[i] = uc;
            out.vc[i] = vc;
        }
        out
    }
}

/// `x` clamped to `[lo, hi]`, a NaN to `lo`: for finite bounds, always finite and within them
/// (so a cast of it to an integer type that holds the bounds needs no saturating fix-ups).
#[inline(always)]
fn clamp_to(x: f64, lo: f64, hi: f64) -> f64 {
    let x = if x >= lo { x } else { lo };
    if x <= hi {
        x
    } else {
        hi
    }
}

/// Per-tile bounds on the segment lengths, `(shortest, longest)` of the stored `f32` lengths,
/// with a 2-D sparse table over them: the bounds of any rectangle of tiles take four lookups,
/// however large it is. (Boxes near the camera, as a trial's views at the arm's distance have,
/// project over thousands of tiles; scanning them was four tenths of such a frame's fusion.) A
/// min or max is exact, so the bounds are the same numbers as a scan over the rectangle's tiles
/// would give; and as [`length_at_least`] and [`length_at_most`] are monotonic, applying them to
/// the table's bounds gives the same numbers as a table of their values.
struct TileBounds {
    /// Tiles per image row and column.
    tw: usize,
    th: usize,
    /// Levels along x: `table` holds, at level (kx, ky), the bounds over the 2^kx × 2^ky tiles
    /// from each tile (entries whose span leaves the image are unused).
    levels_x: usize,
    table: Vec<(f32, f32)>,
}

impl TileBounds {
    fn new(per_tile: Vec<(f32, f32)>, tw: usize, th: usize) -> Self {
        let levels = |n: usize| (usize::BITS - n.max(1).leading_zeros()) as usize;
        let (levels_x, levels_y) = (levels(tw), levels(th));
        let n = tw * th;
        let mut table = vec![(f32::INFINITY, f32::NEG_INFINITY); n * levels_x * levels_y];
        table[..n].copy_from_slice(&per_tile);
        let both = |(a, b): (f32, f32), (c, d): (f32, f32)| (a.min(c), b.max(d));
        for ky in 0..levels_y {
            for kx in 0..levels_x {
                if kx == 0 && ky == 0 {
                    continue;
                }
                let at = (ky * levels_x + kx) * n;
                // From the level one step smaller along x (or, on the first column, along y),
                // which lies earlier in the table; rows of tiles in parallel.
                let (from, step, along_x) = if kx > 0 {
                    ((ky * levels_x + kx - 1) * n, 1usize << (kx - 1), true)
                } else {
                    (((ky - 1) * levels_x) * n, 1usize << (ky - 1), false)
                };
                let (span_x, span_y) = (1usize << kx, 1usize << ky);
                let (before, level) = table.split_at_mut(at);
                let source = &before[from..from + n];
                level[..n].par_chunks_mut(tw).take(th + 1 - span_y).enumerate().for_each(|(ty, row)| {
                    for (tx, entry) in row.iter_mut().enumerate().take(tw + 1 - span_x) {
                        let i = ty * tw + tx;
                        let j = if along_x { i + step } else { i + step * tw };
                        *entry = both(source[i], source[j]);
                    }
                });
            }
        }
        Self { tw, th, levels_x, table }
    }

    /// The bounds over tiles `tx0..=tx1` × `ty0..=ty1`: four overlapping power-of-two spans.
    #[inline]
    fn range(&self, (tx0, tx1): (usize, usize), (ty0, ty1): (usize, usize)) -> (f32, f32) {
        let log2 = |n: usize| (usize::BITS - 1 - n.leading_zeros()) as usize;
        let (kx, ky) = (log2(tx1 - tx0 + 1), log2(ty1 - ty0 + 1));
        let level = &self.table[(ky * self.levels_x + kx) * self.tw * self.th..];
        let (x1, y1) = (tx1 + 1 - (1 << kx), ty1 + 1 - (1 << ky));
        let at = |tx: usize, ty: usize| level[ty * self.tw + tx];
        let (a, b, c, d) = (at(tx0, ty0), at(x1, ty0), at(tx0, y1), at(x1, y1));
        (a.0.min(b.0).min(c.0).min(d.0), a.1.max(b.1).max(c.1).max(d.1))
    }
}

/// An inclusive rectangle of pixel indices `(u0, u1, v0, v1)`.
type PixelRect = (usize, usize, usize, usize);

/// Widest and tallest pixel rectangle (pixels) a [`CandidateMask`] holds: one `u64` per row.
const MASK_EDGE: usize = 64;

/// The pixels that can cross some voxel of one box, as one bit per pixel of the box's pixel
/// rectangle (one pixel wider each way, for rounding), and those whose segment passes the whole
/// box. Built once per box with vectorised compares, it replaces the voxels' per-tile bounds and
/// row scans: a voxel only looks at the bits inside its own rectangle.
struct CandidateMask {
    /// The rectangle the bits cover.
    rect: PixelRect,
    /// Bit `u − u0` of row `v − v0`: the segment of pixel (u, v) reaches the box's nearest point.
    live: [u64; MASK_EDGE],
    /// Likewise: the segment reaches past the box's farthest point.
    through: [u64; MASK_EDGE],
    /// Some pixel is live.
    any_live: bool,
    /// Every live pixel passes through (no segment ends within the box's distances), so a
    /// voxel's nearest pixel says nothing that the through bits do not.
    pure: bool,
    /// Every pixel of the rectangle passes through.
    all_through: bool,
}

impl Default for CandidateMask {
    fn default() -> Self {
        Self {
            rect: (0, 0, 0, 0),
            live: [0; MASK_EDGE],
            through: [0; MASK_EDGE],
            any_live: false,
            pure: true,
            all_through: false,
        }
    }
}

impl CandidateMask {
    /// Makes this the mask of the box `[vlo, vhi)` whose pixel rectangle is `rect`; false
    /// (and the mask unusable) when the rectangle is too large for one.
    #[inline(always)]
    fn fill<const AVX2: bool>(&mut self, pass: &VoxelPass, vlo: [usize; 3], vhi: [usize; 3], rect: PixelRect) -> bool {
        let (u0, u1) = (rect.0.saturating_sub(1), (rect.1 + 1).min(pass.w - 1));
        let (v0, v1) = (rect.2.saturating_sub(1), (rect.3 + 1).min(pass.h - 1));
        if u1 - u0 >= MASK_EDGE || v1 - v0 >= MASK_EDGE {
            return false;
        }
        let (blo, bhi) = pass.box_m(vlo, vhi);
        let (nearest, farthest) = pass.box_reach_m(&blo, &bhi);
        // Every voxel of the box is at least `nearest` away, and a pixel whose f32 length is
        // below `floor32` has `length_at_most` below it: no voxel of the box can accept it.
        let floor32 = (nearest / (1.0 + F32_LENGTH_SLACK) * (1.0 - 1e-6)) as f32;
        // A pixel whose f32 length is above `ceil32` has `length_at_least` beyond the box's
        // farthest point (the cast rounds by at most 2⁻²⁴, well inside the 10⁻⁶ margin).
        let ceil32 = (farthest / (1.0 - F32_LENGTH_SLACK) * (1.0 + 1e-6)) as f32;
        let (mut any_live, mut pure) = (0u64, true);
        let n = u1 - u0 + 1;
        let full = if n == 64 { u64::MAX } else { (1u64 << n) - 1 };
        let mut all_through = true;
        for (i, v) in (v0..=v1).enumerate() {
            let start = v * pass.w + u0;
            let (l_bits, t_bits) = if AVX2 {
                // SAFETY: AVX2 is only asked for where the CPU has it (`each_voxel_avx2`).
                #[cfg(target_arch = "x86_64")]
                unsafe {
                    row_bits_avx2(pass.lengths, start, n, floor32, ceil32)
                }
                #[cfg(not(target_arch = "x86_64"))]
                row_bits(&pass.lengths[start..start + n], floor32, ceil32)
            } else {
                row_bits(&pass.lengths[start..start + n], floor32, ceil32)
            };
            self.live[i] = l_bits;
            self.through[i] = t_bits;
            any_live |= l_bits;
            pure &= l_bits == t_bits;
            all_through &= t_bits == full;
        }
        (self.rect, self.any_live, self.pure, self.all_through) = ((u0, u1, v0, v1), any_live != 0, pure, all_through);
        true
    }

    /// Is a bit of `rows` set inside the pixel rectangle `(a, b, c, d)` (within `self.rect`)?
    #[inline(always)]
    fn any(&self, rows: &[u64; MASK_EDGE], (a, b, c, d): PixelRect) -> bool {
        let (u0, _, v0, _) = self.rect;
        let span = b - a + 1;
        let columns = if span == 64 { u64::MAX } else { (1u64 << span) - 1 };
        rows[c - v0..=d - v0].iter().any(|&r| (r >> (a - u0)) & columns != 0)
    }
}

/// The bits of one row of a [`CandidateMask`]: `(l ≥ floor32, l > ceil32)` for each length.
#[inline(always)]
fn row_bits(lengths: &[f32], floor32: f32, ceil32: f32) -> (u64, u64) {
    lengths.iter().enumerate().fold((0, 0), |(live, through), (j, &l)| {
        (live | u64::from(l >= floor32) << j, through | u64::from(l > ceil32) << j)
    })
}

/// [`row_bits`] of `lengths[start..start + n]` (n ≤ 64), eight lengths per compare, with AVX2;
/// the same bits. A last group of fewer than eight still loads eight where `lengths` has them
/// and drops the extra bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn row_bits_avx2(lengths: &[f32], start: usize, n: usize, floor32: f32, ceil32: f32) -> (u64, u64) {
    use std::arch::x86_64::*;
    let (lo, hi) = (_mm256_set1_ps(floor32), _mm256_set1_ps(ceil32));
    let (mut live, mut through) = (0u64, 0u64);
    let mut at = 0;
    while at < n {
        if start + at + 8 > lengths.len() {
            let (l, t) = row_bits(&lengths[start + at..start + n], floor32, ceil32);
            return (live | l << at, through | t << at);
        }
        // SAFETY: lengths[start + at..start + at + 8] is in bounds (just checked).
        let l = unsafe { _mm256_loadu_ps(lengths.as_ptr().add(start + at)) };
        live |= (_mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(l, lo)) as u8 as u64) << at;
        through |= (_mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(l, hi)) as u8 as u64) << at;
        at += 8;
    }
    let keep = if n == 64 { u64::MAX } else { (1u64 << n) - 1 };
    (live & keep, through & keep)
}

/// What the voxel tests of one frame share: the camera, the segments and their per-tile bounds.
struct VoxelPass<'a> {
    spec: &'a GridSpec,
    k: &'a CameraIntrinsics,
    /// World-to-camera rotation.
    rt: Matrix3<f64>,
    /// Camera centre (metres, world).
    origin: Vector3<f64>,
    inv_d: &'a [[f64; 3]],
    lengths: &'a [f32],
    marks: &'a FrameMarks,
    /// Voxels nearer than this (metres) are [`walk_near_parts`]'s.
    near_m: f64,
    /// Image size (pixels).
    w: usize,
    h: usize,
    /// Bounds (metres) on the shortest and longest segment per pixel tile; pixels without a
    /// segment have length −∞, so every test against them fails.
    tile_range: TileBounds,
    /// Beyond this depth the ray through the nearest pixel centre may miss a voxel's inscribed
    /// ball: it passes within z·(√2/2)/f of the voxel centre, which must stay below res/2.
    sure_depth: f64,
    /// Camera-frame offsets of one voxel step along each grid axis (incremental projection).
    ax: Vector3<f64>,
    ay: Vector3<f64>,
    az: Vector3<f64>,
    /// A voxel's half diagonal ρ (metres).
    half_diag: f64,
    /// Camera-frame half extents of a voxel's bounding box (≤ ρ on each axis), padded for
    /// rounding: every point of a voxel lies within pc ± ext.
    ext: Vector3<f64>,
    /// 1 / fx and 1 / fy (pixels⁻¹), for the screen's nearest-pixel offsets.
    inv_focal: (f64, f64),
    /// The screen's inscribed-ball test: `voxel_crossed`'s radius with a little more slack,
    /// squared (m²), as the screen compares squares whose roundings differ by a few ulps.
    screen_ball2: f64,
    /// Half the side (metres, at a voxel centre's depth) of the square of pixel offsets whose
    /// rays pass the ball test: its half diagonal is just inside the test's radius.
    square_half_m: f64,
}

impl<'a> VoxelPass<'a> {
    fn new(
        spec: &'a GridSpec,
        rays: &FrameRays<'a>,
        inv_d: &'a [[f64; 3]],
        lengths: &'a [f32],
        marks: &'a FrameMarks,
        near_m: f64,
    ) -> Self {
        let k = rays.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let (tw, th) = (w.div_ceil(TILE), h.div_ceil(TILE));
        let per_tile: Vec<(f32, f32)> = (0..tw * th)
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
                (lo, hi)
            })
            .collect();
        let tile_range = TileBounds::new(per_tile, tw, th);
        let f_min = k.fx.min(k.fy);
        let res = spec.resolution_m;
        let sure_depth = res * f_min / std::f64::consts::SQRT_2 * (1.0 - 1e-9);
        let rt = rays.rot.transpose();
        let (ax, ay, az) =
            (rt * Vector3::new(res, 0.0, 0.0), rt * Vector3::new(0.0, res, 0.0), rt * Vector3::new(0.0, 0.0, res));
        let half_diag = 0.5 * 3f64.sqrt() * res;
        let ext = (ax.abs() + ay.abs() + az.abs()) * (0.5 * (1.0 + 1e-9));
        Self {
            spec,
            k,
            rt,
            origin: rays.origin,
            inv_d,
            lengths,
            marks,
            near_m,
            w,
            h,
            tile_range,
            sure_depth,
            ax,
            ay,
            az,
            half_diag,
            ext,
            inv_focal: (1.0 / k.fx, 1.0 / k.fy),
            screen_ball2: (0.5 * res * (1.0 - 2e-9)).powi(2),
            square_half_m: 0.5 * res * (1.0 - 1e-6) / std::f64::consts::SQRT_2,
        }
    }

    /// Bounds on the shortest and longest segment among the pixels of a rectangle (by tiles).
    fn rect_range(&self, (u0, u1, v0, v1): PixelRect) -> (f64, f64) {
        let (shortest, longest) = self.tile_range.range((u0 / TILE, u1 / TILE), (v0 / TILE, v1 / TILE));
        (length_at_least(shortest), length_at_most(longest))
    }

    /// Pixel rectangle (inclusive, clipped) of pixel centres inside the projection of a world
    /// box; the whole image when the box reaches behind the camera plane.
    fn rect_of(&self, lo: &Vector3<f64>, hi: &Vector3<f64>) -> Option<PixelRect> {
        let (w, h) = (self.w, self.h);
        let Some((u0, u1, v0, v1)) = self.k.project_box(&self.rt, &self.origin, lo, hi, 1e-9) else {
            return Some((0, w - 1, 0, h - 1));
        };
        // max(⌈·⌉, 0) and min(⌊·⌋, edge) without libm (the same rectangle; an empty one stays
        // empty).
        let (a, b) = (ceil_non_negative(u0), floor_at_most(u1, w as f64 - 1.0));
        let (c, d) = (ceil_non_negative(v0), floor_at_most(v1, h as f64 - 1.0));
        (a <= b && c <= d).then_some((a as usize, b as usize, c as usize, d as usize))
    }

    /// The box lies nearer than `sure_depth` and projects at least a pixel inside the image.
    fn box_inside(&self, lo: &Vector3<f64>, hi: &Vector3<f64>) -> bool {
        let near = box_corners(lo, hi).iter().all(|c| (self.rt * (c - self.origin)).z < self.sure_depth);
        let (w, h) = (self.w as f64, self.h as f64);
        near && self
            .k
            .project_box(&self.rt, &self.origin, lo, hi, 1e-6)
            .is_some_and(|(u0, u1, v0, v1)| u0 >= 1.0 && v0 >= 1.0 && u1 <= w - 2.0 && v1 <= h - 2.0)
    }

    /// Decides a whole box of voxels `[vlo, vhi)` when it can: nothing in it is crossed, or
    /// everything is (then marks it). Returns the box's pixel rectangle when it is undecided.
    fn undecided(&self, vlo: [usize; 3], vhi: [usize; 3]) -> Option<PixelRect> {
        let (blo, bhi) = self.box_m(vlo, vhi);
        let rect = self.rect_of(&blo, &bhi)?;
        let (nearest, farthest) = self.box_reach_m(&blo, &bhi);
        let (shortest, longest) = self.rect_range(rect);
        if nearest >= longest {
            return None;
        }
        // Whole-box acceptance: every voxel's nearest-pixel ray passes through its inscribed
        // ball (all of the box is nearer than `sure_depth` and projects well inside the
        // image) and every segment in the rectangle reaches past the box's farthest point.
        if farthest < self.near_m {
            return None;
        }
        if farthest < shortest && self.box_inside(&blo, &bhi) {
            self.mark_box(vlo, vhi);
            return None;
        }
        Some(rect)
    }

    /// The world box `[lo, hi]` (metres) of the voxels `[vlo, vhi)`.
    #[inline(always)]
    fn box_m(&self, vlo: [usize; 3], vhi: [usize; 3]) -> (Vector3<f64>, Vector3<f64>) {
        let (min, res) = (self.spec.min_m, self.spec.resolution_m);
        let corner = |v: [usize; 3]| min + Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64) * res;
        (corner(vlo), corner(vhi))
    }

    /// The distances (metres) from the camera to the nearest and the farthest point of the box
    /// `[lo, hi]`.
    #[inline(always)]
    fn box_reach_m(&self, lo: &Vector3<f64>, hi: &Vector3<f64>) -> (f64, f64) {
        let o = &self.origin;
        let farthest = Vector3::from_fn(|a, _| if (o[a] - lo[a]).abs() > (o[a] - hi[a]).abs() { lo[a] } else { hi[a] });
        (distance_to_box(o, lo, hi), (farthest - o).norm())
    }

    /// Marks every voxel of the box `[vlo, vhi)` as missed.
    fn mark_box(&self, vlo: [usize; 3], vhi: [usize; 3]) {
        for vk in vlo[2]..vhi[2] {
            for vj in vlo[1]..vhi[1] {
                self.marks.set_run(self.spec.linear(vlo[0], vj, vk), vhi[0] - vlo[0]);
            }
        }
    }

    /// Tests and marks every voxel of the box `[vlo, vhi)` (at most [`LEAF`] voxels along x),
    /// whose pixel rectangle is `rect`.
    fn each_voxel(&self, vlo: [usize; 3], vhi: [usize; 3], rect: PixelRect, mask: &mut CandidateMask) {
        #[cfg(target_arch = "x86_64")]
        if super::use_avx2() {
            // SAFETY: the CPU has AVX2, checked just above.
            unsafe { self.each_voxel_avx2(vlo, vhi, rect, mask) };
            return;
        }
        self.each_voxel_body::<false>(vlo, vhi, rect, mask);
    }

    /// [`Self::each_voxel`] compiled for AVX2: the candidate mask's compares and the run screen
    /// below vectorise. The same IEEE operations (no FMA), so the same bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn each_voxel_avx2(&self, vlo: [usize; 3], vhi: [usize; 3], rect: PixelRect, mask: &mut CandidateMask) {
        self.each_voxel_body::<true>(vlo, vhi, rect, mask);
    }

    #[inline(always)]
    fn each_voxel_body<const AVX2: bool>(
        &self,
        vlo: [usize; 3],
        vhi: [usize; 3],
        rect: PixelRect,
        mask: &mut CandidateMask,
    ) {
        if mask.fill::<AVX2>(self, vlo, vhi, rect) {
            // The whole-box acceptance of `undecided`, now that the pixels are known one by one
            // rather than by tiles: every voxel's nearest pixel (inside the rectangle, which the
            // image does not clip) passes through the box.
            if mask.all_through {
                let (blo, bhi) = self.box_m(vlo, vhi);
                if self.box_inside(&blo, &bhi) {
                    self.mark_box(vlo, vhi);
                    return;
                }
            }
            self.each_voxel_masked(vlo, vhi, mask);
        } else {
            self.each_voxel_searched(vlo, vhi);
        }
    }

    /// [`Self::each_voxel_body`] for a box whose candidate pixels fit a [`CandidateMask`]: each
    /// voxel is decided from the bits inside its own pixel rectangles ([`RunRects`]), in this
    /// order:
    /// - not crossed when the voxel is [`walk_near_parts`]'s or touches the camera plane (as in
    ///   [`Self::screen_voxel`]), or when no live pixel lies inside the projection of its
    ///   camera-frame bounding box (a crossing ray's pixel centre lies in the voxel's projection);
    /// - crossed when a through pixel lies in the square, around the projected centre, whose
    ///   rays pass inside the voxel's inscribed ball (the screen's ball test, with its length
    ///   test implied by passing the whole box);
    /// - crossed when the nearest pixel passes the screen's ball test (only useful when some
    ///   segment ends within the box);
    /// - otherwise by the exact test of each live pixel in the rectangle.
    #[inline(always)]
    fn each_voxel_masked(&self, vlo: [usize; 3], vhi: [usize; 3], mask: &CandidateMask) {
        if !mask.any_live {
            return;
        }
        // The loops are written out here and in `each_voxel_searched`: shared through a closure
        // they cost 18 % more instructions (callgrind, a Random stage6 trial).
        let pc_first = self.rt * (self.spec.centre_of(vlo) - self.origin);
        let run = vhi[0] - vlo[0];
        for vk in vlo[2]..vhi[2] {
            for vj in vlo[1]..vhi[1] {
                let (first, voxels) = self.run_at(vlo, &pc_first, vj, vk);
                let rects = RunRects::new(self, mask, &voxels);
                for (i, idx) in (first..first + run).enumerate() {
                    if self.voxel_crossed_in_mask(mask, &voxels, &rects, i) {
                        FrameMarks::set(&self.marks.miss, idx);
                    }
                }
            }
        }
    }

    /// The decision of [`Self::each_voxel_masked`] for voxel `i` of a run.
    #[inline(always)]
    fn voxel_crossed_in_mask(&self, mask: &CandidateMask, voxels: &RunVoxels, rects: &RunRects, i: usize) -> bool {
        let [a, b, c, d] = rects.bbox[i];
        if !rects.testable[i] || a > b || c > d {
            return false;
        }
        let bbox = (a as usize, b as usize, c as usize, d as usize);
        if !mask.any(&mask.live, bbox) {
            return false;
        }
        let [sa, sb, sc, sd] = rects.square[i];
        if sa <= sb && sc <= sd && mask.any(&mask.through, (sa as usize, sb as usize, sc as usize, sd as usize)) {
            return true;
        }
        let (pc, lo, reach) = (&voxels.pc[i], &voxels.lo[i], voxels.reach[i]);
        if !mask.pure && self.nearest_pixel_crosses(pc, rects.uc[i], rects.vc[i]) {
            return true;
        }
        let (lengths, inv_d, origin) = (self.lengths, self.inv_d, &self.origin);
        let hi = lo + Vector3::repeat(self.spec.resolution_m);
        let (u0, _, v0, _) = mask.rect;
        let span = bbox.1 - bbox.0 + 1;
        let columns = if span == 64 { u64::MAX } else { (1u64 << span) - 1 };
        for v in bbox.2..=bbox.3 {
            let mut bits = (mask.live[v - v0] >> (bbox.0 - u0)) & columns;
            while bits != 0 {
                let p = v * self.w + bbox.0 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                if length_at_most(lengths[p]) > reach && segment_crosses(origin, &inv_d[p], lo, &hi) {
                    return true;
                }
            }
        }
        false
    }

    /// The screen's sufficient test on the pixel nearest to the voxel's projected centre
    /// `(uc, vc)`: its ray passes inside the inscribed ball and its segment reaches the centre.
    #[inline(always)]
    fn nearest_pixel_crosses(&self, pc: &Vector3<f64>, uc: f64, vc: f64) -> bool {
        let (un, vn) = (uc + 0.5, vc + 0.5);
        if !(un >= 0.0 && vn >= 0.0 && un < self.w as f64 && vn < self.h as f64) {
            return false;
        }
        let (inv_fx, inv_fy) = self.inv_focal;
        let (ui, vi) = (un as i64 as usize, vn as i64 as usize);
        let (du, dv) = ((ui as f64 - uc) * inv_fx, (vi as f64 - vc) * inv_fy);
        let off2 = pc.z * pc.z * (du * du + dv * dv);
        let l = length_at_least(self.lengths[vi * self.w + ui]);
        off2 < self.screen_ball2 && l > 0.0 && l * l > pc.norm_squared() * (1.0 + 1e-12)
    }

    /// The run of voxels along x from voxel `(vlo[0], vj, vk)`, whose centre in the camera frame
    /// `pc_first` is at voxel `vlo`: the linear index of its first voxel (voxels along x are
    /// consecutive in the grid's linear order) and its [`RunVoxels`].
    #[inline(always)]
    fn run_at(&self, vlo: [usize; 3], pc_first: &Vector3<f64>, vj: usize, vk: usize) -> (usize, RunVoxels) {
        let (spec, res) = (self.spec, self.spec.resolution_m);
        let pc0 = pc_first + self.ay * (vj - vlo[1]) as f64 + self.az * (vk - vlo[2]) as f64;
        let lo0 = spec.min_m + Vector3::new(vlo[0] as f64, vj as f64, vk as f64) * res;
        (spec.linear(vlo[0], vj, vk), RunVoxels::new(self, pc0, lo0))
    }

    /// [`Self::each_voxel_body`] for a box too large on screen for a [`CandidateMask`]: the run
    /// screen, then the full search of [`Self::voxel_crossed`].
    #[inline(always)]
    fn each_voxel_searched(&self, vlo: [usize; 3], vhi: [usize; 3]) {
        let res = self.spec.resolution_m;
        let pc_first = self.rt * (self.spec.centre_of(vlo) - self.origin);
        let run = vhi[0] - vlo[0];
        for vk in vlo[2]..vhi[2] {
            for vj in vlo[1]..vhi[1] {
                let (first, run_voxels) = self.run_at(vlo, &pc_first, vj, vk);
                let decided = self.screen_run(&run_voxels);
                for (i, idx) in (first..first + run).enumerate() {
                    let crossed = match decided[i] {
                        Screen::Crossed => true,
                        Screen::NotCrossed => false,
                        Screen::Undecided => {
                            let (pc, lo, reach) = (run_voxels.pc[i], run_voxels.lo[i], run_voxels.reach[i]);
                            self.voxel_crossed(&pc, &lo, &(lo + Vector3::repeat(res)), reach)
                        }
                    };
                    if crossed {
                        FrameMarks::set(&self.marks.miss, idx);
                    }
                }
            }
        }
    }

    /// Decides what it can of a run of [`LEAF`] voxels along x with bounds that imply the exact
    /// test: crossed when the ray through the pixel nearest to a voxel's centre passes inside
    /// its inscribed ball and its segment reaches the centre; not crossed when the voxel is
    /// [`walk_near_parts`]'s, touches the camera plane, projects outside the image, or lies
    /// farther than every segment of the pixel tiles its rectangle touches reaches. Lanes past the grid's end are computed and ignored.
    #[inline(always)]
    fn screen_run(&self, run: &RunVoxels) -> [Screen; LEAF] {
        std::array::from_fn(|i| self.screen_voxel(&run.pc[i], run.reach[i]))
    }

    /// [`Self::screen_run`] for one voxel, centred at `pc` in the camera frame, `reach` metres
    /// from the camera at its nearest point.
    #[inline(always)]
    fn screen_voxel(&self, pc: &Vector3<f64>, reach: f64) -> Screen {
        let (k, w, h) = (self.k, self.w as f64, self.h as f64);
        let (ext, half_diag) = (&self.ext, self.half_diag);
        let (inv_fx, inv_fy) = self.inv_focal;
        if reach < self.near_m || pc.z <= half_diag.max(ext.z) {
            return Screen::NotCrossed;
        }
        let inv_z = 1.0 / pc.z;
        let (uc, vc) = (k.fx * pc.x * inv_z + k.cx, k.fy * pc.y * inv_z + k.cy);
        let (un, vn) = (uc + 0.5, vc + 0.5);
        if un >= 0.0 && vn >= 0.0 && un < w && vn < h {
            let (ui, vi) = (un as i64 as usize, vn as i64 as usize);
            let (du, dv) = ((ui as f64 - uc) * inv_fx, (vi as f64 - vc) * inv_fy);
            let off2 = pc.z * pc.z * (du * du + dv * dv);
            let l = length_at_least(self.lengths[vi * self.w + ui]);
            if off2 < self.screen_ball2 && l > 0.0 && l * l > pc.norm_squared() * (1.0 + 1e-12) {
                return Screen::Crossed;
            }
        }
        // The rectangle `voxel_crossed` searches (before its corner refinement, which only
        // shrinks it), bounded by the pixel tiles at its four corners when it spans at most
        // two tiles each way.
        let (iz_near, iz_far) = (1.0 / (pc.z - ext.z), 1.0 / (pc.z + ext.z));
        let extreme = |lo: f64, hi: f64| {
            (lo * if lo >= 0.0 { iz_far } else { iz_near }, hi * if hi >= 0.0 { iz_near } else { iz_far })
        };
        let (xl, xh) = extreme(pc.x - ext.x, pc.x + ext.x);
        let (yl, yh) = extreme(pc.y - ext.y, pc.y + ext.y);
        let (a, b) = (ceil_non_negative(k.fx * xl + k.cx - 1e-6), floor_at_most(k.fx * xh + k.cx + 1e-6, w - 1.0));
        let (c, d) = (ceil_non_negative(k.fy * yl + k.cy - 1e-6), floor_at_most(k.fy * yh + k.cy + 1e-6, h - 1.0));
        if a > b || c > d {
            return Screen::NotCrossed;
        }
        let (tx0, tx1) = (a as i64 as usize / TILE, b as i64 as usize / TILE);
        let (ty0, ty1) = (c as i64 as usize / TILE, d as i64 as usize / TILE);
        if reach >= length_at_most(self.tile_range.range((tx0, tx1), (ty0, ty1)).1) {
            return Screen::NotCrossed;
        }
        Screen::Undecided
    }

    /// Does a segment cross the voxel `[lo, hi]`, whose centre is at `pc` in the camera frame
    /// and whose nearest point is `reach` metres from the camera?
    #[inline(always)]
    fn voxel_crossed(&self, pc: &Vector3<f64>, lo: &Vector3<f64>, hi: &Vector3<f64>, reach: f64) -> bool {
        let (k, w, h) = (self.k, self.w, self.h);
        let (lengths, inv_d, origin) = (self.lengths, self.inv_d, &self.origin);
        let (half_diag, ext, res) = (self.half_diag, &self.ext, self.spec.resolution_m);
        // A segment shorter than the distance to the cube cannot cross it (pixels without one
        // have length −∞); the compact length array says so first.
        let crosses = |p: usize| length_at_most(lengths[p]) > reach && segment_crosses(origin, &inv_d[p], lo, hi);
        if pc.z <= half_diag.max(ext.z) {
            // The cube touches the camera plane. Rays only reach its part with depth ≤ 2ρ, at
            // most 2ρ·|ray|max from the camera, nearer than `near_m` ≤ `reach`: nothing
            // crosses it.
            return false;
        }
        let inv_z = 1.0 / pc.z;
        let (uc, vc) = (k.fx * pc.x * inv_z + k.cx, k.fy * pc.y * inv_z + k.cy);
        // The pixel nearest to the projected centre first: usually enough.
        let (un, vn) = (uc + 0.5, vc + 0.5);
        if !(un >= 0.0 && vn >= 0.0 && un < w as f64 && vn < h as f64) {
            // Centre outside the image: if the cube overlaps the image at all, the border pixel
            // nearest to the centre is the likeliest to see it.
            let p = (vn.clamp(0.0, h as f64 - 1.0) as i64 as usize) * w + un.clamp(0.0, w as f64 - 1.0) as i64 as usize;
            if crosses(p) {
                return true;
            }
        } else {
            // Truncation is ⌊·⌋ here (both are ≥ 0), without a libm call.
            let (ui, vi) = (un as i64 as usize, vn as i64 as usize);
            let p = vi * w + ui;
            // Sufficient: the ray passes strictly inside the voxel's inscribed ball and the
            // segment reaches the ball's centre plane.
            let (du, dv) = ((ui as f64 - uc) / k.fx, (vi as f64 - vc) / k.fy);
            let off = pc.z * (du * du + dv * dv).sqrt();
            let dist = pc.norm();
            if off < 0.5 * res * (1.0 - 1e-9) && length_at_least(lengths[p]) > dist {
                return true;
            }
            if crosses(p) {
                return true;
            }
        }
        // Otherwise every pixel within the projection of the voxel's camera-frame bounding box
        // (z > 0 on all of it): x/z is monotonic in x and in z, so its extremes are at the box's
        // corners, picked by the sign of x (and likewise for y). Half a pixel-millionth of slack
        // for rounding.
        let (iz_near, iz_far) = (1.0 / (pc.z - ext.z), 1.0 / (pc.z + ext.z));
        let extreme = |lo: f64, hi: f64| {
            (lo * if lo >= 0.0 { iz_far } else { iz_near }, hi * if hi >= 0.0 { iz_near } else { iz_far })
        };
        let (xl, xh) = extreme(pc.x - ext.x, pc.x + ext.x);
        let (yl, yh) = extreme(pc.y - ext.y, pc.y + ext.y);
        let (a, b) =
            (ceil_non_negative(k.fx * xl + k.cx - 1e-6), floor_at_most(k.fx * xh + k.cx + 1e-6, w as f64 - 1.0));
        let (c, d) =
            (ceil_non_negative(k.fy * yl + k.cy - 1e-6), floor_at_most(k.fy * yh + k.cy + 1e-6, h as f64 - 1.0));
        if a > b || c > d {
            return false;
        }
        let (mut a, mut b, mut c, mut d) = (a as i64 as usize, b as i64 as usize, c as i64 as usize, d as i64 as usize);
        if (b - a + 1) * (d - c + 1) > 64 {
            // Seen at a grazing angle the box bound is loose: use the corners.
            let Some(r) = self.rect_of(lo, hi) else { return false };
            (a, b, c, d) = (r.0.max(a), r.1.min(b), r.2.max(c), r.3.min(d));
            if a > b || c > d {
                return false;
            }
        }
        if reach >= self.rect_range((a, b, c, d)).1 {
            return false;
        }
        // Every pixel `crosses` can accept has an f32 length of at least `floor32` (the bound
        // `length_at_most` undoes, less a margin for the cast's rounding): a compare the rows'
        // scan can vectorise, leaving the exact test to the few long enough.
        let floor32 = (reach / (1.0 + F32_LENGTH_SLACK) * (1.0 - 1e-6)) as f32;
        (c..=d).any(|v| {
            let row = &lengths[v * w + a..=v * w + b];
            row.chunks(8).enumerate().any(|(ci, chunk)| {
                let mut long = 0u32;
                for (j, &l) in chunk.iter().enumerate() {
                    long |= u32::from(l >= floor32) << j;
                }
                while long != 0 {
                    let j = long.trailing_zeros() as usize;
                    long &= long - 1;
                    if crosses(v * w + a + ci * 8 + j) {
                        return true;
                    }
                }
                false
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};

    use super::TileBounds;

    #[test]
    fn tile_bounds_of_every_rectangle_equal_a_scan_of_its_tiles() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for (tw, th) in [(1, 1), (5, 3), (17, 9), (120, 68)] {
            // Lengths as fusion stores them: positive, or −∞ for a tile without segments.
            let per_tile: Vec<(f32, f32)> = (0..tw * th)
                .map(|_| {
                    if rng.random_bool(0.1) {
                        (f32::NEG_INFINITY, f32::NEG_INFINITY)
                    } else {
                        let (a, b): (f32, f32) = (rng.random_range(0.1..0.8), rng.random_range(0.1..0.8));
                        (a.min(b), a.max(b))
                    }
                })
                .collect();
            let bounds = TileBounds::new(per_tile.clone(), tw, th);
            for _ in 0..2000 {
                let (x0, x1) = (rng.random_range(0..tw), rng.random_range(0..tw));
                let (y0, y1) = (rng.random_range(0..th), rng.random_range(0..th));
                let (x0, x1, y0, y1) = (x0.min(x1), x0.max(x1), y0.min(y1), y0.max(y1));
                let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                for ty in y0..=y1 {
                    for tx in x0..=x1 {
                        lo = lo.min(per_tile[ty * tw + tx].0);
                        hi = hi.max(per_tile[ty * tw + tx].1);
                    }
                }
                let got = bounds.range((x0, x1), (y0, y1));
                assert_eq!(
                    (got.0.to_bits(), got.1.to_bits()),
                    (lo.to_bits(), hi.to_bits()),
                    "{tw}x{th} {x0}..={x1} {y0}..={y1}"
                );
                assert_eq!(bounds.range((x0, x0), (y0, y0)), per_tile[y0 * tw + x0]);
            }
        }
    }
}
