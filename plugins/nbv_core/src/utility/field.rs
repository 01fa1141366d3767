//! The fields a ray samples: trilinear occupancy and semantic probability with their spatial
//! gradients, the opacity α(p_o) and the binary entropy H(p_s).

use nalgebra::Vector3;

use super::config::Opacity;
use crate::geometry::floor_i64;
use crate::grid::VoxelGrid;

/// The entropy's derivative log2(q/p) is taken at p clamped this far from 0 and 1.
pub(super) const ENTROPY_EPS: f64 = 1e-12;

/// Binary Shannon entropy in bits and its derivative.
#[inline]
pub(super) fn entropy_bits(p: f64) -> (f64, f64) {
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
pub(super) enum OpacityFn {
    Raw,
    Sigmoid { k: f64, s0: f64, inv_span: f64 },
}

impl OpacityFn {
    pub(super) fn new(o: Opacity) -> Self {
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
    pub(super) fn eval(self, p: f64) -> (f64, f64) {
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
pub(super) struct Sampler<'a> {
    pub(super) occ: &'a [i16],
    pub(super) lut: &'a [f64],
    pub(super) info: &'a InfoField<'a>,
    pub(super) dims: [i64; 3],
    pub(super) min: Vector3<f64>,
    pub(super) inv_res: f64,
    pub(super) roi_lo: [i64; 3],
    pub(super) roi_hi: [i64; 3],
    pub(super) sem: &'a [f64],
    pub(super) sem_dims: [usize; 3],
    pub(super) sem_lo: [i64; 3],
}

/// A trilinearly interpolated value and its spatial gradient (per metre).
#[derive(Clone, Copy)]
pub(super) struct Interp {
    pub(super) value: f64,
    pub(super) grad: Vector3<f64>,
}

#[inline]
pub(super) fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

#[inline]
pub(super) fn trilinear(c: &[f64; 8], f: &[f64; 3], inv_res: f64) -> Interp {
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

/// The semantic probability the utility reads: the grid's ROI box or, with a prior margin, the
/// box grown by that many voxels on every side (the authors' released code puts the p_s = 0.5
/// prior on a box of ±25 voxels around the target). Outside the ROI the map only ever measures
/// background, so a margin voxel carries the prior's full bit (p_s = 0.5) until it is
/// observed and none after (p_s = 1). With no margin the grid's own array is read.
pub(super) struct InfoField<'a> {
    /// p_s over the box with a one-voxel border of 1.0 (certain background), x fastest.
    pub(super) padded: std::borrow::Cow<'a, [f64]>,
    /// Dimensions of `padded`.
    pub(super) dims: [usize; 3],
    /// Grid index of `padded`'s first element (the box's lower corner − 1).
    pub(super) padded_lo: [i64; 3],
    /// The box (voxels that may carry entropy): inclusive lower, exclusive upper index.
    pub(super) lo: [i64; 3],
    pub(super) hi: [i64; 3],
}

impl<'a> InfoField<'a> {
    /// The ROI box grown by `margin` voxels (clipped to the grid).
    pub(super) fn new(grid: &'a VoxelGrid, margin: usize) -> Self {
        let b = grid.roi_box();
        if margin == 0 {
            let (sem, dims, padded_lo) = grid.padded_semantic();
            return Self {
                padded: std::borrow::Cow::Borrowed(sem),
                dims,
                padded_lo,
                lo: b.lo.map(|v| v as i64),
                hi: b.hi.map(|v| v as i64),
            };
        }
        let n = grid.spec().dims;
        let lo: [usize; 3] = std::array::from_fn(|k| b.lo[k].saturating_sub(margin));
        let hi: [usize; 3] = std::array::from_fn(|k| (b.hi[k] + margin).min(n[k]));
        let dims: [usize; 3] = std::array::from_fn(|k| hi[k] - lo[k] + 2);
        let mut padded = vec![1.0; dims[0] * dims[1] * dims[2]];
        for z in lo[2]..hi[2] {
            for y in lo[1]..hi[1] {
                for x in lo[0]..hi[0] {
                    let v = [x, y, z];
                    let p = if b.contains(v) {
                        grid.semantic(v).1
                    } else if grid.is_observed(v) {
                        1.0
                    } else {
                        0.5
                    };
                    padded[(x + 1 - lo[0]) + dims[0] * ((y + 1 - lo[1]) + dims[1] * (z + 1 - lo[2]))] = p;
                }
            }
        }
        Self {
            padded: std::borrow::Cow::Owned(padded),
            dims,
            padded_lo: lo.map(|v| v as i64 - 1),
            lo: lo.map(|v| v as i64),
            hi: hi.map(|v| v as i64),
        }
    }

    /// p_s at grid voxel (i, j, k), 1.0 (certain background) outside the box.
    #[inline]
    pub(super) fn prob_at(&self, v: [i64; 3]) -> f64 {
        let l: [i64; 3] = std::array::from_fn(|k| v[k] - self.padded_lo[k]);
        if (0..3).all(|k| l[k] >= 0 && l[k] < self.dims[k] as i64) {
            self.padded[l[0] as usize + self.dims[0] * (l[1] as usize + self.dims[1] * l[2] as usize)]
        } else {
            1.0
        }
    }
}

impl<'a> Sampler<'a> {
    pub(super) fn new(grid: &'a VoxelGrid, info: &'a InfoField<'a>) -> Self {
        let spec = grid.spec();
        Self {
            sem: &info.padded,
            sem_dims: info.dims,
            sem_lo: info.padded_lo,
            info,
            occ: grid.occupancy_raw(),
            lut: grid.occupancy_lut(),
            dims: spec.dims.map(|d| d as i64),
            min: spec.min_m,
            inv_res: 1.0 / spec.resolution_m,
            roi_lo: info.lo,
            roi_hi: info.hi,
        }
    }

    /// Base corner and fractions of a world point (voxel centres at integer coordinates).
    #[inline(always)]
    pub(super) fn locate(&self, x: &Vector3<f64>) -> ([i64; 3], [f64; 3]) {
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
    pub(super) fn occupancy(&self, i0: &[i64; 3], f: &[f64; 3]) -> (Interp, Option<i16>) {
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

    /// True when the stencil at `i0` touches a voxel of the info box (the ROI, or the ROI and
    /// its prior margin; otherwise p_s ≡ 1 and H ≡ 0).
    #[inline]
    pub(super) fn stencil_touches_roi(&self, i0: &[i64; 3]) -> bool {
        (0..3).all(|k| i0[k] + 1 >= self.roi_lo[k] && i0[k] < self.roi_hi[k])
    }

    #[inline(always)]
    pub(super) fn semantic(&self, i0: &[i64; 3], f: &[f64; 3]) -> Interp {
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

    /// The same as [`Sampler::semantic`] with a bounds check per corner (no stencil test): the
    /// dense reference uses it, so the pruned-versus-dense test also checks the fast path.
    pub(super) fn semantic_checked(&self, i0: &[i64; 3], f: &[f64; 3]) -> Interp {
        let mut c = [1.0f64; 8];
        for (n, ci) in c.iter_mut().enumerate() {
            *ci = self.info.prob_at([i0[0] + (n & 1) as i64, i0[1] + (n >> 1 & 1) as i64, i0[2] + (n >> 2) as i64]);
        }
        if c.iter().all(|&v| v == c[0]) {
            return Interp { value: c[0], grad: Vector3::zeros() };
        }
        trilinear(&c, f, self.inv_res)
    }
}

/// Remembers the last (input → output) of an expensive scalar function: along a ray, runs of
/// samples in uniform space (unknown, or observed free) repeat the same input.
pub(super) struct Memo {
    pub(super) input: u64,
    pub(super) output: (f64, f64),
}

impl Memo {
    pub(super) fn new() -> Self {
        Self { input: u64::MAX, output: (0.0, 0.0) }
    }

    #[inline]
    pub(super) fn get(&mut self, input: u64, f: impl FnOnce() -> (f64, f64)) -> (f64, f64) {
        if input != self.input {
            self.input = input;
            self.output = f();
        }
        self.output
    }
}
