//! The voxel gain G(ξ): the expected entropy of the ROI voxels that view ξ observes, each voxel
//! counted once however many rays cross it, with its exact gradient.
//!
//! # Why not the ray sum
//! I_s sums T·H over every sample of every ray, so a voxel crossed by 20 rays counts 20 times
//! and a view that brings the ROI closer (more rays through the same voxels) scores higher
//! without seeing one voxel more. The experiments score ROI coverage, a count of voxels.
//!
//! # The equations
//! Ray r visits ROI voxel v with the transmittance-weighted visit
//!
//! ```text
//! o_r(v) = s² · (Δt / ρ) · Σ_i T_r(i) · w_i(v)
//! ```
//!
//! where T_r(i) is the ray's transmittance before sample i (the same as I_s's), w_i(v) the
//! trilinear weight on voxel v's centre of sample i's interval (the mean over m = ⌈Δt/ρ⌉ points
//! spread evenly over [t_i − Δt/2, t_i + Δt/2), so that no voxel a ray passes falls between two
//! samples), Δt the sample spacing, ρ the voxel edge and s the ray stride. Δt/ρ makes o a length in voxel edges (a clear ray straight through a voxel's
//! centre gives o ≈ 1 at any N_r) and s² makes one ray stand for its s × s pixels. The
//! probability that the view observes v is modelled as
//!
//! ```text
//! P_ξ(v) = 1 − exp(−S(v)),   S(v) = Σ_r o_r(v),
//! G(ξ)   = Σ_{v ∈ ROI} H(p_s(v)) · P_ξ(v)          (bits)
//! ∂G/∂ξ  = Σ_v H(p_s(v)) · exp(−S(v)) · ∂S(v)/∂ξ
//! ```
//!
//! The exponential is the Poisson form of 1 − Π_r (1 − o_r(v)): each ray's visit is an
//! independent chance to observe v with rate o_r(v). It agrees with the product for small
//! visits, stays a probability when a ray's visit exceeds 1 (a ray can run along a row of
//! voxels and give one of them o > 1, where 1 − o would turn negative), and is additive in the
//! rays, so the rays are marched independently and their visits summed. A voxel seen clearly
//! by a handful of rays is saturated (P ≈ 1, no gradient): more rays through it add nothing.
//! What moves G is the voxels at the edge of what is seen — behind partial occluders, at the
//! frustum's border, deep in unknown space.
//!
//! # Chord visits (`voxel_gain_chord`)
//! [`super::GainMeasure::VoxelGainChord`] counts a ray's visit of v as the transmittance-weighted
//! length of the ray inside v, the voxels it crosses only:
//!
//! ```text
//! o_r(v) = s² · (1/ρ) · ∫_{t ∈ r ∩ v} T_r(t) dt,   T_r(t) = T_r(i) on [t_i − Δt/2, t_i + Δt/2)
//! ```
//!
//! with P, S and G as above. It is the m → ∞ limit of the trilinear model above with the tent
//! weight w replaced by the voxel's indicator: a clear ray through a voxel's centre still gives
//! o = 1, but no visit spills into neighbours the ray never crosses, the way fusion marks a
//! ray's voxels (see `crate::fusion`). Its cost is one step of a voxel walk per voxel face the
//! ray crosses, where the trilinear model visits eight corners at ⌈Δt/ρ⌉ points per sample.
//! With C(t) = ∫ T from the first sample interval's start (a prefix sum over the intervals), a
//! piece [t_a, t_b] of the ray inside v weighs C(t_b) − C(t_a), and
//!
//! ```text
//! dC(t) = dC(s_k) + dT(k)·(t − s_k) + T(k)·∂t/∂ξ,   ∂t/∂ξ = −(∂o_a/∂ξ + t ∂d_a/∂ξ) / d_a
//! ```
//!
//! for t in interval k (starting at s_k) on a voxel face of constant coordinate a; the ends of
//! the marched intervals are fixed distances and do not move. S(v) is continuous in ξ; its
//! gradient jumps where a ray crosses a voxel's edge (its entry face changes), which the sum
//! over thousands of rays smooths.
//!
//! # The gradient
//! Forward mode along each ray as for I_s: the transmittance's tangent (a, b) (see
//! [`super::ray::Transmittance`]) and ∂w/∂x = ∇w give ∂(T·w)/∂ξ = (dT·w + T·∇w·(E + t_j D)) at
//! each visit point t_j; the D
//! part reaches ξ through the ray's ∂d/∂ξ_k = ∂R/∂ξ_k · d_c, applied per visit.
//!
//! The objective scales G as it scales I_s: `sum` is G, `mean` is G per ROI voxel (bits per
//! voxel) and `log_mean` its logarithm.
//!
//! # Determinism and pruning
//! Rays are grouped in fixed blocks of [`BLOCK_ROWS`] image rows; each block sums its visits in
//! row, column and sample order, and the blocks are added in order, so the result does not
//! depend on the thread count. Pruning is I_s's: only samples whose stencil touches the ROI visit
//! it, and the transmittance cutoff ends a ray early.
//!
//! # Two passes per ray
//! A ray's transmittance does not depend on its visits, so each group of neighbouring rays in a
//! row is marched first for T alone (and its tangent), several rays per instruction where the
//! CPU allows (the request's [`Backend`]; α by the same scalar function, so the same bits as one
//! ray at a time), and then each ray's visits are summed in turn, in the order above.

use nalgebra::Vector3;
use rayon::prelude::*;

use super::config::{Objective, UtilityConfig};
use super::evaluate::{marcher, ViewRays};
use super::field::{entropy_bits, InfoField, Sampler};
use super::ray::{sample_span, RaySetup, SampleSpan, TransmittanceRun, TransmittanceRuns};
use super::Backend;
use super::{GainImage, Utility};
use crate::camera::{CameraIntrinsics, Viewpoint};
use crate::geometry::line_box_faces;
use crate::grid::VoxelGrid;
use crate::CoreError;

/// Image rows per accumulation block (fixed, so the summation order is too).
pub(super) const BLOCK_ROWS: u32 = 16;

/// The voxels that carry entropy as the voxel gain reads them (the ROI, or the ROI and its
/// prior margin): their entropies and where they lie.
struct RoiCells {
    lo: [i64; 3],
    dims: [i64; 3],
    /// p_s(v) per voxel of the box (x fastest). The entropy H(p_s) is taken only for the voxels
    /// a view visits: over a large ROI (a scan's whole region, 1.5 M voxels) taking it for every
    /// voxel on every call would cost more than the rays.
    prob: Vec<f64>,
}

/// True when H(p) > 0, exactly as [`entropy_bits`] gives it: p in (0, 1) (H is then at least
/// the smallest subnormal's share, never rounded to 0; NaN has none).
#[inline(always)]
fn has_entropy(p: f64) -> bool {
    p > 0.0 && p < 1.0
}

impl RoiCells {
    fn new(info: &InfoField) -> Self {
        let (lo, hi) = (info.lo, info.hi);
        let dims: [i64; 3] = std::array::from_fn(|k| hi[k] - lo[k]);
        let mut prob = Vec::with_capacity((dims[0] * dims[1] * dims[2]) as usize);
        for z in lo[2]..hi[2] {
            for y in lo[1]..hi[1] {
                for x in lo[0]..hi[0] {
                    prob.push(info.prob_at([x, y, z]));
                }
            }
        }
        Self { lo, dims, prob }
    }

    /// Voxels of the box.
    fn len(&self) -> usize {
        self.prob.len()
    }

    /// H(p_s) of cell `i`, bits.
    #[inline(always)]
    fn entropy(&self, i: usize) -> f64 {
        entropy_bits(self.prob[i]).0
    }

    /// The local indices of the eight stencil corners at base `v` (x fastest, as trilinear
    /// corners are numbered), `None` for a corner outside the box or without entropy.
    #[inline(always)]
    fn stencil(&self, v: [i64; 3]) -> [Option<usize>; 8] {
        let l = [v[0] - self.lo[0], v[1] - self.lo[1], v[2] - self.lo[2]];
        if (0..3).all(|k| l[k] >= 0 && l[k] + 1 < self.dims[k]) {
            // The whole stencil inside the box: fixed offsets from its base.
            let (sy, sz) = (self.dims[0] as usize, (self.dims[0] * self.dims[1]) as usize);
            let base = (l[0] + self.dims[0] * (l[1] + self.dims[1] * l[2])) as usize;
            // One bounds check for the whole stencil, then plain loads (written out: an array
            // `map` here is left out of line).
            let p = &self.prob[base..=base + sz + sy + 1];
            let at = |o: usize| if has_entropy(p[o]) { Some(base + o) } else { None };
            return [at(0), at(1), at(sy), at(sy + 1), at(sz), at(sz + 1), at(sz + sy), at(sz + sy + 1)];
        }
        std::array::from_fn(|n| self.index([v[0] + (n & 1) as i64, v[1] + (n >> 1 & 1) as i64, v[2] + (n >> 2) as i64]))
    }

    /// The local index of grid voxel `v` when it is an ROI voxel with entropy.
    #[inline(always)]
    fn index(&self, v: [i64; 3]) -> Option<usize> {
        let l = [v[0] - self.lo[0], v[1] - self.lo[1], v[2] - self.lo[2]];
        if (0..3).any(|k| l[k] < 0 || l[k] >= self.dims[k]) {
            return None;
        }
        let i = (l[0] + self.dims[0] * (l[1] + self.dims[1] * l[2])) as usize;
        has_entropy(self.prob[i]).then_some(i)
    }
}

/// Tangents with respect to ξ = (p_c, p_t) as 6-vectors.
type Tangent = [f64; 6];

/// Where a ray's visits go: `visit(cell, weight, tangent)` gets each visit of ROI cell `cell`
/// (weight T·w before the stride and length scaling, and with the gradient its tangent).
trait VisitSink {
    /// Takes one visit.
    fn visit(&mut self, cell: usize, weight: f64, tangent: &Tangent);
}

impl<F: FnMut(usize, f64, &Tangent)> VisitSink for F {
    #[inline(always)]
    fn visit(&mut self, cell: usize, weight: f64, tangent: &Tangent) {
        self(cell, weight, tangent)
    }
}

/// Hands every visit of one ray to an ROI voxel to `sink`: the visit
/// T·w/m (before the stride and length scaling) and, with `GRAD`, its tangent. `run` is the
/// ray's transmittance before each sample of `span` it marched, `ray_jac[k][c]` is ∂d_k/∂ξ_c.
///
/// Each sample i stands for its interval of the ray, [t_i − Δt/2, t_i + Δt/2): `sub` = m points
/// spread evenly over it, each with weight 1/m and the sample's transmittance, visit the voxels
/// around them. With Δt/m ≤ ρ every voxel a ray passes is visited, where the samples alone
/// (Δt = 5.1 mm against the paper's ρ = 2 mm) would leave the voxel layers between two samples'
/// shells unvisited by every ray of the view.
///
/// With x_j = o + t_j d, ∂x_k/∂ξ = N_k(t_j) = e_k + t_j ∂d_k/∂ξ, the tangent of T·w/m is
/// (w/m)·dT + (T/m)·Σ_k ∂w/∂x_k · N_k(t_j): dT once per sample, (T/m)·N_k once per visit point,
/// and four multiply-adds per component per voxel.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn visit_run<const GRAD: bool>(
    s: &Sampler,
    setup: &RaySetup,
    cells: &RoiCells,
    sub: usize,
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    ray_jac: &[Tangent; 3],
    span: &SampleSpan,
    run: TransmittanceRun,
    sink: &mut impl VisitSink,
) {
    // Samples outside the ROI's stencil box (the ray's way in from the grid's entry) only carry
    // the transmittance: none of their visit points (all within ±Δt/2 of the sample) can have
    // a stencil corner in the box, so their visits are skipped whole instead of located and
    // pruned one by one.
    let (info_t0, info_t1) = span.info_t;
    let half_dt = 0.5 * setup.dt;
    let sub_dt = setup.dt / sub as f64;
    let sub_weight = 1.0 / sub as f64;
    let mut tangent = [0.0; 6];
    for (sample, i) in (span.start..span.start + run.len()).enumerate() {
        let t = setup.near + setup.dt * i as f64;
        // Written so that a NaN bound visits (the per-point test then decides).
        if t + half_dt < info_t0 || t - half_dt > info_t1 {
            continue;
        }
        // dT as a 6-vector: a·E + b·D.
        let dt6 = if GRAD { transmittance_tangent(run.tangent(sample), ray_jac) } else { [0.0; 6] };
        let tw = run.value(sample) * sub_weight;
        for j in 0..sub {
            let tj = t + (j as f64 + 0.5 - 0.5 * sub as f64) * sub_dt;
            let (j0, fj) = s.locate(&(o + d * tj));
            if setup.prune && !s.stencil_touches_roi(&j0) {
                continue;
            }
            // (T/m)·N_k(t_j) for the three axes.
            let mut n6 = [[0.0; 6]; 3];
            if GRAD {
                for (k, row) in n6.iter_mut().enumerate() {
                    for c in 0..6 {
                        row[c] = tw * (tj * ray_jac[k][c] + if c == k { 1.0 } else { 0.0 });
                    }
                }
            }
            // Per axis, the factor of a corner at offset 0 and at offset 1, and the sign of its
            // derivative (per metre). Corner n sits at offsets (n & 1, n >> 1 & 1, n >> 2).
            let w = [[1.0 - fj[0], fj[0]], [1.0 - fj[1], fj[1]], [1.0 - fj[2], fj[2]]];
            let sign = [-s.inv_res, s.inv_res];
            let corner = |n: usize| [w[0][n & 1], w[1][n >> 1 & 1], w[2][n >> 2]];
            // Every corner's trilinear weight first, in a form the compiler unrolls, then the
            // visits of the corners with entropy (the weights of the others are never read).
            let weights: [f64; 8] = std::array::from_fn(|n| {
                let w1 = corner(n);
                w1[0] * w1[1] * w1[2]
            });
            for (n, cell) in cells.stencil(j0).into_iter().enumerate() {
                let Some(cell) = cell else { continue };
                let weight = weights[n];
                if GRAD {
                    let w1 = corner(n);
                    let dw =
                        [sign[n & 1] * w1[1] * w1[2], sign[n >> 1 & 1] * w1[0] * w1[2], sign[n >> 2] * w1[0] * w1[1]];
                    let wm = weight * sub_weight;
                    for c in 0..6 {
                        tangent[c] = wm * dt6[c] + dw[0] * n6[0][c] + dw[1] * n6[1][c] + dw[2] * n6[2][c];
                    }
                }
                sink.visit(cell, tw * weight, &tangent);
            }
        }
    }
}

/// How a ray's visits of the ROI voxels are counted.
#[derive(Clone, Copy)]
enum VisitModel {
    /// Trilinear weights from `sub` points per sample interval ([`visit_run`]).
    Trilinear { sub: usize },
    /// The ray's length inside each voxel it crosses ([`visit_chords`]).
    Chord,
}

/// The world box of the ROI's cells (metres) and what a chord walk needs of the grid.
struct CellBox {
    lo_m: Vector3<f64>,
    hi_m: Vector3<f64>,
    /// The grid's minimum corner (metres) and voxel edge ρ (metres).
    min_m: Vector3<f64>,
    res: f64,
}

impl CellBox {
    fn new(cells: &RoiCells, s: &Sampler) -> Self {
        let res = 1.0 / s.inv_res;
        let corner = |v: [i64; 3]| s.min + Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64) * res;
        let hi: [i64; 3] = std::array::from_fn(|k| cells.lo[k] + cells.dims[k]);
        Self { lo_m: corner(cells.lo), hi_m: corner(hi), min_m: s.min, res }
    }
}

/// The transmittance's tangent (a, b) as a 6-vector, dT = a·E + b·D, with `ray_jac[k][c]` =
/// ∂d_k/∂ξ_c.
#[inline(always)]
fn transmittance_tangent((a, b): ([f64; 3], [f64; 3]), ray_jac: &[Tangent; 3]) -> Tangent {
    std::array::from_fn(|c| {
        let direct = if c < 3 { a[c] } else { 0.0 };
        direct + b[0] * ray_jac[0][c] + b[1] * ray_jac[1][c] + b[2] * ray_jac[2][c]
    })
}

/// ∂t/∂ξ of the distance t at which the ray crosses a plane of constant coordinate along `axis`:
/// from o_a + t d_a = const, ∂t/∂ξ = −(∂o_a/∂ξ + t ∂d_a/∂ξ) / d_a.
#[inline(always)]
fn face_tangent(axis: usize, t: f64, inv_d: f64, ray_jac: &[Tangent; 3]) -> Tangent {
    std::array::from_fn(|c| -((if c == axis { 1.0 } else { 0.0 }) + t * ray_jac[axis][c]) * inv_d)
}

/// A ray's transmittance integrated along it, C(t) = ∫ T dt from the first sample interval's
/// start, at each interval's start (and, with the gradient, its tangent): a piece of the ray
/// then weighs C(t_b) − C(t_a) wherever the intervals' ends fall. Reused between rays.
#[derive(Default)]
struct ChordScratch {
    cum: Vec<f64>,
    /// T and the start (m) of each interval the walk crosses.
    trans: Vec<f64>,
    starts: Vec<f64>,
    dcum: Vec<Tangent>,
    /// dT per sample as a 6-vector (a·E + b·D).
    dtrans: Vec<Tangent>,
}

/// One ray's [`ChordScratch`] filled, with what evaluating C(t) needs, and the interval of
/// the last end asked for (the walk asks in increasing t).
struct Prefix<'a> {
    cum: &'a [f64],
    trans: &'a [f64],
    starts: &'a [f64],
    dcum: &'a [Tangent],
    dtrans: &'a [Tangent],
    inv_d: [f64; 3],
    ray_jac: &'a [Tangent; 3],
    /// Index into the arrays of the interval holding the last end.
    at: usize,
}

impl Prefix<'_> {
    /// C(t) and dC(t) for an end at distance `t` on a face along `axis` (usize::MAX: a fixed
    /// distance, which does not move with ξ), t no less than the last end's.
    #[inline(always)]
    fn at<const GRAD: bool>(&mut self, t: f64, axis: usize) -> (f64, Tangent) {
        let mut j = self.at;
        while j + 1 < self.trans.len() && t >= self.starts[j + 1] {
            j += 1;
        }
        self.at = j;
        let (trans, from) = (self.trans[j], t - self.starts[j]);
        let c = self.cum[j] + trans * from;
        let mut dc = [0.0; 6];
        if GRAD {
            let (base, dtk) = (&self.dcum[j], &self.dtrans[j]);
            let face =
                if axis != usize::MAX { face_tangent(axis, t, self.inv_d[axis], self.ray_jac) } else { [0.0; 6] };
            for x in 0..6 {
                dc[x] = base[x] + dtk[x] * from + trans * face[x];
            }
        }
        (c, dc)
    }
}

/// Hands every visit of one ray to an ROI voxel to `sink` as
/// [`visit_run`] does, with the chord model: the ray's path through the ROI's cells is cut at
/// the voxel faces, and the piece [t_a, t_b] inside voxel v visits it with ∫ T dt / Δt over the
/// piece, T(i) being constant over sample i's interval [t_i − Δt/2, t_i + Δt/2) (so the same
/// scaling by s²·Δt/ρ makes o_r(v) = s²·∫ T dt / ρ, a transmittance-weighted length in voxel
/// edges). The integral is C(t_b) − C(t_a) ([`ChordScratch`]); its tangent moves with each
/// end: dC(t) = dC(s_k) + dT(k)·(t − s_k) + T(k)·∂t/∂ξ for t in interval k starting at s_k,
/// where a face's ∂t/∂ξ is [`face_tangent`]'s and a walk's end at an interval's end (a fixed
/// distance) does not move.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn visit_chords<const GRAD: bool>(
    cells: &RoiCells,
    cell_box: &CellBox,
    setup: &RaySetup,
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    ray_jac: &[Tangent; 3],
    span: &SampleSpan,
    run: TransmittanceRun,
    scratch: &mut ChordScratch,
    sink: &mut impl VisitSink,
) {
    let samples = run.len();
    if samples == 0 {
        return;
    }
    let (dt, inv_dt) = (setup.dt, 1.0 / setup.dt);
    let inv_d = [1.0 / d.x, 1.0 / d.y, 1.0 / d.z];
    // Entry into and exit from the cells' box, with the axis of the face crossed there.
    let Some((enter, leave)) = line_box_faces(o, &inv_d, &cell_box.lo_m, &cell_box.hi_m) else { return };
    // The walk covers the marched samples' intervals only.
    let first = span.start;
    let begin = setup.near + dt * first as f64 - 0.5 * dt;
    let end = begin + dt * samples as f64;
    let (t0, axis0) = if enter.0 > begin { enter } else { (begin, usize::MAX) };
    let (t_end, end_axis) = if leave.0 < end { leave } else { (end, usize::MAX) };
    // (Written so that a NaN bound returns too.)
    if t0.partial_cmp(&t_end) != Some(std::cmp::Ordering::Less) {
        return;
    }
    // The intervals the walk crosses, k0..=k1 of the run, with C, T and the start of each.
    // (The cast truncates, which is ⌊·⌋ for t ≥ begin, and saturates below it to 0.)
    let interval = |t: f64| (((t - begin) * inv_dt) as usize).min(samples - 1);
    let (k0, k1) = (interval(t0), interval(t_end));
    let ChordScratch { cum, trans, starts, dcum, dtrans } = scratch;
    cum.clear();
    trans.clear();
    starts.clear();
    cum.push(0.0);
    for k in k0..=k1 {
        let tk = run.value(k);
        trans.push(tk);
        starts.push(begin + dt * k as f64);
        cum.push(cum[k - k0] + tk * dt);
    }
    if GRAD {
        dcum.clear();
        dtrans.clear();
        dcum.push([0.0; 6]);
        for k in k0..=k1 {
            let dtk = transmittance_tangent(run.tangent(k), ray_jac);
            let last = dcum[k - k0];
            dcum.push(std::array::from_fn(|c| last[c] + dtk[c] * dt));
            dtrans.push(dtk);
        }
    }
    let mut prefix = Prefix { cum, trans, starts, dcum, dtrans, inv_d, ray_jac, at: 0 };
    let mut integral = |t: f64, axis: usize| prefix.at::<GRAD>(t, axis);
    // The voxel the walk starts in (from a point just inside it), as a local index into the
    // cells, and how many steps along each axis stay inside the box.
    let mid = t0 + 1e-9 * (t_end - t0).min(dt);
    let x = o + d * mid;
    let mut v: [i64; 3] = std::array::from_fn(|k| {
        let g = ((x[k] - cell_box.min_m[k]) / cell_box.res).floor() as i64;
        g.clamp(cells.lo[k], cells.lo[k] + cells.dims[k] - 1)
    });
    let l: [i64; 3] = std::array::from_fn(|k| v[k] - cells.lo[k]);
    let stride = [1, cells.dims[0], cells.dims[0] * cells.dims[1]];
    let mut cell = l[0] + l[1] * stride[1] + l[2] * stride[2];
    let step: [i64; 3] = std::array::from_fn(|k| if d[k] > 0.0 { stride[k] } else { -stride[k] });
    let mut steps_left: [i64; 3] = std::array::from_fn(|k| if d[k] > 0.0 { cells.dims[k] - 1 - l[k] } else { l[k] });
    // The next voxel face along each axis.
    let face_t = |k: usize, v: i64| {
        if inv_d[k].is_infinite() {
            return f64::INFINITY;
        }
        let plane = cell_box.min_m[k] + (v + i64::from(d[k] > 0.0)) as f64 * cell_box.res;
        (plane - o[k]) * inv_d[k]
    };
    let mut next_face = [face_t(0, v[0]), face_t(1, v[1]), face_t(2, v[2])];
    let (mut c_start, mut dc_start) = integral(t0, axis0);
    loop {
        let a01 = usize::from(next_face[1] < next_face[0]);
        let axis = if next_face[2] < next_face[a01] { 2 } else { a01 };
        let last = next_face[axis] >= t_end;
        let (c_end, dc_end) = if last { integral(t_end, end_axis) } else { integral(next_face[axis], axis) };
        let weight = c_end - c_start;
        if weight > 0.0 && has_entropy(cells.prob[cell as usize]) {
            let mut tangent = [0.0; 6];
            if GRAD {
                for x in 0..6 {
                    tangent[x] = (dc_end[x] - dc_start[x]) * inv_dt;
                }
            }
            sink.visit(cell as usize, weight * inv_dt, &tangent);
        }
        if last || steps_left[axis] == 0 {
            return;
        }
        steps_left[axis] -= 1;
        cell += step[axis];
        v[axis] += if d[axis] > 0.0 { 1 } else { -1 };
        next_face[axis] = face_t(axis, v[axis]);
        (c_start, dc_start) = (c_end, dc_end);
    }
}

/// One marched ray as the visit passes read it.
struct RayVisits<'a> {
    d: &'a Vector3<f64>,
    ray_jac: &'a [Tangent; 3],
    span: &'a SampleSpan,
    run: TransmittanceRun<'a>,
}

/// What every ray's visits of one view share: the model, the fields, the march set-up, the
/// ROI's cells and the camera centre.
struct VisitPass<'a> {
    model: VisitModel,
    sampler: &'a Sampler<'a>,
    setup: &'a RaySetup,
    cells: &'a RoiCells,
    cell_box: &'a CellBox,
    origin: &'a Vector3<f64>,
}

impl VisitPass<'_> {
    /// The visits of one ray by the model ([`visit_run`] or [`visit_chords`]).
    #[inline(always)]
    fn ray<const GRAD: bool>(&self, ray: &RayVisits, chord: &mut ChordScratch, sink: &mut impl VisitSink) {
        let Self { model, sampler: s, setup, cells, cell_box, origin: o } = *self;
        let RayVisits { d, ray_jac, span, run } = *ray;
        match model {
            VisitModel::Trilinear { sub } => visit_run::<GRAD>(s, setup, cells, sub, o, d, ray_jac, span, run, sink),
            VisitModel::Chord => visit_chords::<GRAD>(cells, cell_box, setup, o, d, ray_jac, span, run, chord, sink),
        }
    }
}

/// ∂d_k/∂ξ_c of the ray with camera-frame direction `dc` (zeros without the gradient).
fn ray_jacobian(view: &ViewRays, dc: &Vector3<f64>, gradient: bool) -> [Tangent; 3] {
    let mut out = [[0.0; 6]; 3];
    if gradient {
        for (c, d_rotation) in view.jac.d_rotation.iter().enumerate() {
            let dd = d_rotation * dc;
            for (k, row) in out.iter_mut().enumerate() {
                row[c] = dd[k];
            }
        }
    }
    out
}

/// S(v) and ∂S(v)/∂ξ of the whole view.
struct Visits {
    s: Vec<f64>,
    ds: Vec<[f64; 6]>,
    marched: usize,
    samples: u64,
}

impl Visits {
    fn new(cells: usize, gradient: bool) -> Self {
        Self {
            s: vec![0.0; cells],
            ds: if gradient { vec![[0.0; 6]; cells] } else { Vec::new() },
            marched: 0,
            samples: 0,
        }
    }

    /// Adds one block's sums. Each cell gets its blocks' sums in block order, as a dense sum
    /// over every block would; the cells a block does not visit would add +0, which changes no
    /// sum (S ≥ 0, and a +0 added to a tangent's −0 only turns it into the +0 that the final
    /// gradient sum, starting at +0, reads the same).
    fn add(&mut self, block: &BlockVisits) {
        for (k, &cell) in block.cells.iter().enumerate() {
            self.s[cell as usize] += block.s[k];
            if let Some(ds) = block.ds.get(k) {
                for (x, y) in self.ds[cell as usize].iter_mut().zip(ds) {
                    *x += y;
                }
            }
        }
        self.marched += block.marched;
        self.samples += block.samples;
    }
}

/// The sums of one block of rows, for the cells it visits only (in first-visit order).
struct BlockVisits {
    cells: Vec<u32>,
    s: Vec<f64>,
    ds: Vec<[f64; 6]>,
    marched: usize,
    samples: u64,
}

/// A thread's dense scratch for one block's sums, kept between calls so that a large ROI's
/// arrays are not allocated and zeroed for every block of every call; the cells a block
/// touched are cleared after it.
#[derive(Default)]
struct BlockScratch {
    s: Vec<f64>,
    ds: Vec<[f64; 6]>,
    /// Per cell, the block (numbered per thread) that last touched it.
    stamp: Vec<u64>,
    touched: Vec<u32>,
    block: u64,
    /// The transmittance of the rays of the group being marched.
    runs: TransmittanceRuns,
    /// The chord model's integrals of one ray.
    chord: ChordScratch,
}

/// One block's sums in a thread's [`BlockScratch`], as the block's rays visit the cells.
struct BlockSums<'a, const GRAD: bool> {
    s: &'a mut [f64],
    ds: &'a mut [[f64; 6]],
    stamp: &'a mut [u64],
    touched: &'a mut Vec<u32>,
    block: u64,
}

impl<const GRAD: bool> VisitSink for BlockSums<'_, GRAD> {
    #[inline(always)]
    fn visit(&mut self, cell: usize, weight: f64, tangent: &Tangent) {
        if !GRAD {
            // Visits are never negative and the scratch starts at +0, so without tangents a
            // cell's sum leaves +0 once, at its first positive visit: that marks it touched,
            // with no stamp to read. (A cell whose visits are all +0 is left out, as its S = 0
            // adds nothing to G.)
            let before = self.s[cell];
            self.s[cell] = before + weight;
            if before == 0.0 && weight > 0.0 {
                self.touched.push(cell as u32);
            }
            return;
        }
        if self.stamp[cell] != self.block {
            self.stamp[cell] = self.block;
            self.touched.push(cell as u32);
        }
        self.s[cell] += weight;
        for (t, x) in self.ds[cell].iter_mut().zip(tangent) {
            *t += x;
        }
    }
}

thread_local! {
    static SCRATCH: std::cell::RefCell<BlockScratch> = std::cell::RefCell::new(BlockScratch::default());
}

/// Image rows `first..end` of one accumulation block.
#[derive(Clone, Copy)]
struct BlockRows {
    first: u32,
    end: u32,
}

/// What every block's march shares: the view's rays, the fields, the ROI's cells and the
/// visit points per sample.
struct BlockMarch<'a> {
    view: &'a ViewRays<'a>,
    sampler: &'a Sampler<'a>,
    cells: &'a RoiCells,
    cell_box: &'a CellBox,
    visits: VisitModel,
    gradient: bool,
    /// The marcher of the rays' transmittance (several rays per instruction, the same bits).
    backend: Backend,
}

/// One ray of a group: its direction, ∂d/∂ξ and the samples that can matter.
struct RayLane {
    d: Vector3<f64>,
    ray_jac: [Tangent; 3],
    span: Option<SampleSpan>,
}

impl BlockMarch<'_> {
    /// The transmittance before each sample of every ray of `rays` (at most the backend's
    /// lanes), into `runs` (lane l for ray l): by the backend's lanes, or of the one ray.
    #[inline(always)]
    fn march_transmittance(&self, rays: &[RayLane], runs: &mut TransmittanceRuns) {
        let (s, setup, origin) = (self.sampler, &self.view.setup, &self.view.origin);
        #[cfg(target_arch = "x86_64")]
        if self.backend != Backend::Scalar {
            let args = super::simd::MarchArgs { sampler: s, setup, origin: *origin };
            let d: [Vector3<f64>; 8] = std::array::from_fn(|l| rays.get(l).map_or(Vector3::zeros(), |r| r.d));
            let spans: [Option<SampleSpan>; 8] = std::array::from_fn(|l| rays.get(l).and_then(|r| r.span));
            let n = rays.len();
            // SAFETY: the backend is available (the request checked it).
            unsafe {
                match (self.backend, self.gradient) {
                    (Backend::Avx512, true) => {
                        super::simd::avx512::march_transmittance::<true>(&args, &d[..n], &spans[..n], runs)
                    }
                    (Backend::Avx512, false) => {
                        super::simd::avx512::march_transmittance::<false>(&args, &d[..n], &spans[..n], runs)
                    }
                    (_, true) => super::simd::avx2::march_transmittance::<true>(&args, &d[..n], &spans[..n], runs),
                    (_, false) => super::simd::avx2::march_transmittance::<false>(&args, &d[..n], &spans[..n], runs),
                }
            }
            return;
        }
        debug_assert!(rays.len() <= 1);
        if let Some(RayLane { d, span: Some(span), .. }) = rays.first() {
            if self.gradient {
                runs.march::<true>(s, setup, origin, d, span);
            } else {
                runs.march::<false>(s, setup, origin, d, span);
            }
        }
    }

    /// The visits of one block of rows, by the loop compiled for AVX2 where the CPU has it.
    /// Both copies run the same IEEE operations in the same order (no FMA is enabled), so they
    /// give the same bits; the wider registers only let the compiler pack the tangents' six
    /// lanes.
    fn visits(&self, block: BlockRows) -> BlockVisits {
        SCRATCH.with_borrow_mut(|scratch| {
            #[cfg(target_arch = "x86_64")]
            if use_avx2() {
                // SAFETY: the CPU supports AVX2, checked at run time just above.
                return unsafe {
                    if self.gradient {
                        self.visits_avx2::<true>(block, scratch)
                    } else {
                        self.visits_avx2::<false>(block, scratch)
                    }
                };
            }
            if self.gradient {
                self.visits_body::<true>(block, scratch)
            } else {
                self.visits_body::<false>(block, scratch)
            }
        })
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn visits_avx2<const GRAD: bool>(&self, block: BlockRows, scratch: &mut BlockScratch) -> BlockVisits {
        self.visits_body::<GRAD>(block, scratch)
    }

    /// Rows in row, column and sample order (the fixed summation order within a block), summed
    /// in the thread's scratch.
    #[inline(always)]
    fn visits_body<const GRAD: bool>(&self, block: BlockRows, scratch: &mut BlockScratch) -> BlockVisits {
        let (view, cells) = (self.view, self.cells);
        let n = cells.len();
        if scratch.s.len() < n {
            scratch.s.resize(n, 0.0);
            scratch.stamp.resize(n, 0);
        }
        if GRAD && scratch.ds.len() < n {
            scratch.ds.resize(n, [0.0; 6]);
        }
        scratch.block += 1;
        scratch.touched.clear();
        let (mut marched, mut total_samples) = (0, 0u64);
        {
            let BlockScratch { s: acc_s, ds: acc_ds, stamp, touched, block: this_block, runs, chord } = &mut *scratch;
            let this_block = *this_block;
            let mut sums = BlockSums::<GRAD> { s: acc_s, ds: acc_ds, stamp, touched, block: this_block };
            let (setup, origin) = (&view.setup, &view.origin);
            let pass =
                VisitPass { model: self.visits, sampler: self.sampler, setup, cells, cell_box: self.cell_box, origin };
            let lanes = self.backend.lanes();
            let mut rays: Vec<RayLane> = Vec::with_capacity(lanes);
            for r in block.first..block.end {
                let mut c = view.col_range.start;
                while c < view.col_range.end {
                    // A group of neighbouring rays: their transmittance marched together, then
                    // their visits one ray after the other (the summation order stays the rays').
                    rays.clear();
                    for c in c..(c + lanes as u32).min(view.col_range.end) {
                        let (dc, d) = view.ray_directions(r, c);
                        rays.push(RayLane {
                            d,
                            ray_jac: ray_jacobian(view, &dc, GRAD),
                            span: sample_span(setup, origin, &d),
                        });
                    }
                    c += rays.len() as u32;
                    self.march_transmittance(&rays, runs);
                    for (l, ray) in rays.iter().enumerate() {
                        let Some(span) = &ray.span else { continue };
                        let run = runs.lane(l);
                        let ray = RayVisits { d: &ray.d, ray_jac: &ray.ray_jac, span, run };
                        pass.ray::<GRAD>(&ray, chord, &mut sums);
                        if ray.run.len() > 0 {
                            marched += 1;
                            total_samples += ray.run.len() as u64;
                        }
                    }
                }
            }
        }
        let mut out = BlockVisits {
            cells: scratch.touched.clone(),
            s: Vec::with_capacity(scratch.touched.len()),
            ds: Vec::with_capacity(if GRAD { scratch.touched.len() } else { 0 }),
            marched,
            samples: total_samples,
        };
        for &cell in &scratch.touched {
            let i = cell as usize;
            out.s.push(std::mem::take(&mut scratch.s[i]));
            if GRAD {
                out.ds.push(std::mem::take(&mut scratch.ds[i]));
            }
        }
        out
    }
}

/// Whether this CPU runs the voxel-gain loop compiled for AVX2 (the same bits either way).
#[cfg(target_arch = "x86_64")]
fn use_avx2() -> bool {
    #[cfg(test)]
    if SCALAR_ONLY.load(std::sync::atomic::Ordering::Relaxed) {
        return false;
    }
    std::is_x86_feature_detected!("avx2")
}

/// Set by a test to run the baseline loop on an AVX2 CPU.
#[cfg(test)]
pub(super) static SCALAR_ONLY: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Evaluates G(ξ) (and with `want_gradient` its gradient, with `want_image` each ray's share),
/// the rays' transmittance by `backend`'s marcher.
#[allow(clippy::too_many_arguments)]
pub(super) fn evaluate_voxel_gain(
    grid: &VoxelGrid,
    info: &InfoField,
    intrinsics: &CameraIntrinsics,
    viewpoint: &Viewpoint,
    config: &UtilityConfig,
    want_image: bool,
    want_gradient: bool,
    backend: Backend,
    chords: bool,
) -> Result<(Utility, Option<GainImage>), CoreError> {
    let view = ViewRays::new(grid, info, intrinsics, viewpoint, config)?;
    let backend = marcher(backend, config)?;
    let sampler = Sampler::new(grid, info);
    let cells = RoiCells::new(info);
    let cell_box = CellBox::new(&cells, &sampler);
    let scale = view.setup.dt / grid.spec().resolution_m * (view.stride as f64).powi(2);
    let visits = if chords {
        VisitModel::Chord
    } else {
        // Visit points per sample: at most one voxel edge apart along the ray.
        VisitModel::Trilinear { sub: (view.setup.dt / grid.spec().resolution_m).ceil().max(1.0) as usize }
    };
    let rows = view.row_range.clone();
    let blocks = rows.len().div_ceil(BLOCK_ROWS as usize) as u32;
    let march = BlockMarch {
        view: &view,
        sampler: &sampler,
        cells: &cells,
        cell_box: &cell_box,
        visits,
        gradient: want_gradient,
        backend,
    };
    let per_block: Vec<BlockVisits> = (0..blocks)
        .into_par_iter()
        .map(|b| {
            let first = rows.start + b * BLOCK_ROWS;
            march.visits(BlockRows { first, end: (first + BLOCK_ROWS).min(rows.end) })
        })
        .collect();
    let mut total = Visits::new(cells.len(), want_gradient);
    for block in &per_block {
        total.add(block);
    }
    // o is measured in voxel edges and stands for the ray's stride × stride pixels.
    for x in total.s.iter_mut() {
        *x *= scale;
    }
    for t in total.ds.iter_mut() {
        for x in t.iter_mut() {
            *x *= scale;
        }
    }
    let mut gain = 0.0;
    let mut gradient = [0.0; 6];
    for (i, &s) in total.s.iter().enumerate() {
        if s == 0.0 {
            continue;
        }
        let h = cells.entropy(i);
        let unseen = (-s).exp();
        gain += h * (1.0 - unseen);
        if want_gradient {
            for (g, ds) in gradient.iter_mut().zip(&total.ds[i]) {
                *g += h * unseen * ds;
            }
        }
    }
    let image_pass = VisitPass {
        model: visits,
        sampler: &sampler,
        setup: &view.setup,
        cells: &cells,
        cell_box: &cell_box,
        origin: &view.origin,
    };
    let image = want_image.then(|| {
        // Each ray's share of G: of every voxel it visits, the part of H·P in proportion to its
        // visit, o_r(v) / S(v). The shares sum to G.
        let per_row: Vec<Vec<f32>> = (0..view.rows)
            .into_par_iter()
            .map(|r| {
                let mut row = vec![0.0f32; view.cols as usize];
                if !rows.contains(&r) {
                    return row;
                }
                let mut runs = TransmittanceRuns::default();
                let mut chord = ChordScratch::default();
                for c in view.col_range.clone() {
                    let (_, d) = view.ray_directions(r, c);
                    let mut share = 0.0;
                    let (setup, origin, no_jac) = (&view.setup, &view.origin, [[0.0; 6]; 3]);
                    if let Some(span) = sample_span(setup, origin, &d) {
                        runs.march::<false>(&sampler, setup, origin, &d, &span);
                        let ray = RayVisits { d: &d, ray_jac: &no_jac, span: &span, run: runs.lane(0) };
                        let mut share_of = |cell: usize, weight: f64, _: &Tangent| {
                            // A visit of weight 0 has no share (and its cell may have S = 0).
                            if weight <= 0.0 {
                                return;
                            }
                            let s = total.s[cell];
                            share += cells.entropy(cell) * (1.0 - (-s).exp()) * weight * scale / s;
                        };
                        image_pass.ray::<false>(&ray, &mut chord, &mut share_of);
                    }
                    row[c as usize] = share as f32;
                }
                row
            })
            .collect();
        GainImage { width: view.cols, height: view.rows, gain_bits: per_row.into_iter().flatten().collect() }
    });
    let voxels = cells.len().max(1) as f64;
    let (value, value_gradient) = match config.objective {
        Objective::Sum => (gain, gradient),
        Objective::Mean => (gain / voxels, gradient.map(|g| g / voxels)),
        Objective::LogMean => {
            let g = gain.max(1e-300);
            ((g / voxels).ln(), gradient.map(|x| x / g))
        }
    };
    let utility = Utility {
        value,
        gain_bits: gain,
        gradient: value_gradient.into(),
        rays: view.ray_count(),
        rays_marched: total.marched,
        roi_rays: view.roi_rays(),
        samples: total.samples,
    };
    Ok((utility, image))
}
