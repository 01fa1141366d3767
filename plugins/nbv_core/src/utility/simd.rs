//! The ray march of [`super::march`] for several neighbouring rays at once (SIMD lanes), and the
//! transmittance-only march the voxel gain's visits read ([`march_transmittance`], the same bits
//! as the scalar [`TransmittanceRuns::march`]).
//!
//! One generic marcher, [`march`], over a small lane vocabulary ([`Lanes`]), compiled twice:
//! four lanes with AVX2 ([`avx2`]) and eight with AVX-512F ([`avx512`]), picked at run time
//! ([`super::Backend::detect`]). Both give the same bits: every lane runs the same operations in the same
//! order, and the lane count only decides which rays share an instruction.
//!
//! Against the scalar marcher: same equations, same samples and the same order of operations per
//! ray, with two differences that change results only in the last bits: `exp` and `log2` are
//! evaluated by the polynomials below (within 1e-15 of libm), and the entropy's derivative uses
//! the clamped probability throughout. The scalar path's shortcuts become per-lane memos: a lane
//! whose stencil is uniform with the raw value it saw last reuses its α, and one that repeats its
//! last p_s reuses its entropy (both exact: the skipped work would give the same bits). The
//! scalar marcher stays the reference (the dense evaluation and machines without AVX2 use it);
//! tests compare them.

use nalgebra::Vector3;

use super::{sample_range, Memo, OpacityFn, RayResult, RaySetup, SampleSpan, Sampler, TransmittanceRuns, ENTROPY_EPS};

/// Implements [`Lanes`] methods as one-line forwards to intrinsics, each with the backend's
/// target feature (so it inlines into the marcher compiled for that feature).
macro_rules! forward {
    ($feature:literal; $(fn $name:ident($($arg:ident: $ty:ty),*) -> $ret:ty = $body:expr;)*) => {
        $(
            #[inline]
            #[target_feature(enable = $feature)]
            unsafe fn $name($($arg: $ty),*) -> $ret {
                $body
            }
        )*
    };
}
use forward;

pub(super) mod avx2;
pub(super) mod avx512;

/// What every ray of one evaluation shares.
pub(super) struct MarchArgs<'a> {
    pub sampler: &'a Sampler<'a>,
    pub setup: &'a RaySetup,
    pub origin: Vector3<f64>,
}

/// The lane vocabulary the marcher is written in: `N` f64 lanes (`F`), `N` i64 lanes (`I`) and a
/// lane mask (`M`). Implementations are thin wrappers over one instruction set's intrinsics.
///
/// # Safety
/// Every method needs the implementation's CPU features; callers check them first.
pub(super) trait Lanes: Copy {
    /// Lanes per vector.
    const N: usize;
    /// N × f64.
    type F: Copy;
    /// N × i64.
    type I: Copy;
    /// A mask with one flag per lane.
    type M: Copy;
    /// `[f64; N]`.
    type FA: Copy + Default + AsRef<[f64]> + AsMut<[f64]>;
    /// `[i64; N]`.
    type IA: Copy + Default + AsRef<[i64]> + AsMut<[i64]>;

    /// Every lane `x`.
    unsafe fn splat(x: f64) -> Self::F;
    /// Lanes from an array.
    unsafe fn load(a: &Self::FA) -> Self::F;
    /// Lanes to an array.
    unsafe fn store(v: Self::F) -> Self::FA;
    /// a + b.
    unsafe fn add(a: Self::F, b: Self::F) -> Self::F;
    /// a − b.
    unsafe fn sub(a: Self::F, b: Self::F) -> Self::F;
    /// a · b.
    unsafe fn mul(a: Self::F, b: Self::F) -> Self::F;
    /// a / b.
    unsafe fn div(a: Self::F, b: Self::F) -> Self::F;
    /// `minpd` (b where either is NaN).
    unsafe fn min(a: Self::F, b: Self::F) -> Self::F;
    /// `maxpd` (b where either is NaN).
    unsafe fn max(a: Self::F, b: Self::F) -> Self::F;
    /// ⌊a⌋.
    unsafe fn floor(a: Self::F) -> Self::F;
    /// a rounded to the nearest integer, ties to even.
    unsafe fn round(a: Self::F) -> Self::F;
    /// a > b (ordered).
    unsafe fn gt(a: Self::F, b: Self::F) -> Self::M;
    /// a < b (ordered).
    unsafe fn lt(a: Self::F, b: Self::F) -> Self::M;
    /// a == b (ordered).
    unsafe fn eq(a: Self::F, b: Self::F) -> Self::M;
    /// `yes` where m, else `no`.
    unsafe fn select(m: Self::M, yes: Self::F, no: Self::F) -> Self::F;
    /// a where m, else +0.
    unsafe fn keep(m: Self::M, a: Self::F) -> Self::F;
    /// The bits of each lane.
    unsafe fn to_bits(a: Self::F) -> Self::I;
    /// Lanes with the given bits.
    unsafe fn from_bits(i: Self::I) -> Self::F;
    /// i as f64, for |i| < 2³¹.
    unsafe fn small_int_to_f64(i: Self::I) -> Self::F;
    /// a as i64, for integral a with |a| < 2³¹.
    unsafe fn integral_to_int(a: Self::F) -> Self::I;

    /// Every lane `x`.
    unsafe fn splat_i(x: i64) -> Self::I;
    /// Lanes from an array.
    unsafe fn load_i(a: &Self::IA) -> Self::I;
    /// Lanes to an array.
    unsafe fn store_i(v: Self::I) -> Self::IA;
    /// a + b (wrapping).
    unsafe fn add_i(a: Self::I, b: Self::I) -> Self::I;
    /// a − b (wrapping).
    unsafe fn sub_i(a: Self::I, b: Self::I) -> Self::I;
    /// a & b.
    unsafe fn and_i(a: Self::I, b: Self::I) -> Self::I;
    /// a | b.
    unsafe fn or_i(a: Self::I, b: Self::I) -> Self::I;
    /// The signed product of the low 32 bits of a and b.
    unsafe fn mul_lo32(a: Self::I, b: Self::I) -> Self::I;
    /// a >> 16 (logical).
    unsafe fn shr16(a: Self::I) -> Self::I;
    /// a >> 52 (logical).
    unsafe fn shr52(a: Self::I) -> Self::I;
    /// a << 52.
    unsafe fn shl52(a: Self::I) -> Self::I;
    /// a > b (signed).
    unsafe fn gt_i(a: Self::I, b: Self::I) -> Self::M;
    /// a == b.
    unsafe fn eq_i(a: Self::I, b: Self::I) -> Self::M;
    /// `yes` where m, else `no`.
    unsafe fn select_i(m: Self::M, yes: Self::I, no: Self::I) -> Self::I;
    /// acc + 1 where m.
    unsafe fn count(acc: Self::I, m: Self::M) -> Self::I;

    /// Every lane set.
    unsafe fn all_lanes() -> Self::M;
    /// a ∧ b.
    unsafe fn and_m(a: Self::M, b: Self::M) -> Self::M;
    /// ¬a ∧ b.
    unsafe fn andnot_m(a: Self::M, b: Self::M) -> Self::M;
    /// a ∨ b.
    unsafe fn or_m(a: Self::M, b: Self::M) -> Self::M;
    /// Bit l set where lane l is.
    unsafe fn bits(m: Self::M) -> u32;

    /// The u32 at byte offset 2·idx from `base` (two adjacent i16) where m, else 0.
    unsafe fn gather_u32_at_i16(base: *const i16, idx: Self::I, m: Self::M) -> Self::I;
    /// `base[idx]` where m, else `src`.
    unsafe fn gather_f64(src: Self::F, base: *const f64, idx: Self::I, m: Self::M) -> Self::F;
}

/// ln 2 split for Cody–Waite reduction: the high part has trailing zero bits, so n·LN2_HI is
/// exact for the |n| ≤ 1010 used here (fdlibm's constants).
const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000);
const LN2_LO: f64 = f64::from_bits(0x3DEA_39EF_3579_3C76);

/// e^x for |x| ≤ 700 (Cody–Waite reduction to |r| ≤ ln2/2, then a degree-12 Taylor polynomial,
/// whose truncation error there is below 3e-16 relative).
#[inline(always)]
unsafe fn exp<V: Lanes>(x: V::F) -> V::F {
    let x = V::min(V::max(x, V::splat(-700.0)), V::splat(700.0));
    let n = V::round(V::mul(x, V::splat(std::f64::consts::LOG2_E)));
    let r = V::sub(V::sub(x, V::mul(n, V::splat(LN2_HI))), V::mul(n, V::splat(LN2_LO)));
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
    let mut p = V::splat(INV_FACT[12]);
    for k in (0..12).rev() {
        p = V::add(V::mul(p, r), V::splat(INV_FACT[k]));
    }
    // 2^n through the exponent bits (n within ±1010 here).
    let bits = V::shl52(V::add_i(V::integral_to_int(n), V::splat_i(1023)));
    V::mul(p, V::from_bits(bits))
}

/// log2(x) for normal positive x (ln m = 2·atanh((m − 1)/(m + 1)) with m ∈ [√½, √2), the odd
/// series to s²¹, below 1e-16 relative there).
#[inline(always)]
unsafe fn log2<V: Lanes>(x: V::F) -> V::F {
    let bits = V::to_bits(x);
    let exp = V::sub_i(V::shr52(bits), V::splat_i(1023));
    let mant_bits = V::or_i(V::and_i(bits, V::splat_i(0x000F_FFFF_FFFF_FFFF)), V::splat_i(0x3FF0_0000_0000_0000));
    let mut m = V::from_bits(mant_bits);
    // m ∈ [1, 2): move the upper part to [√½, 1) so |s| stays small.
    let big = V::gt(m, V::splat(std::f64::consts::SQRT_2));
    m = V::select(big, V::mul(m, V::splat(0.5)), m);
    // Exponent as f64 (it fits in 32 bits), plus one where m was halved.
    let e = V::add(V::small_int_to_f64(exp), V::keep(big, V::splat(1.0)));
    let one = V::splat(1.0);
    let s = V::div(V::sub(m, one), V::add(m, one));
    let s2 = V::mul(s, s);
    let mut p = V::splat(1.0 / 21.0);
    for k in (0..10).rev() {
        p = V::add(V::mul(p, s2), V::splat(1.0 / (2 * k + 1) as f64));
    }
    let ln_m = V::mul(V::mul(p, s), V::splat(2.0));
    V::add(e, V::mul(ln_m, V::splat(std::f64::consts::LOG2_E)))
}

/// Three vectors of lanes.
#[derive(Clone, Copy)]
struct V3<V: Lanes> {
    x: V::F,
    y: V::F,
    z: V::F,
}

impl<V: Lanes> V3<V> {
    #[inline(always)]
    unsafe fn zero() -> Self {
        Self { x: V::splat(0.0), y: V::splat(0.0), z: V::splat(0.0) }
    }

    #[inline(always)]
    unsafe fn scale(self, s: V::F) -> Self {
        Self { x: V::mul(self.x, s), y: V::mul(self.y, s), z: V::mul(self.z, s) }
    }

    #[inline(always)]
    unsafe fn add(self, o: Self) -> Self {
        Self { x: V::add(self.x, o.x), y: V::add(self.y, o.y), z: V::add(self.z, o.z) }
    }

    #[inline(always)]
    unsafe fn sub(self, o: Self) -> Self {
        Self { x: V::sub(self.x, o.x), y: V::sub(self.y, o.y), z: V::sub(self.z, o.z) }
    }

    #[inline(always)]
    unsafe fn select(m: V::M, yes: Self, no: Self) -> Self {
        Self { x: V::select(m, yes.x, no.x), y: V::select(m, yes.y, no.y), z: V::select(m, yes.z, no.z) }
    }

    #[inline(always)]
    unsafe fn store(self) -> [V::FA; 3] {
        [V::store(self.x), V::store(self.y), V::store(self.z)]
    }

    #[inline(always)]
    unsafe fn load(a: &[V::FA; 3]) -> Self {
        Self { x: V::load(&a[0]), y: V::load(&a[1]), z: V::load(&a[2]) }
    }
}

#[inline(always)]
unsafe fn lerp<V: Lanes>(a: V::F, b: V::F, t: V::F) -> V::F {
    V::add(a, V::mul(V::sub(b, a), t))
}

/// Trilinear value and spatial gradient (per metre) from eight corners (index dx + 2dy + 4dz):
/// the lane-wise twin of [`super::trilinear`], operation for operation.
#[inline(always)]
unsafe fn trilinear<V: Lanes>(c: &[V::F; 8], f: &[V::F; 3], inv_res: V::F) -> (V::F, V3<V>) {
    let (fx, fy, fz) = (f[0], f[1], f[2]);
    let c00 = lerp::<V>(c[0], c[1], fx);
    let c10 = lerp::<V>(c[2], c[3], fx);
    let c01 = lerp::<V>(c[4], c[5], fx);
    let c11 = lerp::<V>(c[6], c[7], fx);
    let c0 = lerp::<V>(c00, c10, fy);
    let c1 = lerp::<V>(c01, c11, fy);
    let dz = V::sub(c1, c0);
    let dy = lerp::<V>(V::sub(c10, c00), V::sub(c11, c01), fz);
    let dx = lerp::<V>(
        lerp::<V>(V::sub(c[1], c[0]), V::sub(c[3], c[2]), fy),
        lerp::<V>(V::sub(c[5], c[4]), V::sub(c[7], c[6]), fy),
        fz,
    );
    (lerp::<V>(c0, c1, fz), V3 { x: dx, y: dy, z: dz }.scale(inv_res))
}

/// Continuous grid coordinate (x − min)/res − ½ of o + d·t, as `Sampler::locate` computes it.
#[inline(always)]
unsafe fn grid_coord<V: Lanes>(o: V::F, d: V::F, t: V::F, min: V::F, inv_res: V::F) -> V::F {
    V::sub(V::mul(V::sub(V::add(o, V::mul(d, t)), min), inv_res), V::splat(0.5))
}

/// Opacity α(p_o) and dα/dp_o, as `OpacityFn::eval`.
#[inline(always)]
unsafe fn opacity<V: Lanes>(po: V::F, raw: bool, k: f64, s0: f64, inv_span: f64) -> (V::F, V::F) {
    let (zero, one) = (V::splat(0.0), V::splat(1.0));
    if raw {
        return (V::min(V::max(po, zero), one), one);
    }
    let kv = V::splat(k);
    let e = exp::<V>(V::mul(V::sub(zero, kv), V::sub(po, V::splat(0.5))));
    let sg = V::div(one, V::add(one, e));
    let a = V::mul(V::sub(sg, V::splat(s0)), V::splat(inv_span));
    let da = V::mul(V::mul(V::mul(kv, sg), V::sub(one, sg)), V::splat(inv_span));
    (V::min(V::max(a, zero), one), da)
}

/// Where the lanes' sample points at distance `t` lie, exactly as `Sampler::locate` puts them.
struct Located<V: Lanes> {
    /// Fractions within the stencil, per axis.
    f: [V::F; 3],
    /// Base corners as 64-bit integers (|g| is far below 2^31 for any sensible grid).
    i0: [V::I; 3],
    /// The active lanes whose whole stencil lies inside the grid (0 ≤ i0 and i0 + 1 ≤ n − 1).
    inside: V::M,
}

/// The points o + d·t of the lanes' rays (`d` per axis), for the `active` lanes.
#[inline(always)]
unsafe fn locate<V: Lanes>(s: &Sampler, o: &Vector3<f64>, d: &[V::F; 3], t: f64, active: V::M) -> Located<V> {
    let (tv, inv_res) = (V::splat(t), V::splat(s.inv_res));
    // Written out: a closure here would not inherit the caller's target features.
    let g = [
        grid_coord::<V>(V::splat(o.x), d[0], tv, V::splat(s.min.x), inv_res),
        grid_coord::<V>(V::splat(o.y), d[1], tv, V::splat(s.min.y), inv_res),
        grid_coord::<V>(V::splat(o.z), d[2], tv, V::splat(s.min.z), inv_res),
    ];
    let fl = [V::floor(g[0]), V::floor(g[1]), V::floor(g[2])];
    let f = [V::sub(g[0], fl[0]), V::sub(g[1], fl[1]), V::sub(g[2], fl[2])];
    let i0 = [V::integral_to_int(fl[0]), V::integral_to_int(fl[1]), V::integral_to_int(fl[2])];
    let zero_i = V::splat_i(0);
    let mut inside = active;
    for (&i, n) in i0.iter().zip(s.dims) {
        let neg = V::gt_i(zero_i, i);
        let over = V::gt_i(V::add_i(i, V::splat_i(1)), V::splat_i(n - 1));
        inside = V::andnot_m(V::or_m(neg, over), inside);
    }
    Located { f, i0, inside }
}

/// The raw occupancy of the lanes' stencils as four x-adjacent pairs of corners (read where
/// the stencil is inside the grid), the first corner's raw value, and the lanes whose eight
/// corners are equal (as `Sampler::occupancy` tests it; not yet masked with `inside`).
struct RawStencil<V: Lanes> {
    pairs: [V::I; 4],
    raw0: V::I,
    uniform: V::M,
}

#[inline(always)]
unsafe fn raw_stencil<V: Lanes>(s: &Sampler, at: &Located<V>) -> RawStencil<V> {
    let [nx, ny, _] = s.dims;
    let (sy, sz) = (nx, nx * ny);
    let zero_i = V::splat_i(0);
    let i0 = &at.i0;
    let base = V::add_i(i0[0], V::mul_lo32(V::splat_i(nx), V::add_i(i0[1], V::mul_lo32(V::splat_i(ny), i0[2]))));
    let safe_base = V::select_i(at.inside, base, zero_i);
    let mut pairs = [zero_i; 4];
    for (row, off) in [0, sy, sz, sz + sy].into_iter().enumerate() {
        // The two i16 of x-adjacent corners at byte offset 2·idx, read as one u32 (both lie
        // inside the array: the stencil is inside the grid).
        pairs[row] = V::gather_u32_at_i16(s.occ.as_ptr(), V::add_i(safe_base, V::splat_i(off)), at.inside);
    }
    let raw0 = V::and_i(pairs[0], V::splat_i(0xFFFF));
    let uniform = V::and_m(
        V::and_m(V::eq_i(pairs[0], pairs[1]), V::eq_i(pairs[0], pairs[2])),
        V::and_m(V::eq_i(pairs[0], pairs[3]), V::eq_i(raw0, V::shr16(pairs[0]))),
    );
    RawStencil { pairs, raw0, uniform }
}

/// Interpolated occupancy and its gradient (per metre) in the `active` lanes: the table's eight
/// corners, trilinear, and for the lanes whose stencil leaves the grid (only at its border) the
/// scalar lookup.
#[inline(always)]
unsafe fn occupancy<V: Lanes>(s: &Sampler, at: &Located<V>, raw: &RawStencil<V>, active: V::M) -> (V::F, V3<V>) {
    let (zero, low16, lut) = (V::splat(0.0), V::splat_i(0xFFFF), s.lut.as_ptr());
    let mut c = [zero; 8];
    for row in 0..4 {
        let lo = V::and_i(raw.pairs[row], low16);
        let hi = V::and_i(V::shr16(raw.pairs[row]), low16);
        c[2 * row] = V::gather_f64(zero, lut, lo, at.inside);
        c[2 * row + 1] = V::gather_f64(zero, lut, hi, at.inside);
    }
    let (mut po, mut po_grad) = trilinear::<V>(&c, &at.f, V::splat(s.inv_res));
    let edge_bits = V::bits(V::andnot_m(at.inside, active));
    if edge_bits != 0 {
        let mut v = V::store(po);
        let mut g = po_grad.store();
        let ia = [V::store_i(at.i0[0]), V::store_i(at.i0[1]), V::store_i(at.i0[2])];
        let fa = [V::store(at.f[0]), V::store(at.f[1]), V::store(at.f[2])];
        for l in 0..V::N {
            if edge_bits >> l & 1 == 1 {
                let (p, _) = s.occupancy(
                    &[ia[0].as_ref()[l], ia[1].as_ref()[l], ia[2].as_ref()[l]],
                    &[fa[0].as_ref()[l], fa[1].as_ref()[l], fa[2].as_ref()[l]],
                );
                v.as_mut()[l] = p.value;
                for (gk, pk) in g.iter_mut().zip(p.grad.iter()) {
                    gk.as_mut()[l] = *pk;
                }
            }
        }
        po = V::load(&v);
        po_grad = V3::load(&g);
    }
    (po, po_grad)
}

/// The lanes at sample `i`: `None` once no lane is still marching (every one past its last
/// sample or stopped), else those whose span holds `i` (possibly none).
#[inline(always)]
unsafe fn lanes_at<V: Lanes>(i: i64, start: V::I, end: V::I, alive: V::M) -> Option<V::M> {
    let iv = V::splat_i(i);
    let pending = V::andnot_m(V::gt_i(iv, end), alive);
    if V::bits(pending) == 0 {
        return None;
    }
    Some(V::andnot_m(V::gt_i(start, iv), pending))
}

/// The lanes' directions `d[..]` (at most `V::N`) per axis, zero in the lanes beyond them.
#[inline(always)]
unsafe fn directions<V: Lanes>(d: &[Vector3<f64>]) -> [V::F; 3] {
    let mut a = [V::FA::default(); 3];
    for (l, dl) in d.iter().enumerate() {
        for k in 0..3 {
            a[k].as_mut()[l] = dl[k];
        }
    }
    [V::load(&a[0]), V::load(&a[1]), V::load(&a[2])]
}

/// Marches rays `d[..]` (at most `V::N`) from the common origin into `out[..d.len()]`, as
/// [`super::march`] does each of them (up to the last bits, see the module docs).
#[inline(always)]
unsafe fn march<V: Lanes, const GRAD: bool>(args: &MarchArgs, d: &[Vector3<f64>], out: &mut [RayResult]) {
    let (s, setup, o) = (args.sampler, args.setup, &args.origin);
    let lanes = d.len();
    debug_assert!(lanes <= V::N && out.len() >= lanes);
    for r in out.iter_mut().take(lanes) {
        *r = RayResult { gain: 0.0, a: Vector3::zeros(), b: Vector3::zeros(), samples: 0 };
    }
    let mut start = V::IA::default();
    let mut end = V::IA::default();
    start.as_mut().fill(i64::MAX);
    end.as_mut().fill(-1);
    for (l, dl) in d.iter().enumerate() {
        if let Some((a, b)) = sample_range(setup, o, dl) {
            start.as_mut()[l] = a as i64;
            end.as_mut()[l] = b as i64;
        }
    }
    let first = *start.as_ref().iter().min().unwrap();
    let last = *end.as_ref().iter().max().unwrap();
    if first > last {
        return;
    }
    let startv = V::load_i(&start);
    let endv = V::load_i(&end);
    let dirs = directions::<V>(d);
    let inv_res = V::splat(s.inv_res);
    let half = V::splat(0.5);
    let one = V::splat(1.0);
    let zero = V::splat(0.0);
    let zero_i = V::splat_i(0);
    let roi_lo = [V::splat_i(s.roi_lo[0] - 1), V::splat_i(s.roi_lo[1] - 1), V::splat_i(s.roi_lo[2] - 1)];
    let roi_hi = [V::splat_i(s.roi_hi[0]), V::splat_i(s.roi_hi[1]), V::splat_i(s.roi_hi[2])];
    let sem_lo = [V::splat_i(s.sem_lo[0]), V::splat_i(s.sem_lo[1]), V::splat_i(s.sem_lo[2])];
    let (sem_sy, sem_sz) = (s.sem_dims[0] as i64, (s.sem_dims[0] * s.sem_dims[1]) as i64);
    let sem_offs = [0, 1, sem_sy, sem_sy + 1, sem_sz, sem_sz + 1, sem_sz + sem_sy, sem_sz + sem_sy + 1];
    let cutoff = V::splat(setup.cutoff);
    let lut = s.lut.as_ptr();
    let sem = s.sem.as_ptr();
    let (k_sig, s0, inv_span, raw_opacity) = match setup.opacity {
        OpacityFn::Raw => (0.0, 0.0, 1.0, true),
        OpacityFn::Sigmoid { k, s0, inv_span } => (k, s0, inv_span, false),
    };
    let eps = V::splat(ENTROPY_EPS);

    let mut t_trans = one;
    let mut dt_a = V3::<V>::zero();
    let mut dt_b = V3::<V>::zero();
    let mut gain = zero;
    let mut acc_a = V3::<V>::zero();
    let mut acc_b = V3::<V>::zero();
    let mut alive = V::all_lanes();
    let mut samples = zero_i;
    // Per lane: the raw value of the last uniform stencil and its α (−1 matches no raw value).
    let mut memo_raw = V::splat_i(-1);
    let mut memo_alpha = zero;
    // Per lane: the last p_s touching the ROI and its entropy and derivative (NaN matches none).
    let mut memo_ps = V::splat(f64::NAN);
    let (mut memo_h, mut memo_dh) = (zero, zero);
    for i in first..=last {
        let Some(active) = lanes_at::<V>(i, startv, endv, alive) else { break };
        if V::bits(active) == 0 {
            continue;
        }
        let t = setup.near + setup.dt * i as f64;
        let tv = V::splat(t);
        let at = locate::<V>(s, o, &dirs, t, active);
        let (f, i0, inside) = (at.f, at.i0, at.inside);
        // Occupancy corners: four gathers of x-adjacent pairs, then eight table gathers.
        let raw = raw_stencil::<V>(s, &at);
        let raw0 = raw.raw0;
        // All eight corners equal: p_o is the table value, ∇p_o = 0.
        let all_uniform = V::bits(V::andnot_m(V::and_m(raw.uniform, inside), active)) == 0;
        let (po_grad, alpha, dalpha, grad_free) = if all_uniform {
            // Uniform stencils in every marching lane: α depends on the raw value alone, and
            // runs of samples repeat it, so each lane remembers its last (raw value, α).
            let hit = V::bits(V::andnot_m(V::eq_i(raw0, memo_raw), active)) == 0;
            if !hit {
                let po = V::gather_f64(zero, lut, raw0, active);
                let (a, _) = opacity::<V>(po, raw_opacity, k_sig, s0, inv_span);
                memo_raw = V::select_i(active, raw0, memo_raw);
                memo_alpha = V::select(active, a, memo_alpha);
            }
            (V3::<V>::zero(), memo_alpha, zero, true)
        } else {
            let (po, po_grad) = occupancy::<V>(s, &at, &raw, active);
            let (a, da) = opacity::<V>(po, raw_opacity, k_sig, s0, inv_span);
            (po_grad, a, da, false)
        };

        // Semantics where the stencil touches the ROI.
        let mut touch = active;
        for k in 0..3 {
            let below = V::gt_i(roi_lo[k], i0[k]);
            let above = V::gt_i(roi_hi[k], i0[k]);
            touch = V::and_m(touch, V::andnot_m(below, above));
        }
        if V::bits(touch) != 0 {
            let local = V::add_i(
                V::sub_i(i0[0], sem_lo[0]),
                V::add_i(
                    V::mul_lo32(V::splat_i(sem_sy), V::sub_i(i0[1], sem_lo[1])),
                    V::mul_lo32(V::splat_i(sem_sz), V::sub_i(i0[2], sem_lo[2])),
                ),
            );
            let local = V::select_i(touch, local, zero_i);
            let mut cs = [one; 8];
            for (n, off) in sem_offs.into_iter().enumerate() {
                cs[n] = V::gather_f64(one, sem, V::add_i(local, V::splat_i(off)), touch);
            }
            let (ps, ps_grad) = trilinear::<V>(&cs, &f, inv_res);
            // H(p) and H'(p) = log2(q/p), zero where p ∉ (0, 1).
            let valid = V::and_m(touch, V::and_m(V::gt(ps, zero), V::lt(ps, one)));
            // Runs of samples in unobserved ROI space repeat p_s: each lane remembers its last.
            let same = V::eq(ps, memo_ps);
            if V::bits(V::andnot_m(same, touch)) != 0 {
                let pc = V::min(V::max(ps, eps), V::sub(one, eps));
                let pc = V::select(valid, pc, half);
                let lp = log2::<V>(pc);
                let lq = log2::<V>(V::sub(one, pc));
                let q = V::sub(one, ps);
                let h = V::keep(valid, V::sub(zero, V::add(V::mul(ps, lp), V::mul(q, lq))));
                let dh = V::keep(valid, V::sub(lq, lp));
                memo_ps = V::select(touch, ps, memo_ps);
                memo_h = V::select(touch, h, memo_h);
                memo_dh = V::select(touch, dh, memo_dh);
            }
            let (h, dh) = (V::keep(touch, memo_h), V::keep(touch, memo_dh));
            gain = V::add(gain, V::mul(t_trans, h));
            if GRAD {
                let gs = ps_grad.scale(V::mul(t_trans, dh));
                let gs = V3::select(valid, gs, V3::zero());
                acc_a = acc_a.add(dt_a.scale(h)).add(gs);
                acc_b = acc_b.add(dt_b.scale(h)).add(gs.scale(tv));
            }
        }

        // The transmittance update, on active lanes only.
        let keep = V::sub(one, alpha);
        if GRAD {
            let (na, nb) = if grad_free {
                (dt_a.scale(keep), dt_b.scale(keep))
            } else {
                let go = po_grad.scale(V::mul(t_trans, dalpha));
                (dt_a.scale(keep).sub(go), dt_b.scale(keep).sub(go.scale(tv)))
            };
            dt_a = V3::select(active, na, dt_a);
            dt_b = V3::select(active, nb, dt_b);
        }
        t_trans = V::select(active, V::mul(t_trans, keep), t_trans);
        samples = V::count(samples, active);
        // A ray stops once its transmittance falls below the cut-off.
        alive = V::andnot_m(V::and_m(active, V::lt(t_trans, cutoff)), alive);
    }
    let g = V::store(gain);
    let n = V::store_i(samples);
    let (a, b) = (acc_a.store(), acc_b.store());
    for (l, r) in out.iter_mut().take(lanes).enumerate() {
        r.gain = g.as_ref()[l];
        r.samples = n.as_ref()[l] as u32;
        if GRAD {
            r.a = Vector3::new(a[0].as_ref()[l], a[1].as_ref()[l], a[2].as_ref()[l]);
            r.b = Vector3::new(b[0].as_ref()[l], b[1].as_ref()[l], b[2].as_ref()[l]);
        }
    }
}

/// Marches rays `d[..]` (at most `V::N`) over their `spans` for the transmittance alone, into
/// `runs` (lane l for ray l): T (and with `GRAD` its tangent) before each sample, as
/// [`TransmittanceRuns::march`] records it for each of them, bit for bit. Every lane runs the
/// scalar [`super::Transmittance`]'s operations in its order; α itself is taken per lane by the
/// scalar [`OpacityFn::eval`] (libm's `exp`, as the scalar marcher uses it; a per-lane memo
/// for uniform stencils, as there), so only the locating, the stencil's gathers, the
/// interpolation and the tangents' updates share instructions.
#[inline(always)]
unsafe fn march_transmittance<V: Lanes, const GRAD: bool>(
    args: &MarchArgs,
    d: &[Vector3<f64>],
    spans: &[Option<SampleSpan>],
    runs: &mut TransmittanceRuns,
) {
    let (s, setup, o) = (args.sampler, args.setup, &args.origin);
    let lanes = d.len();
    debug_assert!(lanes <= V::N && spans.len() >= lanes);
    let mut start = V::IA::default();
    let mut end = V::IA::default();
    start.as_mut().fill(i64::MAX);
    end.as_mut().fill(-1);
    for (l, span) in spans.iter().take(lanes).enumerate() {
        if let Some(span) = span {
            start.as_mut()[l] = span.start as i64;
            end.as_mut()[l] = span.end as i64;
        }
    }
    let first = *start.as_ref().iter().min().unwrap();
    let last = *end.as_ref().iter().max().unwrap();
    if first > last {
        runs.reset(V::N, 0, 0, GRAD);
        return;
    }
    runs.reset(V::N, first as usize, last as usize, GRAD);
    let startv = V::load_i(&start);
    let endv = V::load_i(&end);
    let dirs = directions::<V>(d);
    let one = V::splat(1.0);
    let zero_i = V::splat_i(0);
    let cutoff = V::splat(setup.cutoff);
    let lut = s.lut.as_ptr();
    let mut samples = zero_i;

    let mut t_trans = one;
    let mut dt_a = V3::<V>::zero();
    let mut dt_b = V3::<V>::zero();
    let mut alive = V::all_lanes();
    let mut memo: [Memo; 8] = std::array::from_fn(|_| Memo::new());
    let (mut alpha, mut dalpha) = (V::FA::default(), V::FA::default());
    for i in first..=last {
        let Some(active) = lanes_at::<V>(i, startv, endv, alive) else { break };
        let active_bits = V::bits(active);
        if active_bits == 0 {
            continue;
        }
        // T before this sample, every lane's slot at once (the inactive lanes' are never read).
        {
            let (value, a, b) = runs.slots_mut(i as usize);
            value.copy_from_slice(V::store(t_trans).as_ref());
            if GRAD {
                for (slot, v) in a.into_iter().zip(dt_a.store()).chain(b.into_iter().zip(dt_b.store())) {
                    slot.copy_from_slice(v.as_ref());
                }
            }
        }
        samples = V::count(samples, active);
        let t = setup.near + setup.dt * i as f64;
        let tv = V::splat(t);
        let at = locate::<V>(s, o, &dirs, t, active);
        let stencil = raw_stencil::<V>(s, &at);
        // All eight corners equal (as `Sampler::occupancy` tests it): p_o is the table value and
        // no gradient term is taken.
        let uniform = V::and_m(at.inside, stencil.uniform);
        let uniform_bits = V::bits(uniform);
        let varied_bits = active_bits & !uniform_bits;
        let (mut po, mut po_grad) = (V::FA::default(), V3::<V>::zero());
        if varied_bits != 0 {
            let (p, g) = occupancy::<V>(s, &at, &stencil, active);
            po = V::store(p);
            po_grad = g;
        }
        let raw = V::store_i(stencil.raw0);
        for (l, memo) in memo.iter_mut().enumerate().take(lanes) {
            if uniform_bits >> l & 1 == 1 {
                let r = raw.as_ref()[l] as u64;
                let (a, _) = memo.get(r, || setup.opacity.eval(*lut.add(r as usize)));
                alpha.as_mut()[l] = a;
                dalpha.as_mut()[l] = 0.0;
            } else if varied_bits >> l & 1 == 1 {
                let (a, da) = setup.opacity.eval(po.as_ref()[l]);
                alpha.as_mut()[l] = a;
                dalpha.as_mut()[l] = da;
            }
        }
        let keep = V::sub(one, V::load(&alpha));
        if GRAD {
            let (ua, ub) = (dt_a.scale(keep), dt_b.scale(keep));
            let (mut na, mut nb) = (ua, ub);
            if varied_bits != 0 {
                let go = po_grad.scale(V::mul(t_trans, V::load(&dalpha)));
                let varied = V::andnot_m(uniform, active);
                na = V3::select(varied, ua.sub(go), ua);
                nb = V3::select(varied, ub.sub(go.scale(tv)), ub);
            }
            dt_a = V3::select(active, na, dt_a);
            dt_b = V3::select(active, nb, dt_b);
        }
        t_trans = V::select(active, V::mul(t_trans, keep), t_trans);
        // A ray stops once its transmittance falls below the cut-off.
        alive = V::andnot_m(V::and_m(active, V::lt(t_trans, cutoff)), alive);
    }
    let counts = V::store_i(samples);
    for l in 0..lanes {
        runs.set_lane(l, start.as_ref()[l].min(last) as usize, counts.as_ref()[l] as usize);
    }
}

#[cfg(test)]
mod tests {
    use super::avx2::Avx2;
    use super::avx512::Avx512;
    use super::*;
    use crate::utility::Backend;

    /// exp and log2 of `x` and `p`, lane-wise.
    #[inline(always)]
    unsafe fn exp_log2<V: Lanes>(x: &[f64], p: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let (mut xa, mut pa) = (V::FA::default(), V::FA::default());
        xa.as_mut().copy_from_slice(x);
        pa.as_mut().copy_from_slice(p);
        let e = V::store(exp::<V>(V::load(&xa)));
        let l = V::store(log2::<V>(V::load(&pa)));
        (e.as_ref().to_vec(), l.as_ref().to_vec())
    }

    #[target_feature(enable = "avx2")]
    unsafe fn exp_log2_avx2(x: &[f64], p: &[f64]) -> (Vec<f64>, Vec<f64>) {
        exp_log2::<Avx2>(x, p)
    }

    #[target_feature(enable = "avx512f")]
    unsafe fn exp_log2_avx512(x: &[f64], p: &[f64]) -> (Vec<f64>, Vec<f64>) {
        exp_log2::<Avx512>(x, p)
    }

    #[test]
    fn exp_and_log2_agree_with_libm_and_across_backends() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let x: Vec<f64> = (0..80_000).map(|_| rng.random_range(-40.0..40.0)).collect();
        let p: Vec<f64> = (0..80_000).map(|_| 10f64.powf(rng.random_range(-12.0..0.0))).collect();
        let mut results = Vec::new();
        for backend in [Backend::Avx2, Backend::Avx512] {
            if !backend.is_available() {
                eprintln!("no {} on this CPU: not compared", backend.name());
                continue;
            }
            let n = backend.lanes();
            let (mut e, mut l) = (Vec::new(), Vec::new());
            for (xc, pc) in x.chunks(n).zip(p.chunks(n)) {
                // SAFETY: availability checked above.
                let (ec, lc) = unsafe {
                    match backend {
                        Backend::Avx2 => exp_log2_avx2(xc, pc),
                        _ => exp_log2_avx512(xc, pc),
                    }
                };
                e.extend(ec);
                l.extend(lc);
            }
            let mut worst = (0.0f64, 0.0f64);
            for k in 0..x.len() {
                worst.0 = worst.0.max(((e[k] - x[k].exp()) / x[k].exp()).abs());
                // Absolute for log2 (it crosses 0 at 1); relative to |log2| ≥ 1e-12 elsewhere.
                worst.1 = worst.1.max((l[k] - p[k].log2()).abs() / p[k].log2().abs().max(1.0));
            }
            assert!(
                worst.0 < 1e-15 && worst.1 < 1e-15,
                "{}: worst relative errors: exp {:e}, log2 {:e}",
                backend.name(),
                worst.0,
                worst.1
            );
            results.push((e, l));
        }
        // The same operations in every lane: the backends agree bit for bit.
        if let [a, b] = &results[..] {
            assert!(a.0.iter().zip(&b.0).all(|(u, v)| u.to_bits() == v.to_bits()));
            assert!(a.1.iter().zip(&b.1).all(|(u, v)| u.to_bits() == v.to_bits()));
        }
    }
}
