//! The ray march of [`super::march`] for four neighbouring rays at once, with AVX2.
//!
//! Same equations, same samples and the same order of operations per ray, with two
//! differences that change results only in the last bits: `exp` and `log2` are evaluated by the
//! polynomials below (within 1e-15 of libm), and the entropy's derivative uses the clamped
//! probability throughout. The scalar path's shortcuts become per-lane memos: a lane whose
//! stencil is uniform with the raw value it saw last reuses its α, and one that repeats its
//! last p_s reuses its entropy (both exact: the skipped work would give the same bits). The
//! scalar marcher stays the reference (the dense evaluation and machines without AVX2 use it);
//! a test compares the two.

use std::arch::x86_64::*;

use nalgebra::Vector3;

use super::{sample_range, OpacityFn, RayResult, RaySetup, Sampler, ENTROPY_EPS};

/// True when this CPU can run [`march4`].
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx2")
}

/// ln 2 split for Cody–Waite reduction: the high part has trailing zero bits, so n·LN2_HI is
/// exact for the |n| ≤ 1010 used here (fdlibm's constants).
const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000);
const LN2_LO: f64 = f64::from_bits(0x3DEA_39EF_3579_3C76);

/// e^x for |x| ≤ 700 (Cody–Waite reduction to |r| ≤ ln2/2, then a degree-12 Taylor polynomial,
/// whose truncation error there is below 3e-16 relative).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn exp_pd(x: __m256d) -> __m256d {
    let x = _mm256_min_pd(_mm256_max_pd(x, _mm256_set1_pd(-700.0)), _mm256_set1_pd(700.0));
    let n = _mm256_round_pd::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_pd(
        x,
        _mm256_set1_pd(std::f64::consts::LOG2_E),
    ));
    let r = _mm256_sub_pd(
        _mm256_sub_pd(x, _mm256_mul_pd(n, _mm256_set1_pd(LN2_HI))),
        _mm256_mul_pd(n, _mm256_set1_pd(LN2_LO)),
    );
    // Horner from 1/12! down to 1.
    const INV_FACT: [f64; 13] = [
        1.0,
        1.0,
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
        1.0 / 40320.0,
        1.0 / 362880.0,
        1.0 / 3628800.0,
        1.0 / 39916800.0,
        1.0 / 479001600.0,
    ];
    let mut p = _mm256_set1_pd(INV_FACT[12]);
    for k in (0..12).rev() {
        p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(INV_FACT[k]));
    }
    // 2^n through the exponent bits (n within ±1010 here).
    let ni = _mm256_cvtepi32_epi64(_mm256_cvtpd_epi32(n));
    let bits = _mm256_slli_epi64::<52>(_mm256_add_epi64(ni, _mm256_set1_epi64x(1023)));
    _mm256_mul_pd(p, _mm256_castsi256_pd(bits))
}

/// log2(x) for normal positive x (ln m = 2·atanh((m − 1)/(m + 1)) with m ∈ [√½, √2), the odd
/// series to s²¹, below 1e-16 relative there).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn log2_pd(x: __m256d) -> __m256d {
    let bits = _mm256_castpd_si256(x);
    let exp = _mm256_sub_epi64(_mm256_srli_epi64::<52>(bits), _mm256_set1_epi64x(1023));
    let mant_bits = _mm256_or_si256(
        _mm256_and_si256(bits, _mm256_set1_epi64x(0x000F_FFFF_FFFF_FFFF)),
        _mm256_set1_epi64x(0x3FF0_0000_0000_0000),
    );
    let mut m = _mm256_castsi256_pd(mant_bits);
    // m ∈ [1, 2): move the upper part to [√½, 1) so |s| stays small.
    let big = _mm256_cmp_pd::<_CMP_GT_OQ>(m, _mm256_set1_pd(std::f64::consts::SQRT_2));
    m = _mm256_blendv_pd(m, _mm256_mul_pd(m, _mm256_set1_pd(0.5)), big);
    // Exponent as f64 (it fits in 32 bits), plus one where m was halved.
    let mut e = _mm256_cvtepi32_pd(low_halves(exp));
    e = _mm256_add_pd(e, _mm256_and_pd(big, _mm256_set1_pd(1.0)));
    let s = _mm256_div_pd(_mm256_sub_pd(m, _mm256_set1_pd(1.0)), _mm256_add_pd(m, _mm256_set1_pd(1.0)));
    let s2 = _mm256_mul_pd(s, s);
    let mut p = _mm256_set1_pd(1.0 / 21.0);
    for k in (0..10).rev() {
        p = _mm256_add_pd(_mm256_mul_pd(p, s2), _mm256_set1_pd(1.0 / (2 * k + 1) as f64));
    }
    let ln_m = _mm256_mul_pd(_mm256_mul_pd(p, s), _mm256_set1_pd(2.0));
    _mm256_add_pd(e, _mm256_mul_pd(ln_m, _mm256_set1_pd(std::f64::consts::LOG2_E)))
}

/// Three lanes-of-four vectors.
#[derive(Clone, Copy)]
struct V3 {
    x: __m256d,
    y: __m256d,
    z: __m256d,
}

impl V3 {
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn zero() -> Self {
        Self { x: _mm256_setzero_pd(), y: _mm256_setzero_pd(), z: _mm256_setzero_pd() }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn scale(self, s: __m256d) -> Self {
        Self { x: _mm256_mul_pd(self.x, s), y: _mm256_mul_pd(self.y, s), z: _mm256_mul_pd(self.z, s) }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn add(self, o: Self) -> Self {
        Self { x: _mm256_add_pd(self.x, o.x), y: _mm256_add_pd(self.y, o.y), z: _mm256_add_pd(self.z, o.z) }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn sub(self, o: Self) -> Self {
        Self { x: _mm256_sub_pd(self.x, o.x), y: _mm256_sub_pd(self.y, o.y), z: _mm256_sub_pd(self.z, o.z) }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn select(mask: __m256d, yes: Self, no: Self) -> Self {
        Self {
            x: _mm256_blendv_pd(no.x, yes.x, mask),
            y: _mm256_blendv_pd(no.y, yes.y, mask),
            z: _mm256_blendv_pd(no.z, yes.z, mask),
        }
    }

    #[target_feature(enable = "avx2")]
    unsafe fn lane(&self, l: usize) -> Vector3<f64> {
        let (mut a, mut b, mut c) = ([0.0; 4], [0.0; 4], [0.0; 4]);
        _mm256_storeu_pd(a.as_mut_ptr(), self.x);
        _mm256_storeu_pd(b.as_mut_ptr(), self.y);
        _mm256_storeu_pd(c.as_mut_ptr(), self.z);
        Vector3::new(a[l], b[l], c[l])
    }
}

#[inline]
#[target_feature(enable = "avx2")]
unsafe fn lerp(a: __m256d, b: __m256d, t: __m256d) -> __m256d {
    _mm256_add_pd(a, _mm256_mul_pd(_mm256_sub_pd(b, a), t))
}

/// Trilinear value and spatial gradient (per metre) from eight corners (index dx + 2dy + 4dz):
/// the lane-wise twin of [`super::trilinear`], operation for operation.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn trilinear(c: &[__m256d; 8], f: &[__m256d; 3], inv_res: __m256d) -> (__m256d, V3) {
    let (fx, fy, fz) = (f[0], f[1], f[2]);
    let c00 = lerp(c[0], c[1], fx);
    let c10 = lerp(c[2], c[3], fx);
    let c01 = lerp(c[4], c[5], fx);
    let c11 = lerp(c[6], c[7], fx);
    let c0 = lerp(c00, c10, fy);
    let c1 = lerp(c01, c11, fy);
    let dz = _mm256_sub_pd(c1, c0);
    let dy = lerp(_mm256_sub_pd(c10, c00), _mm256_sub_pd(c11, c01), fz);
    let dx = lerp(
        lerp(_mm256_sub_pd(c[1], c[0]), _mm256_sub_pd(c[3], c[2]), fy),
        lerp(_mm256_sub_pd(c[5], c[4]), _mm256_sub_pd(c[7], c[6]), fy),
        fz,
    );
    (lerp(c0, c1, fz), V3 { x: dx, y: dy, z: dz }.scale(inv_res))
}

/// Continuous grid coordinate (x − min)/res − ½ of o + d·t, as `Sampler::locate` computes it.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn grid_coord(o: __m256d, d: __m256d, t: __m256d, min: __m256d, inv_res: __m256d) -> __m256d {
    _mm256_sub_pd(
        _mm256_mul_pd(_mm256_sub_pd(_mm256_add_pd(o, _mm256_mul_pd(d, t)), min), inv_res),
        _mm256_set1_pd(0.5),
    )
}

/// The low 32 bits of each 64-bit lane (a 64-bit lane mask becomes a 32-bit one).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn low_halves(v: __m256i) -> __m128i {
    _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(v, _mm256_setr_epi32(0, 2, 4, 6, 0, 0, 0, 0)))
}

/// Opacity α(p_o) and dα/dp_o, as `OpacityFn::eval`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn opacity(po: __m256d, raw: bool, k: f64, s0: f64, inv_span: f64) -> (__m256d, __m256d) {
    let (zero, one) = (_mm256_setzero_pd(), _mm256_set1_pd(1.0));
    if raw {
        return (_mm256_min_pd(_mm256_max_pd(po, zero), one), one);
    }
    let kv = _mm256_set1_pd(k);
    let e = exp_pd(_mm256_mul_pd(_mm256_sub_pd(zero, kv), _mm256_sub_pd(po, _mm256_set1_pd(0.5))));
    let sg = _mm256_div_pd(one, _mm256_add_pd(one, e));
    let a = _mm256_mul_pd(_mm256_sub_pd(sg, _mm256_set1_pd(s0)), _mm256_set1_pd(inv_span));
    let da = _mm256_mul_pd(_mm256_mul_pd(_mm256_mul_pd(kv, sg), _mm256_sub_pd(one, sg)), _mm256_set1_pd(inv_span));
    (_mm256_min_pd(_mm256_max_pd(a, zero), one), da)
}

/// Lane mask (all bits set) of a 64-bit integer comparison result.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn mask_pd(m: __m256i) -> __m256d {
    _mm256_castsi256_pd(m)
}

/// Marches rays `d[0..4]` from `o`; lanes `l ≥ lanes` are padding. Per-ray results as
/// [`super::march`] gives them (up to the last bits, see the module docs).
#[target_feature(enable = "avx2")]
pub(super) unsafe fn march4<const GRAD: bool>(
    s: &Sampler,
    setup: &RaySetup,
    o: &Vector3<f64>,
    d: &[Vector3<f64>; 4],
    lanes: usize,
) -> [RayResult; 4] {
    let mut out: [RayResult; 4] =
        std::array::from_fn(|_| RayResult { gain: 0.0, a: Vector3::zeros(), b: Vector3::zeros(), samples: 0 });
    let mut start = [i64::MAX; 4];
    let mut end = [-1i64; 4];
    for l in 0..lanes {
        if let Some((a, b)) = sample_range(setup, o, &d[l]) {
            start[l] = a as i64;
            end[l] = b as i64;
        }
    }
    let first = *start.iter().min().unwrap();
    let last = *end.iter().max().unwrap();
    if first > last {
        return out;
    }
    let startv = _mm256_loadu_si256(start.as_ptr() as *const __m256i);
    let endv = _mm256_loadu_si256(end.as_ptr() as *const __m256i);
    let dx = _mm256_setr_pd(d[0].x, d[1].x, d[2].x, d[3].x);
    let dy = _mm256_setr_pd(d[0].y, d[1].y, d[2].y, d[3].y);
    let dz = _mm256_setr_pd(d[0].z, d[1].z, d[2].z, d[3].z);
    let (ox, oy, oz) = (_mm256_set1_pd(o.x), _mm256_set1_pd(o.y), _mm256_set1_pd(o.z));
    let (mx, my, mz) = (_mm256_set1_pd(s.min.x), _mm256_set1_pd(s.min.y), _mm256_set1_pd(s.min.z));
    let inv_res = _mm256_set1_pd(s.inv_res);
    let half = _mm256_set1_pd(0.5);
    let one = _mm256_set1_pd(1.0);
    let zero = _mm256_setzero_pd();
    let [nx, ny, nz] = s.dims;
    let (sy, sz) = (nx, nx * ny);
    let dims_m1 = [_mm256_set1_epi64x(nx - 1), _mm256_set1_epi64x(ny - 1), _mm256_set1_epi64x(nz - 1)];
    let roi_lo =
        [_mm256_set1_epi64x(s.roi_lo[0] - 1), _mm256_set1_epi64x(s.roi_lo[1] - 1), _mm256_set1_epi64x(s.roi_lo[2] - 1)];
    let roi_hi = [_mm256_set1_epi64x(s.roi_hi[0]), _mm256_set1_epi64x(s.roi_hi[1]), _mm256_set1_epi64x(s.roi_hi[2])];
    let sem_lo = [_mm256_set1_epi64x(s.sem_lo[0]), _mm256_set1_epi64x(s.sem_lo[1]), _mm256_set1_epi64x(s.sem_lo[2])];
    let (sem_sy, sem_sz) = (s.sem_dims[0] as i64, (s.sem_dims[0] * s.sem_dims[1]) as i64);
    let sem_offs = [0, 1, sem_sy, sem_sy + 1, sem_sz, sem_sz + 1, sem_sz + sem_sy, sem_sz + sem_sy + 1];
    let cutoff = _mm256_set1_pd(setup.cutoff);
    let lut = s.lut.as_ptr();
    let occ = s.occ.as_ptr() as *const i32;
    let sem = s.sem.as_ptr();
    let (k_sig, s0, inv_span, raw_opacity) = match setup.opacity {
        OpacityFn::Raw => (0.0, 0.0, 1.0, true),
        OpacityFn::Sigmoid { k, s0, inv_span } => (k, s0, inv_span, false),
    };
    let eps = _mm256_set1_pd(ENTROPY_EPS);

    let mut t_trans = one;
    let mut dt_a = V3::zero();
    let mut dt_b = V3::zero();
    let mut gain = zero;
    let mut acc_a = V3::zero();
    let mut acc_b = V3::zero();
    let mut alive = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
    let mut samples = _mm256_setzero_si256();
    // Per lane: the raw value of the last uniform stencil and its α (−1 matches no raw value).
    let mut memo_raw = _mm256_set1_epi64x(-1);
    let mut memo_alpha = zero;
    // Per lane: the last p_s touching the ROI and its entropy and derivative (NaN matches none).
    let mut memo_ps = _mm256_set1_pd(f64::NAN);
    let (mut memo_h, mut memo_dh) = (zero, zero);
    for i in first..=last {
        let iv = _mm256_set1_epi64x(i);
        // Lanes still marching (alive, not past their last sample), and those at this sample.
        let pending = _mm256_andnot_pd(mask_pd(_mm256_cmpgt_epi64(iv, endv)), alive);
        if _mm256_movemask_pd(pending) == 0 {
            break;
        }
        let active = _mm256_andnot_pd(mask_pd(_mm256_cmpgt_epi64(startv, iv)), pending);
        if _mm256_movemask_pd(active) == 0 {
            continue;
        }
        let t = setup.near + setup.dt * i as f64;
        let tv = _mm256_set1_pd(t);
        // x = o + d·t, base corner and fractions exactly as `Sampler::locate`.
        let (gx, gy, gz) = (
            grid_coord(ox, dx, tv, mx, inv_res),
            grid_coord(oy, dy, tv, my, inv_res),
            grid_coord(oz, dz, tv, mz, inv_res),
        );
        let fl = [_mm256_floor_pd(gx), _mm256_floor_pd(gy), _mm256_floor_pd(gz)];
        let f = [_mm256_sub_pd(gx, fl[0]), _mm256_sub_pd(gy, fl[1]), _mm256_sub_pd(gz, fl[2])];
        // Base corners as 64-bit integers (|g| is far below 2^31 for any sensible grid).
        let i0 = [
            _mm256_cvtepi32_epi64(_mm256_cvtpd_epi32(fl[0])),
            _mm256_cvtepi32_epi64(_mm256_cvtpd_epi32(fl[1])),
            _mm256_cvtepi32_epi64(_mm256_cvtpd_epi32(fl[2])),
        ];
        // Stencil fully inside the grid: 0 ≤ i0 and i0 + 1 ≤ n − 1.
        let mut inside = _mm256_set1_epi64x(-1);
        for k in 0..3 {
            let neg = _mm256_cmpgt_epi64(_mm256_setzero_si256(), i0[k]);
            let over = _mm256_cmpgt_epi64(_mm256_add_epi64(i0[k], _mm256_set1_epi64x(1)), dims_m1[k]);
            inside = _mm256_andnot_si256(_mm256_or_si256(neg, over), inside);
        }
        let inside_pd = _mm256_and_pd(mask_pd(inside), active);

        // Occupancy corners: four gathers of x-adjacent pairs, then eight table gathers.
        let base = _mm256_add_epi64(
            i0[0],
            _mm256_mul_epi32(
                _mm256_set1_epi64x(nx),
                _mm256_add_epi64(i0[1], _mm256_mul_epi32(_mm256_set1_epi64x(ny), i0[2])),
            ),
        );
        let safe_base = _mm256_and_si256(base, _mm256_castpd_si256(inside_pd));
        let gather_mask = low_halves(_mm256_castpd_si256(inside_pd));
        let mut pairs = [_mm256_setzero_si256(); 4];
        for (row, off) in [0, sy, sz, sz + sy].into_iter().enumerate() {
            let idx = _mm256_add_epi64(safe_base, _mm256_set1_epi64x(off));
            // The two i16 of x-adjacent corners at byte offset 2·idx, read as one i32 (both lie
            // inside the array: the stencil is inside the grid).
            pairs[row] =
                _mm256_cvtepu32_epi64(_mm256_mask_i64gather_epi32::<2>(_mm_setzero_si128(), occ, idx, gather_mask));
        }
        let low16 = _mm256_set1_epi64x(0xFFFF);
        let raw0 = _mm256_and_si256(pairs[0], low16);
        // All eight corners equal: p_o is the table value, ∇p_o = 0.
        let uniform = _mm256_and_si256(
            _mm256_and_si256(_mm256_cmpeq_epi64(pairs[0], pairs[1]), _mm256_cmpeq_epi64(pairs[0], pairs[2])),
            _mm256_and_si256(
                _mm256_cmpeq_epi64(pairs[0], pairs[3]),
                _mm256_cmpeq_epi64(raw0, _mm256_srli_epi64::<16>(pairs[0])),
            ),
        );
        let all_uniform = _mm256_movemask_pd(_mm256_andnot_pd(_mm256_and_pd(mask_pd(uniform), inside_pd), active)) == 0;
        let (po_grad, alpha, dalpha, grad_free) = if all_uniform {
            // Uniform stencils in every marching lane: α depends on the raw value alone, and
            // runs of samples repeat it, so each lane remembers its last (raw value, α).
            let hit = _mm256_movemask_pd(_mm256_andnot_pd(mask_pd(_mm256_cmpeq_epi64(raw0, memo_raw)), active)) == 0;
            if !hit {
                let po = _mm256_mask_i64gather_pd::<8>(zero, lut, raw0, active);
                let (a, _) = opacity(po, raw_opacity, k_sig, s0, inv_span);
                memo_raw = _mm256_blendv_epi8(memo_raw, raw0, _mm256_castpd_si256(active));
                memo_alpha = _mm256_blendv_pd(memo_alpha, a, active);
            }
            (V3::zero(), memo_alpha, zero, true)
        } else {
            let mut c = [zero; 8];
            for row in 0..4 {
                let lo = _mm256_and_si256(pairs[row], low16);
                let hi = _mm256_and_si256(_mm256_srli_epi64::<16>(pairs[row]), low16);
                c[2 * row] = _mm256_mask_i64gather_pd::<8>(zero, lut, lo, inside_pd);
                c[2 * row + 1] = _mm256_mask_i64gather_pd::<8>(zero, lut, hi, inside_pd);
            }
            let (mut po, mut po_grad) = trilinear(&c, &f, inv_res);
            // Lanes whose stencil leaves the grid (only at its border): the scalar lookup.
            let edge_bits = _mm256_movemask_pd(_mm256_andnot_pd(inside_pd, active));
            if edge_bits != 0 {
                let (mut v, mut gx_, mut gy_, mut gz_) = ([0.0; 4], [0.0; 4], [0.0; 4], [0.0; 4]);
                _mm256_storeu_pd(v.as_mut_ptr(), po);
                _mm256_storeu_pd(gx_.as_mut_ptr(), po_grad.x);
                _mm256_storeu_pd(gy_.as_mut_ptr(), po_grad.y);
                _mm256_storeu_pd(gz_.as_mut_ptr(), po_grad.z);
                let mut ia = [[0i64; 4]; 3];
                let mut fa = [[0.0f64; 4]; 3];
                for k in 0..3 {
                    _mm256_storeu_si256(ia[k].as_mut_ptr() as *mut __m256i, i0[k]);
                    _mm256_storeu_pd(fa[k].as_mut_ptr(), f[k]);
                }
                for l in 0..4 {
                    if edge_bits >> l & 1 == 1 {
                        let (p, _) = s.occupancy(&[ia[0][l], ia[1][l], ia[2][l]], &[fa[0][l], fa[1][l], fa[2][l]]);
                        v[l] = p.value;
                        gx_[l] = p.grad.x;
                        gy_[l] = p.grad.y;
                        gz_[l] = p.grad.z;
                    }
                }
                po = _mm256_loadu_pd(v.as_ptr());
                po_grad = V3 {
                    x: _mm256_loadu_pd(gx_.as_ptr()),
                    y: _mm256_loadu_pd(gy_.as_ptr()),
                    z: _mm256_loadu_pd(gz_.as_ptr()),
                };
            }
            let (a, da) = opacity(po, raw_opacity, k_sig, s0, inv_span);
            (po_grad, a, da, false)
        };

        // Semantics where the stencil touches the ROI.
        let mut touch = _mm256_set1_epi64x(-1);
        for k in 0..3 {
            let below = _mm256_cmpgt_epi64(roi_lo[k], i0[k]);
            let above = _mm256_cmpgt_epi64(roi_hi[k], i0[k]);
            touch = _mm256_and_si256(touch, _mm256_andnot_si256(below, above));
        }
        let touch_pd = _mm256_and_pd(mask_pd(touch), active);
        if _mm256_movemask_pd(touch_pd) != 0 {
            let local = _mm256_add_epi64(
                _mm256_sub_epi64(i0[0], sem_lo[0]),
                _mm256_add_epi64(
                    _mm256_mul_epi32(_mm256_set1_epi64x(sem_sy), _mm256_sub_epi64(i0[1], sem_lo[1])),
                    _mm256_mul_epi32(_mm256_set1_epi64x(sem_sz), _mm256_sub_epi64(i0[2], sem_lo[2])),
                ),
            );
            let local = _mm256_and_si256(local, _mm256_castpd_si256(touch_pd));
            let mut cs = [one; 8];
            for (n, off) in sem_offs.into_iter().enumerate() {
                cs[n] =
                    _mm256_mask_i64gather_pd::<8>(one, sem, _mm256_add_epi64(local, _mm256_set1_epi64x(off)), touch_pd);
            }
            let (ps, ps_grad) = trilinear(&cs, &f, inv_res);
            // H(p) and H'(p) = log2(q/p), zero where p ∉ (0, 1).
            let valid = _mm256_and_pd(
                touch_pd,
                _mm256_and_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(ps, zero), _mm256_cmp_pd::<_CMP_LT_OQ>(ps, one)),
            );
            // Runs of samples in unobserved ROI space repeat p_s: each lane remembers its last.
            let same = _mm256_cmp_pd::<_CMP_EQ_OQ>(ps, memo_ps);
            if _mm256_movemask_pd(_mm256_andnot_pd(same, touch_pd)) != 0 {
                let pc = _mm256_min_pd(_mm256_max_pd(ps, eps), _mm256_sub_pd(one, eps));
                let pc = _mm256_blendv_pd(half, pc, valid);
                let lp = log2_pd(pc);
                let lq = log2_pd(_mm256_sub_pd(one, pc));
                let q = _mm256_sub_pd(one, ps);
                let h = _mm256_and_pd(
                    valid,
                    _mm256_sub_pd(zero, _mm256_add_pd(_mm256_mul_pd(ps, lp), _mm256_mul_pd(q, lq))),
                );
                let dh = _mm256_and_pd(valid, _mm256_sub_pd(lq, lp));
                memo_ps = _mm256_blendv_pd(memo_ps, ps, touch_pd);
                memo_h = _mm256_blendv_pd(memo_h, h, touch_pd);
                memo_dh = _mm256_blendv_pd(memo_dh, dh, touch_pd);
            }
            let (h, dh) = (_mm256_and_pd(touch_pd, memo_h), _mm256_and_pd(touch_pd, memo_dh));
            gain = _mm256_add_pd(gain, _mm256_mul_pd(t_trans, h));
            if GRAD {
                let gs = ps_grad.scale(_mm256_mul_pd(t_trans, dh));
                let gs = V3::select(valid, gs, V3::zero());
                acc_a = acc_a.add(dt_a.scale(h)).add(gs);
                acc_b = acc_b.add(dt_b.scale(h)).add(gs.scale(tv));
            }
        }

        // The transmittance update, on active lanes only.
        let keep = _mm256_sub_pd(one, alpha);
        if GRAD {
            let (na, nb) = if grad_free {
                (dt_a.scale(keep), dt_b.scale(keep))
            } else {
                let go = po_grad.scale(_mm256_mul_pd(t_trans, dalpha));
                (dt_a.scale(keep).sub(go), dt_b.scale(keep).sub(go.scale(tv)))
            };
            dt_a = V3::select(active, na, dt_a);
            dt_b = V3::select(active, nb, dt_b);
        }
        t_trans = _mm256_blendv_pd(t_trans, _mm256_mul_pd(t_trans, keep), active);
        samples = _mm256_sub_epi64(samples, _mm256_castpd_si256(active));
        // A ray stops once its transmittance falls below the cut-off.
        alive = _mm256_andnot_pd(_mm256_and_pd(active, _mm256_cmp_pd::<_CMP_LT_OQ>(t_trans, cutoff)), alive);
    }
    let mut g = [0.0; 4];
    _mm256_storeu_pd(g.as_mut_ptr(), gain);
    let mut n = [0i64; 4];
    _mm256_storeu_si256(n.as_mut_ptr() as *mut __m256i, samples);
    for l in 0..lanes {
        out[l].gain = g[l];
        out[l].samples = n[l] as u32;
        if GRAD {
            out[l].a = acc_a.lane(l);
            out[l].b = acc_b.lane(l);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lanes(v: __m256d) -> [f64; 4] {
        let mut out = [0.0; 4];
        // SAFETY: the tests below only call this after checking for AVX2.
        unsafe { _mm256_storeu_pd(out.as_mut_ptr(), v) };
        out
    }

    #[test]
    fn exp_and_log2_agree_with_libm() {
        if !available() {
            eprintln!("no AVX2 on this CPU: nothing to compare");
            return;
        }
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut worst = (0.0f64, 0.0f64);
        for _ in 0..20_000 {
            let x: [f64; 4] = std::array::from_fn(|_| rng.random_range(-40.0..40.0));
            let p: [f64; 4] = std::array::from_fn(|_| 10f64.powf(rng.random_range(-12.0..0.0)));
            // SAFETY: AVX2 checked above.
            let (e, l) = unsafe {
                let xv = _mm256_loadu_pd(x.as_ptr());
                let pv = _mm256_loadu_pd(p.as_ptr());
                (lanes(exp_pd(xv)), lanes(log2_pd(pv)))
            };
            for k in 0..4 {
                worst.0 = worst.0.max(((e[k] - x[k].exp()) / x[k].exp()).abs());
                // Absolute for log2 (it crosses 0 at 1); relative to |log2| ≥ 1e-12 elsewhere.
                worst.1 = worst.1.max((l[k] - p[k].log2()).abs() / p[k].log2().abs().max(1.0));
            }
        }
        assert!(worst.0 < 1e-15 && worst.1 < 1e-15, "worst relative errors: exp {:e}, log2 {:e}", worst.0, worst.1);
    }
}
