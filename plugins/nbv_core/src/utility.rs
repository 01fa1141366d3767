//! The viewpoint utility of paper §IV-C: differentiable ray sampling of the expected semantic
//! information gain I_s(ξ) and its exact gradient ∂I_s/∂ξ.
//!
//! For every ray r(t) = p_c + t·d through the camera's field of view, N_r points are sampled
//! uniformly in t ∈ [t_n, t_f] (t is the Euclidean distance along the unit direction d, metres).
//! At each point the occupancy p_o and semantic probability p_s are trilinearly interpolated
//! between voxel centres, and
//!
//! ```text
//! I_s(r) = Σ_i T(i) · H(p_s(i)),   T(i) = Π_{j<i} (1 − α(p_o(j))),   I_s(ξ) = Σ_r I_s(r)
//! ```
//!
//! with H the binary Shannon entropy in bits and α the opacity (see [`Opacity`]). Outside the grid
//! p_o = 0 (known empty: the grid covers the whole plant region) and p_s = 1 (certain background).
//!
//! # The gradient
//! The gradient is exact forward-mode differentiation, written out by hand. Every sample point
//! depends on ξ through ∂x/∂ξ = E + t·D, with E = [I₃ 0] and D = ∂d/∂ξ (one 3 × 6 matrix per
//! ray, from [`Viewpoint::rotation_with_jacobian`]). Any derivative carried along a ray is
//! therefore a·E + b·D for two 3-vectors (a, b): the six tangent components cost the same as
//! two spatial gradients, and D is applied once per ray at the end.
//!
//! # Pruning (exact)
//! With `prune` on, work that provably adds nothing is skipped:
//! - a sample whose trilinear stencil lies entirely outside the grid has α = 0 and H = 0;
//! - a sample whose stencil touches no ROI voxel has H = 0 (only ROI voxels carry entropy, see
//!   [`crate::grid`]), so a ray stops at its exit from the ROI's stencil box, and a ray that
//!   never enters it contributes exactly 0;
//! - a ray stops once T drops below `transmittance_cutoff`; what it skips is at most
//!   `cutoff × remaining samples` bits per ray (0 disables this, making pruning bit-exact up to
//!   summation order).
//!
//! The dense reference (`prune = false`) evaluates every sample of every ray.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::camera::{CameraIntrinsics, Viewpoint};
use crate::geometry::{floor_i64, line_box_interval};
use crate::grid::VoxelGrid;
use crate::CoreError;

#[cfg(target_arch = "x86_64")]
mod simd;

/// Which ray marcher evaluates the utility: all give the same samples and equations, the SIMD
/// ones agree with each other bit for bit and with the scalar one to the last bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    /// One ray at a time (the reference; always available).
    Scalar,
    /// Four rays per instruction (x86-64 with AVX2).
    Avx2,
    /// Eight rays per instruction (x86-64 with AVX-512F).
    Avx512,
}

impl Backend {
    /// The widest marcher this CPU can run.
    pub fn detect() -> Self {
        [Backend::Avx512, Backend::Avx2].into_iter().find(|b| b.is_available()).unwrap_or(Backend::Scalar)
    }

    /// Whether this CPU can run it.
    pub fn is_available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        return match self {
            Backend::Scalar => true,
            Backend::Avx2 => simd::avx2::available(),
            Backend::Avx512 => simd::avx512::available(),
        };
        #[cfg(not(target_arch = "x86_64"))]
        return self == Backend::Scalar;
    }

    /// Rays marched per call (1 for the scalar marcher).
    pub fn lanes(self) -> usize {
        match self {
            Backend::Scalar => 1,
            Backend::Avx2 => 4,
            Backend::Avx512 => 8,
        }
    }

    /// A short lower-case name (`scalar`, `avx2`, `avx512`).
    pub fn name(self) -> &'static str {
        match self {
            Backend::Scalar => "scalar",
            Backend::Avx2 => "avx2",
            Backend::Avx512 => "avx512",
        }
    }
}

/// How occupancy becomes opacity along a ray.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Opacity {
    /// α = p_o, as written in the paper.
    Raw,
    /// A steep sigmoid of p_o, as in the authors' released code, rescaled so that α(0) = 0,
    /// α(0.5) = 0.5 and α(1) = 1: α = (σ(k(p_o − ½)) − σ(−k/2)) / (σ(k/2) − σ(−k/2)).
    Sigmoid {
        /// Steepness k.
        steepness: f64,
    },
}

/// The quantity the planner maximises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// I_s(ξ): the summed gain in bits (paper Eq. 8).
    Sum,
    /// I_s(ξ) / number of rays: the mean gain per ray in bits, independent of image size.
    Mean,
    /// log(mean gain per ray), as in the authors' released code.
    LogMean,
}

/// Parameters of the ray-sampling utility.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UtilityConfig {
    /// Near bound t_n in metres.
    pub near_m: f64,
    /// Far bound t_f in metres.
    pub far_m: f64,
    /// Samples per ray N_r.
    pub samples_per_ray: usize,
    /// Cast one ray per `stride × stride` pixel block (1 = every pixel, the paper's setting).
    pub stride: u32,
    /// Occupancy → opacity mapping.
    pub opacity: Opacity,
    /// What is returned as `value` and differentiated.
    pub objective: Objective,
    /// Skip work that provably adds nothing (see module docs).
    pub prune: bool,
    /// With `prune`, stop a ray once its transmittance falls below this.
    pub transmittance_cutoff: f64,
}

impl Default for UtilityConfig {
    /// The default is the sigmoid opacity with k = 20: with α = p_o, free space that OctoMap
    /// clamps at p_o = 0.12 absorbs 12 % per sample, so 5 cm of already-observed air in front of
    /// the ROI hides it; the sigmoid makes observed free space nearly transparent (α(0.12) ≈ 6e-4)
    /// while unknown space still occludes (α(0.5) = 0.5). The objective is the paper's sum.
    fn default() -> Self {
        Self {
            near_m: 0.10,
            far_m: 0.75,
            samples_per_ray: 128,
            stride: 1,
            opacity: Opacity::Sigmoid { steepness: 20.0 },
            objective: Objective::Sum,
            prune: true,
            transmittance_cutoff: 1e-6,
        }
    }
}

impl UtilityConfig {
    /// Checks ranges.
    pub fn validate(&self) -> Result<(), CoreError> {
        if !(self.near_m > 0.0 && self.far_m > self.near_m && self.far_m.is_finite()) {
            return Err(CoreError::InvalidConfig(format!(
                "utility needs 0 < near < far, got {}..{} m",
                self.near_m, self.far_m
            )));
        }
        if self.samples_per_ray < 2 || self.stride == 0 {
            return Err(CoreError::InvalidConfig("utility needs ≥ 2 samples per ray and stride ≥ 1".into()));
        }
        if let Opacity::Sigmoid { steepness } = self.opacity {
            if !(steepness > 0.0 && steepness.is_finite()) {
                return Err(CoreError::InvalidConfig("sigmoid steepness must be > 0".into()));
            }
        }
        if !(0.0..1.0).contains(&self.transmittance_cutoff) {
            return Err(CoreError::InvalidConfig("transmittance cutoff must lie in [0, 1)".into()));
        }
        Ok(())
    }
}

/// The utility of one viewpoint and its gradient.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Utility {
    /// The objective (I_s in bits, or log mean gain).
    pub value: f64,
    /// I_s(ξ) in bits, scaled by stride² to estimate the full-resolution sum.
    pub gain_bits: f64,
    /// ∂value/∂ξ for ξ = (p_c, p_t), per metre.
    pub gradient: [f64; 6],
    /// Rays in the evaluation.
    pub rays: usize,
    /// Rays that were actually marched (the rest provably add nothing).
    pub rays_marched: usize,
    /// Rays inside the image rectangle bounding the ROI's projection (all rays when it is
    /// unbounded or pruning is off): the "ROI rays", a natural per-ray normaliser of I_s.
    pub roi_rays: usize,
    /// Samples evaluated.
    pub samples: u64,
}

impl Utility {
    /// Euclidean norm of the gradient.
    pub fn gradient_norm(&self) -> f64 {
        self.gradient.iter().map(|g| g * g).sum::<f64>().sqrt()
    }
}

/// Per-ray gain (bits) at the evaluation's ray resolution, row-major (paper Fig. 4 bottom row).
#[derive(Clone, Debug, PartialEq)]
pub struct GainImage {
    /// Width in rays.
    pub width: u32,
    /// Height in rays.
    pub height: u32,
    /// Gain of each ray in bits.
    pub gain_bits: Vec<f32>,
}

/// The entropy's derivative log2(q/p) is taken at p clamped this far from 0 and 1.
const ENTROPY_EPS: f64 = 1e-12;

/// Binary Shannon entropy in bits and its derivative.
#[inline]
fn entropy_bits(p: f64) -> (f64, f64) {
    if p <= 0.0 || p >= 1.0 {
        return (0.0, 0.0);
    }
    let q = 1.0 - p;
    let (lp, lq) = (p.log2(), q.log2());
    let h = -(p * lp + q * lq);
    // H'(p) = log2(q/p); the clamp only matters within 1e-12 of 0 or 1.
    let dh = if p > ENTROPY_EPS && p < 1.0 - ENTROPY_EPS {
        lq - lp
    } else {
        let pc = p.clamp(ENTROPY_EPS, 1.0 - ENTROPY_EPS);
        ((1.0 - pc) / pc).log2()
    };
    (h, dh)
}

/// Opacity and its derivative with respect to p_o.
#[derive(Clone, Copy)]
enum OpacityFn {
    Raw,
    Sigmoid { k: f64, s0: f64, inv_span: f64 },
}

impl OpacityFn {
    fn new(o: Opacity) -> Self {
        match o {
            Opacity::Raw => OpacityFn::Raw,
            Opacity::Sigmoid { steepness: k } => {
                let s0 = 1.0 / (1.0 + (k / 2.0).exp());
                let s1 = 1.0 / (1.0 + (-k / 2.0).exp());
                OpacityFn::Sigmoid { k, s0, inv_span: 1.0 / (s1 - s0) }
            }
        }
    }

    #[inline]
    fn eval(self, p: f64) -> (f64, f64) {
        match self {
            OpacityFn::Raw => (p.clamp(0.0, 1.0), 1.0),
            OpacityFn::Sigmoid { k, s0, inv_span } => {
                let s = 1.0 / (1.0 + (-k * (p - 0.5)).exp());
                (((s - s0) * inv_span).clamp(0.0, 1.0), k * s * (1.0 - s) * inv_span)
            }
        }
    }
}

/// Read-only view of the grid for the sampler.
struct Sampler<'a> {
    occ: &'a [i16],
    lut: &'a [f64],
    grid: &'a VoxelGrid,
    dims: [i64; 3],
    min: Vector3<f64>,
    inv_res: f64,
    roi_lo: [i64; 3],
    roi_hi: [i64; 3],
    sem: &'a [f64],
    sem_dims: [usize; 3],
    sem_lo: [i64; 3],
}

/// A trilinearly interpolated value and its spatial gradient (per metre).
#[derive(Clone, Copy)]
struct Interp {
    value: f64,
    grad: Vector3<f64>,
}

#[inline]
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

#[inline]
fn trilinear(c: &[f64; 8], f: &[f64; 3], inv_res: f64) -> Interp {
    // c index: dx + 2 dy + 4 dz
    let (fx, fy, fz) = (f[0], f[1], f[2]);
    let c00 = lerp(c[0], c[1], fx);
    let c10 = lerp(c[2], c[3], fx);
    let c01 = lerp(c[4], c[5], fx);
    let c11 = lerp(c[6], c[7], fx);
    let c0 = lerp(c00, c10, fy);
    let c1 = lerp(c01, c11, fy);
    let dz = c1 - c0;
    let dy = lerp(c10 - c00, c11 - c01, fz);
    let dx = lerp(lerp(c[1] - c[0], c[3] - c[2], fy), lerp(c[5] - c[4], c[7] - c[6], fy), fz);
    Interp { value: lerp(c0, c1, fz), grad: Vector3::new(dx, dy, dz) * inv_res }
}

impl<'a> Sampler<'a> {
    fn new(grid: &'a VoxelGrid) -> Self {
        let spec = grid.spec();
        let b = grid.roi_box();
        let (sem, sem_dims, sem_lo) = grid.padded_semantic();
        Self {
            sem,
            sem_dims,
            sem_lo,
            occ: grid.occupancy_raw(),
            lut: grid.occupancy_lut(),
            grid,
            dims: spec.dims.map(|d| d as i64),
            min: spec.min_m,
            inv_res: 1.0 / spec.resolution_m,
            roi_lo: b.lo.map(|v| v as i64),
            roi_hi: b.hi.map(|v| v as i64),
        }
    }

    /// Base corner and fractions of a world point (voxel centres at integer coordinates).
    #[inline(always)]
    fn locate(&self, x: &Vector3<f64>) -> ([i64; 3], [f64; 3]) {
        let mut i0 = [0i64; 3];
        let mut f = [0.0; 3];
        for k in 0..3 {
            let g = (x[k] - self.min[k]) * self.inv_res - 0.5;
            let fl = floor_i64(g);
            i0[k] = fl;
            f[k] = g - fl as f64;
        }
        (i0, f)
    }

    /// Interpolated occupancy; `uniform` is the shared raw value when all eight corners hold the
    /// same one (then p_o is exactly that value and its gradient exactly zero).
    #[inline(always)]
    fn occupancy(&self, i0: &[i64; 3], f: &[f64; 3]) -> (Interp, Option<i16>) {
        let [nx, ny, nz] = self.dims;
        let mut c = [0.0f64; 8];
        if i0[0] >= 0 && i0[1] >= 0 && i0[2] >= 0 && i0[0] + 1 < nx && i0[1] + 1 < ny && i0[2] + 1 < nz {
            let sy = nx as usize;
            let sz = (nx * ny) as usize;
            let base = (i0[0] + nx * (i0[1] + ny * i0[2])) as usize;
            // One bounds check for the whole stencil, then plain loads.
            let w = &self.occ[base..=base + sz + sy + 1];
            let raw = [w[0], w[1], w[sy], w[sy + 1], w[sz], w[sz + 1], w[sz + sy], w[sz + sy + 1]];
            // All eight equal, tested as four x-adjacent pairs without branching per corner.
            let pair = |a: i16, b: i16| a as u16 as u32 | (b as u16 as u32) << 16;
            let p0 = pair(raw[0], raw[1]);
            let same = (p0 == pair(raw[2], raw[3])) & (p0 == pair(raw[4], raw[5])) & (p0 == pair(raw[6], raw[7]));
            if same & (raw[0] == raw[1]) {
                let p = self.lut[raw[0] as u16 as usize];
                return (Interp { value: p, grad: Vector3::zeros() }, Some(raw[0]));
            }
            for (ci, r) in c.iter_mut().zip(raw) {
                *ci = self.lut[r as u16 as usize];
            }
        } else {
            for (n, ci) in c.iter_mut().enumerate() {
                let (i, j, k) = (i0[0] + (n & 1) as i64, i0[1] + (n >> 1 & 1) as i64, i0[2] + (n >> 2) as i64);
                if i >= 0 && j >= 0 && k >= 0 && i < nx && j < ny && k < nz {
                    *ci = self.lut[self.occ[(i + nx * (j + ny * k)) as usize] as u16 as usize];
                }
            }
        }
        (trilinear(&c, f, self.inv_res), None)
    }

    /// True when the stencil at `i0` touches an ROI voxel (otherwise p_s ≡ 1 and H ≡ 0).
    #[inline]
    fn stencil_touches_roi(&self, i0: &[i64; 3]) -> bool {
        (0..3).all(|k| i0[k] + 1 >= self.roi_lo[k] && i0[k] < self.roi_hi[k])
    }

    #[inline(always)]
    fn semantic(&self, i0: &[i64; 3], f: &[f64; 3]) -> Interp {
        let mut c = [1.0f64; 8];
        if self.stencil_touches_roi(i0) {
            // Inside the padded array: direct reads.
            let d = self.sem_dims;
            let base = (i0[0] - self.sem_lo[0]) as usize
                + d[0] * ((i0[1] - self.sem_lo[1]) as usize + d[1] * (i0[2] - self.sem_lo[2]) as usize);
            let (sy, sz) = (d[0], d[0] * d[1]);
            let offs = [0, 1, sy, sy + 1, sz, sz + 1, sz + sy, sz + sy + 1];
            for (ci, o) in c.iter_mut().zip(offs) {
                *ci = self.sem[base + o];
            }
        } else {
            return Interp { value: 1.0, grad: Vector3::zeros() };
        }
        if c.iter().all(|&v| v == c[0]) {
            return Interp { value: c[0], grad: Vector3::zeros() };
        }
        trilinear(&c, f, self.inv_res)
    }

    /// The same as [`Sampler::semantic`] with a bounds check per corner: the dense reference
    /// uses it, so the pruned-versus-dense test also checks the padded fast path.
    fn semantic_checked(&self, i0: &[i64; 3], f: &[f64; 3]) -> Interp {
        let mut c = [1.0f64; 8];
        for (n, ci) in c.iter_mut().enumerate() {
            *ci = self.grid.semantic_prob_at(
                i0[0] + (n & 1) as i64,
                i0[1] + (n >> 1 & 1) as i64,
                i0[2] + (n >> 2) as i64,
            );
        }
        if c.iter().all(|&v| v == c[0]) {
            return Interp { value: c[0], grad: Vector3::zeros() };
        }
        trilinear(&c, f, self.inv_res)
    }
}

/// Remembers the last (input → output) of an expensive scalar function: along a ray, runs of
/// samples in uniform space (unknown, or observed free) repeat the same input.
struct Memo {
    input: u64,
    output: (f64, f64),
}

impl Memo {
    fn new() -> Self {
        Self { input: u64::MAX, output: (0.0, 0.0) }
    }

    #[inline]
    fn get(&mut self, input: u64, f: impl FnOnce() -> (f64, f64)) -> (f64, f64) {
        if input != self.input {
            self.input = input;
            self.output = f();
        }
        self.output
    }
}

/// Entry and exit distances of a ray into an axis-aligned box, or `None` if it misses.
#[inline]
fn ray_box(o: &Vector3<f64>, inv_d: &[f64; 3], lo: &Vector3<f64>, hi: &Vector3<f64>) -> Option<(f64, f64)> {
    line_box_interval(o, inv_d, lo, hi).filter(|(t0, t1)| t0 <= t1)
}

/// Result of marching one ray: gain, tangent (a, b) and samples evaluated.
#[derive(Default)]
struct RayResult {
    gain: f64,
    a: Vector3<f64>,
    b: Vector3<f64>,
    samples: u32,
}

struct RaySetup {
    near: f64,
    dt: f64,
    n: usize,
    opacity: OpacityFn,
    prune: bool,
    cutoff: f64,
    /// Stencil box of the grid (world), for skipping samples before the grid.
    grid_lo: Vector3<f64>,
    grid_hi: Vector3<f64>,
    /// Stencil box of the ROI (world), where entropy can be non-zero.
    info_lo: Vector3<f64>,
    info_hi: Vector3<f64>,
}

/// The samples of a ray that can matter: all of them, or with pruning those from the grid's
/// entry to the ROI's exit (`None` when the ray misses the ROI's stencil box).
#[inline]
fn sample_range(setup: &RaySetup, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<(usize, usize)> {
    if !setup.prune {
        return Some((0, setup.n - 1));
    }
    let far = setup.near + setup.dt * (setup.n - 1) as f64;
    let inv_d = [1.0 / d.x, 1.0 / d.y, 1.0 / d.z];
    let (ti0, ti1) = ray_box(o, &inv_d, &setup.info_lo, &setup.info_hi)?;
    if ti1 < setup.near || ti0 > far {
        return None;
    }
    let tg0 = ray_box(o, &inv_d, &setup.grid_lo, &setup.grid_hi).map_or(ti0, |(a, _)| a);
    let i_start = (((tg0.max(setup.near) - setup.near) / setup.dt).floor().max(0.0)) as usize;
    let i_end = (((ti1.min(far) - setup.near) / setup.dt).ceil() as usize).min(setup.n - 1);
    Some((i_start, i_end))
}

/// Marches one ray; with `GRAD` false the tangents are skipped (left zero) and the gain is the
/// same, bit for bit: the value's arithmetic does not depend on them.
fn march<const GRAD: bool>(s: &Sampler, setup: &RaySetup, o: &Vector3<f64>, d: &Vector3<f64>) -> RayResult {
    let mut out = RayResult { gain: 0.0, a: Vector3::zeros(), b: Vector3::zeros(), samples: 0 };
    let Some((i_start, i_end)) = sample_range(setup, o, d) else { return out };
    let mut t_trans = 1.0f64;
    let mut dt_a = Vector3::zeros();
    let mut dt_b = Vector3::zeros();
    let mut opacity_memo = Memo::new();
    let mut entropy_memo = Memo::new();
    for i in i_start..=i_end {
        let t = setup.near + setup.dt * i as f64;
        let x = o + d * t;
        let (i0, f) = s.locate(&x);
        if !setup.prune || s.stencil_touches_roi(&i0) {
            let ps = if setup.prune { s.semantic(&i0, &f) } else { s.semantic_checked(&i0, &f) };
            let (h, dh) = entropy_memo.get(ps.value.to_bits(), || entropy_bits(ps.value));
            if h != 0.0 || dh != 0.0 {
                out.gain += t_trans * h;
                if GRAD {
                    // d(T·H) = dT·H + T·H'·∇p_s·(E + tD)
                    let g = ps.grad * (t_trans * dh);
                    out.a += dt_a * h + g;
                    out.b += dt_b * h + g * t;
                }
            }
        }
        let (po, uniform) = s.occupancy(&i0, &f);
        let (alpha, dalpha) = match uniform {
            // Identical corners: p_o is the table value and ∇p_o = 0, so only α is needed.
            Some(raw) => opacity_memo.get(raw as u16 as u64, || setup.opacity.eval(po.value)),
            None => setup.opacity.eval(po.value),
        };
        if GRAD {
            // dT' = dT·(1 − α) − T·α'·∇p_o·(E + tD)
            dt_a *= 1.0 - alpha;
            dt_b *= 1.0 - alpha;
            if uniform.is_none() {
                let g = po.grad * (t_trans * dalpha);
                dt_a -= g;
                dt_b -= g * t;
            }
        }
        t_trans *= 1.0 - alpha;
        out.samples += 1;
        if setup.prune && t_trans < setup.cutoff {
            break;
        }
    }
    out
}

/// One utility evaluation: what to evaluate and what to compute besides the value.
///
/// `UtilityRequest::new(&grid, &camera, &view, &config)` asks for I_s and its gradient; drop the
/// gradient with [`value_only`](Self::value_only) (the same value bit for bit, at a fraction of
/// the cost), add the per-ray gain image with [`with_gain_image`](Self::with_gain_image), pick a
/// ray marcher with [`with_backend`](Self::with_backend) (default: [`Backend::detect`]).
#[derive(Clone, Copy)]
pub struct UtilityRequest<'a> {
    /// The map.
    pub grid: &'a VoxelGrid,
    /// The camera.
    pub intrinsics: &'a CameraIntrinsics,
    /// The viewpoint ξ = (p_c, p_t).
    pub viewpoint: &'a Viewpoint,
    /// Sampling, opacity and objective.
    pub config: &'a UtilityConfig,
    /// Also compute ∂I_s/∂ξ (else the gradient is zeros).
    pub gradient: bool,
    /// Also return the per-ray gain image.
    pub gain_image: bool,
    /// The ray marcher.
    pub backend: Backend,
}

impl<'a> UtilityRequest<'a> {
    /// The utility of `viewpoint` and its gradient, with this CPU's fastest ray marcher.
    pub fn new(
        grid: &'a VoxelGrid,
        intrinsics: &'a CameraIntrinsics,
        viewpoint: &'a Viewpoint,
        config: &'a UtilityConfig,
    ) -> Self {
        Self { grid, intrinsics, viewpoint, config, gradient: true, gain_image: false, backend: Backend::detect() }
    }

    /// Without the gradient: all a planner ranking candidates, or a per-view record, needs.
    pub fn value_only(self) -> Self {
        Self { gradient: false, ..self }
    }

    /// Also the per-ray gain image.
    pub fn with_gain_image(self) -> Self {
        Self { gain_image: true, ..self }
    }

    /// With a chosen ray marcher, for comparing them (an error if this CPU cannot run it).
    pub fn with_backend(self, backend: Backend) -> Self {
        Self { backend, ..self }
    }

    /// Evaluates the request ([`evaluate_utility`]).
    pub fn evaluate(&self) -> Result<UtilityEvaluation, CoreError> {
        evaluate_utility(self)
    }
}

/// The result of a [`UtilityRequest`].
#[derive(Clone, Debug, PartialEq)]
pub struct UtilityEvaluation {
    /// Value, gain and (when asked for) gradient.
    pub utility: Utility,
    /// The per-ray gain image, when asked for.
    pub gain_image: Option<GainImage>,
}

/// Evaluates the utility of a viewpoint as `request` asks: the one entry point.
pub fn evaluate_utility(request: &UtilityRequest) -> Result<UtilityEvaluation, CoreError> {
    let r = request;
    evaluate(r.grid, r.intrinsics, r.viewpoint, r.config, r.gain_image, r.gradient, r.backend)
        .map(|(utility, gain_image)| UtilityEvaluation { utility, gain_image })
}

fn evaluate(
    grid: &VoxelGrid,
    intrinsics: &CameraIntrinsics,
    viewpoint: &Viewpoint,
    config: &UtilityConfig,
    want_image: bool,
    want_gradient: bool,
    backend: Backend,
) -> Result<(Utility, Option<GainImage>), CoreError> {
    config.validate()?;
    viewpoint.validate()?;
    let spec = grid.spec();
    let res = spec.resolution_m;
    let rb = grid.roi_box();
    let corner = |i: usize, k: usize| spec.min_m[k] + i as f64 * res;
    let setup = RaySetup {
        near: config.near_m,
        dt: (config.far_m - config.near_m) / (config.samples_per_ray - 1) as f64,
        n: config.samples_per_ray,
        opacity: OpacityFn::new(config.opacity),
        prune: config.prune,
        cutoff: config.transmittance_cutoff,
        grid_lo: spec.min_m - Vector3::repeat(0.5 * res + 1e-9),
        grid_hi: spec.max_m() + Vector3::repeat(0.5 * res + 1e-9),
        info_lo: Vector3::from_fn(|k, _| corner(rb.lo[k], k) - 0.5 * res - 1e-9),
        info_hi: Vector3::from_fn(|k, _| corner(rb.hi[k], k) + 0.5 * res + 1e-9),
    };
    let sampler = Sampler::new(grid);
    if !backend.is_available() {
        return Err(CoreError::InvalidInput(format!("this CPU cannot run the {} ray marcher", backend.name())));
    }
    // Several rays per instruction where the CPU allows; the dense reference stays scalar.
    let backend = if config.prune { backend } else { Backend::Scalar };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = backend; // only the scalar marcher exists there
    let (rot, jac) = viewpoint.rotation_with_jacobian();
    let origin = viewpoint.camera_m;
    let s = config.stride;
    let cols = intrinsics.width.div_ceil(s);
    let rows = intrinsics.height.div_ceil(s);
    let offset = (s - 1) as f64 / 2.0;
    // Rays outside the image rectangle that bounds the projection of the ROI's stencil box
    // cannot enter it (the box is convex), so with pruning only that rectangle is marched.
    let (row_range, col_range) = if config.prune {
        match intrinsics.project_box(&rot.transpose(), &origin, &setup.info_lo, &setup.info_hi, 1e-6) {
            Some((u0, u1, v0, v1)) => {
                let (u0, u1, v0, v1) = (u0 - 1.0, u1 + 1.0, v0 - 1.0, v1 + 1.0);
                let to_idx = |x: f64, n: u32| ((x - offset) / s as f64).clamp(0.0, n as f64);
                (
                    to_idx(v0, rows).floor() as u32..to_idx(v1, rows).ceil().min(rows as f64) as u32 + 1,
                    to_idx(u0, cols).floor() as u32..to_idx(u1, cols).ceil().min(cols as f64) as u32 + 1,
                )
            }
            None => (0..rows, 0..cols),
        }
    } else {
        (0..rows, 0..cols)
    };
    let row_range = row_range.start..row_range.end.min(rows);
    let col_range = col_range.start..col_range.end.min(cols);

    struct Row {
        gain: f64,
        /// Σ over rays of b·dcᵀ: each ray's tangent b reaches ξ through ∂d/∂ξ_k = ∂R/∂ξ_k·dc,
        /// and bᵀ·∂R/∂ξ_k·dc = ⟨∂R/∂ξ_k, b·dcᵀ⟩, so one outer product per ray replaces six
        /// matrix–vector products.
        b_dc: Matrix3<f64>,
        /// Σ over rays of a (the direct ∂/∂p_c part).
        a: Vector3<f64>,
        marched: usize,
        samples: u64,
        image: Vec<f32>,
    }
    let per_row: Vec<Row> = (0..rows)
        .into_par_iter()
        .map(|r| {
            let mut row = Row {
                gain: 0.0,
                b_dc: Matrix3::zeros(),
                a: Vector3::zeros(),
                marched: 0,
                samples: 0,
                image: Vec::new(),
            };
            if want_image {
                row.image.resize(cols as usize, 0.0);
            }
            if !row_range.contains(&r) {
                return row;
            }
            let v = (r * s) as f64 + offset;
            let camera_ray = |c: u32| {
                let u = (c * s) as f64 + offset;
                intrinsics
                    .pixel_ray(u.min(intrinsics.width as f64 - 1.0), v.min(intrinsics.height as f64 - 1.0))
                    .normalize()
            };
            // Rays are added in column order on either path, so the sum does not depend on it.
            let add = |row: &mut Row, c: u32, dc: &Vector3<f64>, ray: &RayResult| {
                if ray.samples > 0 {
                    row.marched += 1;
                    row.samples += ray.samples as u64;
                }
                if ray.gain != 0.0 || ray.a != Vector3::zeros() || ray.b != Vector3::zeros() {
                    row.gain += ray.gain;
                    row.b_dc += ray.b * dc.transpose();
                    row.a += ray.a;
                }
                if want_image {
                    row.image[c as usize] = ray.gain as f32;
                }
            };
            #[cfg(target_arch = "x86_64")]
            if backend != Backend::Scalar {
                let args = simd::MarchArgs { sampler: &sampler, setup: &setup, origin };
                let n = backend.lanes() as u32;
                let (mut dc, mut d) = ([Vector3::zeros(); 8], [Vector3::zeros(); 8]);
                let mut rays: [RayResult; 8] = std::array::from_fn(|_| RayResult::default());
                let mut c = col_range.start;
                while c < col_range.end {
                    let lanes = (col_range.end - c).min(n) as usize;
                    for l in 0..lanes {
                        dc[l] = camera_ray(c + l as u32);
                        d[l] = rot * dc[l];
                    }
                    // SAFETY: the backend was checked to be available on this CPU above.
                    unsafe {
                        match (backend, want_gradient) {
                            (Backend::Avx512, true) => simd::avx512::march::<true>(&args, &d[..lanes], &mut rays),
                            (Backend::Avx512, false) => simd::avx512::march::<false>(&args, &d[..lanes], &mut rays),
                            (_, true) => simd::avx2::march::<true>(&args, &d[..lanes], &mut rays),
                            (_, false) => simd::avx2::march::<false>(&args, &d[..lanes], &mut rays),
                        }
                    }
                    for l in 0..lanes {
                        add(&mut row, c + l as u32, &dc[l], &rays[l]);
                    }
                    c += n;
                }
                return row;
            }
            for c in col_range.clone() {
                let dc = camera_ray(c);
                let d = rot * dc;
                let ray = if want_gradient {
                    march::<true>(&sampler, &setup, &origin, &d)
                } else {
                    march::<false>(&sampler, &setup, &origin, &d)
                };
                add(&mut row, c, &dc, &ray);
            }
            row
        })
        .collect();

    let scale = (s as f64) * (s as f64);
    let mut gain = 0.0;
    let mut grad = [0.0; 6];
    let mut marched = 0;
    let mut samples = 0;
    for row in &per_row {
        gain += row.gain;
        for (k, g) in grad.iter_mut().enumerate() {
            *g += jac.d_rotation[k].component_mul(&row.b_dc).sum() + if k < 3 { row.a[k] } else { 0.0 };
        }
        marched += row.marched;
        samples += row.samples;
    }
    let rays = (rows * cols) as usize;
    let gain_bits = gain * scale;
    let grad_sum = grad.map(|g| g * scale);
    let (value, gradient) = match config.objective {
        Objective::Sum => (gain_bits, grad_sum),
        Objective::Mean => (gain / rays as f64, grad.map(|x| x / rays as f64)),
        Objective::LogMean => {
            let g = gain.max(1e-300);
            ((g / rays as f64).ln(), grad.map(|x| x / g))
        }
    };
    let image = want_image.then(|| GainImage {
        width: cols,
        height: rows,
        gain_bits: per_row.into_iter().flat_map(|r| r.image).collect(),
    });
    let roi_rays =
        (row_range.end.saturating_sub(row_range.start) * col_range.end.saturating_sub(col_range.start)) as usize;
    Ok((Utility { value, gain_bits, gradient, rays, rays_marched: marched, roi_rays, samples }, image))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::DepthImage;
    use crate::fusion::fuse_depth;
    use crate::grid::{FusionParams, GridSpec, Roi};

    /// A small grid with a partially observed ROI and clutter in front of it.
    fn scene() -> (VoxelGrid, CameraIntrinsics, Viewpoint) {
        let spec = GridSpec::centred(Vector3::zeros(), Vector3::new(0.12, 0.12, 0.12), 0.002).unwrap();
        let roi = Roi { centre_m: Vector3::zeros(), edge_m: 0.06 };
        let mut grid = VoxelGrid::new(spec, roi, FusionParams::default()).unwrap();
        let k = CameraIntrinsics::realsense_l515().downscaled(12);
        // Observe from the side: a wall of depth that leaves part of the ROI unknown.
        let side = Viewpoint::new(Vector3::new(0.0, -0.3, 0.02), Vector3::new(0.0, 0.0, 0.0));
        let mut depth = DepthImage::new(k.width, k.height);
        for v in 0..k.height {
            for u in 0..k.width {
                depth.depth_m[(v * k.width + u) as usize] =
                    if u < k.width / 2 { 0.29 + 0.0003 * v as f32 } else { 0.0 };
            }
        }
        fuse_depth(&mut grid, &k, &side.pose(), &depth, None).unwrap();
        (grid, k, Viewpoint::new(Vector3::new(-0.31, 0.05, 0.03), Vector3::new(0.004, -0.003, 0.002)))
    }

    fn dense(c: &UtilityConfig) -> UtilityConfig {
        UtilityConfig { prune: false, ..*c }
    }

    #[test]
    fn gradient_matches_central_finite_differences() {
        let (grid, k, vp) = scene();
        for opacity in [Opacity::Raw, Opacity::Sigmoid { steepness: 20.0 }] {
            let cfg = UtilityConfig { opacity, transmittance_cutoff: 0.0, ..Default::default() };
            let u = UtilityRequest::new(&grid, &k, &vp, &cfg).evaluate().map(|e| e.utility).unwrap();
            assert!(u.value > 0.0);
            // Trilinear interpolation has kinks at voxel faces; a step far below the voxel size
            // (2 mm) keeps almost every sample on one side of them, and f64 keeps rounding small.
            let h = 1e-8;
            let fd: Vec<f64> = (0..6)
                .map(|c| {
                    let mut a = vp.to_array();
                    a[c] += h;
                    let up = UtilityRequest::new(&grid, &k, &Viewpoint::from_array(a), &cfg)
                        .evaluate()
                        .map(|e| e.utility)
                        .unwrap()
                        .value;
                    a[c] -= 2.0 * h;
                    let um = UtilityRequest::new(&grid, &k, &Viewpoint::from_array(a), &cfg)
                        .evaluate()
                        .map(|e| e.utility)
                        .unwrap()
                        .value;
                    (up - um) / (2.0 * h)
                })
                .collect();
            let norm = fd.iter().map(|x| x * x).sum::<f64>().sqrt();
            let err = (0..6).map(|c| (fd[c] - u.gradient[c]).powi(2)).sum::<f64>().sqrt();
            assert!(err / norm < 1e-3, "{opacity:?}: analytic {:?} vs FD {fd:?}", u.gradient);
        }
    }

    #[test]
    fn pruned_matches_dense() {
        let (grid, k, vp) = scene();
        let cfg = UtilityConfig::default();
        let p = UtilityRequest::new(&grid, &k, &vp, &cfg).evaluate().map(|e| e.utility).unwrap();
        let d = UtilityRequest::new(&grid, &k, &vp, &dense(&cfg)).evaluate().map(|e| e.utility).unwrap();
        assert!(((p.value - d.value) / d.value).abs() < 1e-3, "{} vs {}", p.value, d.value);
        let dot: f64 = (0..6).map(|c| p.gradient[c] * d.gradient[c]).sum();
        assert!(dot / (p.gradient_norm() * d.gradient_norm()) > 0.999);
        assert!(p.samples * 4 < d.samples, "pruning should skip most samples: {} vs {}", p.samples, d.samples);
    }

    #[test]
    fn value_only_evaluation_is_bit_identical_and_carries_no_gradient() {
        let (grid, k, vp) = scene();
        for objective in [Objective::Sum, Objective::Mean, Objective::LogMean] {
            let cfg = UtilityConfig { objective, ..Default::default() };
            let full = UtilityRequest::new(&grid, &k, &vp, &cfg).evaluate().map(|e| e.utility).unwrap();
            let (value, image) = UtilityRequest::new(&grid, &k, &vp, &cfg)
                .value_only()
                .with_gain_image()
                .evaluate()
                .map(|e| (e.utility, e.gain_image.expect("requested")))
                .unwrap();
            assert!(full.gradient_norm() > 0.0);
            assert_eq!(value.value.to_bits(), full.value.to_bits(), "{objective:?}");
            assert_eq!(value.gain_bits.to_bits(), full.gain_bits.to_bits());
            assert_eq!(value.gradient, [0.0; 6]);
            assert_eq!((value.rays_marched, value.samples), (full.rays_marched, full.samples));
            let (_, full_image) = UtilityRequest::new(&grid, &k, &vp, &cfg)
                .with_gain_image()
                .evaluate()
                .map(|e| (e.utility, e.gain_image.expect("requested")))
                .unwrap();
            assert_eq!(image, full_image);
            assert_eq!(
                UtilityRequest::new(&grid, &k, &vp, &cfg).value_only().evaluate().map(|e| e.utility).unwrap(),
                value
            );
        }
    }

    #[test]
    fn simd_marchers_match_the_scalar_one_and_each_other() {
        let (grid, k, vp) = scene();
        let views = [vp, Viewpoint::new(Vector3::new(0.05, -0.3, 0.1), Vector3::new(0.01, 0.0, -0.01))];
        for view in views {
            for opacity in [Opacity::Raw, Opacity::Sigmoid { steepness: 20.0 }] {
                let cfg = UtilityConfig { opacity, ..Default::default() };
                let (scalar, scalar_img) = evaluate(&grid, &k, &view, &cfg, true, true, Backend::Scalar).unwrap();
                assert!(scalar.value > 0.0);
                let mut simd_runs = Vec::new();
                for backend in [Backend::Avx2, Backend::Avx512] {
                    if !backend.is_available() {
                        eprintln!("no {} on this CPU: not compared", backend.name());
                        continue;
                    }
                    let (simd, simd_img) = evaluate(&grid, &k, &view, &cfg, true, true, backend).unwrap();
                    assert!(
                        ((simd.value - scalar.value) / scalar.value).abs() < 1e-9,
                        "{}: {} vs {}",
                        backend.name(),
                        simd.value,
                        scalar.value
                    );
                    let norm = scalar.gradient_norm();
                    for c in 0..6 {
                        assert!(
                            (simd.gradient[c] - scalar.gradient[c]).abs() < 1e-9 * norm,
                            "{}: {:?} vs {:?}",
                            backend.name(),
                            simd.gradient,
                            scalar.gradient
                        );
                    }
                    assert_eq!(
                        (simd.samples, simd.rays_marched, simd.roi_rays),
                        (scalar.samples, scalar.rays_marched, scalar.roi_rays)
                    );
                    let (a, b) = (simd_img.unwrap(), scalar_img.as_ref().unwrap());
                    assert_eq!((a.width, a.height), (b.width, b.height));
                    for (x, y) in a.gain_bits.iter().zip(&b.gain_bits) {
                        assert!((x - y).abs() <= 1e-6 * y.abs().max(1e-3), "{x} vs {y}");
                    }
                    simd_runs.push((simd, a));
                }
                // Same operations per lane: four and eight lanes give the same bits.
                if let [(u4, i4), (u8, i8)] = &simd_runs[..] {
                    assert_eq!(u4.value.to_bits(), u8.value.to_bits());
                    assert_eq!(u4.gradient.map(f64::to_bits), u8.gradient.map(f64::to_bits));
                    assert_eq!(i4.gain_bits, i8.gain_bits);
                }
            }
        }
    }

    #[test]
    fn log_mean_objective_is_log_of_mean_gain() {
        let (grid, k, vp) = scene();
        let sum = UtilityRequest::new(&grid, &k, &vp, &UtilityConfig::default()).evaluate().map(|e| e.utility).unwrap();
        let cfg = UtilityConfig { objective: Objective::LogMean, ..Default::default() };
        let lm = UtilityRequest::new(&grid, &k, &vp, &cfg).evaluate().map(|e| e.utility).unwrap();
        assert!((lm.value - (sum.gain_bits / sum.rays as f64).ln()).abs() < 1e-9);
        for c in 0..6 {
            assert!((lm.gradient[c] - sum.gradient[c] / sum.gain_bits).abs() < 1e-9);
        }
    }

    #[test]
    fn gain_image_sums_to_the_utility() {
        let (grid, k, vp) = scene();
        let (u, img) = UtilityRequest::new(&grid, &k, &vp, &UtilityConfig::default())
            .with_gain_image()
            .evaluate()
            .map(|e| (e.utility, e.gain_image.expect("requested")))
            .unwrap();
        assert_eq!(img.gain_bits.len(), (img.width * img.height) as usize);
        let s: f64 = img.gain_bits.iter().map(|g| *g as f64).sum();
        assert!((s - u.gain_bits).abs() / u.gain_bits < 1e-5);
    }

    #[test]
    fn looking_away_from_the_roi_gains_nothing() {
        let (grid, k, _) = scene();
        let away = Viewpoint::new(Vector3::new(-0.31, 0.0, 0.0), Vector3::new(-0.5, 0.0, 0.0));
        let u = UtilityRequest::new(&grid, &k, &away, &UtilityConfig::default()).evaluate().map(|e| e.utility).unwrap();
        assert_eq!(u.gain_bits, 0.0);
        assert_eq!(u.rays_marched, 0);
    }
}
