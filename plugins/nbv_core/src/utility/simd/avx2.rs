//! Four lanes with AVX2: masks are lane-wide all-ones vectors.

use std::arch::x86_64::*;

use super::Lanes;

/// The AVX2 backend: four f64 lanes per `__m256d`.
#[derive(Clone, Copy)]
pub(in crate::utility) struct Avx2;

/// The low 32 bits of each 64-bit lane (a 64-bit lane mask becomes a 32-bit one).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn low_halves(v: __m256i) -> __m128i {
    _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(v, _mm256_setr_epi32(0, 2, 4, 6, 0, 0, 0, 0)))
}

impl Lanes for Avx2 {
    const N: usize = 4;
    type F = __m256d;
    type I = __m256i;
    type M = __m256d;
    type FA = [f64; 4];
    type IA = [i64; 4];

    super::forward! { "avx2";
        fn splat(x: f64) -> __m256d = _mm256_set1_pd(x);
        fn load(a: &[f64; 4]) -> __m256d = _mm256_loadu_pd(a.as_ptr());
        fn store(v: __m256d) -> [f64; 4] = {
            let mut a = [0.0; 4];
            _mm256_storeu_pd(a.as_mut_ptr(), v);
            a
        };
        fn add(a: __m256d, b: __m256d) -> __m256d = _mm256_add_pd(a, b);
        fn sub(a: __m256d, b: __m256d) -> __m256d = _mm256_sub_pd(a, b);
        fn mul(a: __m256d, b: __m256d) -> __m256d = _mm256_mul_pd(a, b);
        fn div(a: __m256d, b: __m256d) -> __m256d = _mm256_div_pd(a, b);
        fn min(a: __m256d, b: __m256d) -> __m256d = _mm256_min_pd(a, b);
        fn max(a: __m256d, b: __m256d) -> __m256d = _mm256_max_pd(a, b);
        fn floor(a: __m256d) -> __m256d = _mm256_floor_pd(a);
        fn round(a: __m256d) -> __m256d = _mm256_round_pd::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a);
        fn gt(a: __m256d, b: __m256d) -> __m256d = _mm256_cmp_pd::<_CMP_GT_OQ>(a, b);
        fn lt(a: __m256d, b: __m256d) -> __m256d = _mm256_cmp_pd::<_CMP_LT_OQ>(a, b);
        fn eq(a: __m256d, b: __m256d) -> __m256d = _mm256_cmp_pd::<_CMP_EQ_OQ>(a, b);
        fn select(m: __m256d, yes: __m256d, no: __m256d) -> __m256d = _mm256_blendv_pd(no, yes, m);
        fn keep(m: __m256d, a: __m256d) -> __m256d = _mm256_and_pd(m, a);
        fn to_bits(a: __m256d) -> __m256i = _mm256_castpd_si256(a);
        fn from_bits(i: __m256i) -> __m256d = _mm256_castsi256_pd(i);
        fn small_int_to_f64(i: __m256i) -> __m256d = _mm256_cvtepi32_pd(low_halves(i));
        fn integral_to_int(a: __m256d) -> __m256i = _mm256_cvtepi32_epi64(_mm256_cvtpd_epi32(a));
        fn splat_i(x: i64) -> __m256i = _mm256_set1_epi64x(x);
        fn load_i(a: &[i64; 4]) -> __m256i = _mm256_loadu_si256(a.as_ptr() as *const __m256i);
        fn store_i(v: __m256i) -> [i64; 4] = {
            let mut a = [0; 4];
            _mm256_storeu_si256(a.as_mut_ptr() as *mut __m256i, v);
            a
        };
        fn add_i(a: __m256i, b: __m256i) -> __m256i = _mm256_add_epi64(a, b);
        fn sub_i(a: __m256i, b: __m256i) -> __m256i = _mm256_sub_epi64(a, b);
        fn and_i(a: __m256i, b: __m256i) -> __m256i = _mm256_and_si256(a, b);
        fn or_i(a: __m256i, b: __m256i) -> __m256i = _mm256_or_si256(a, b);
        fn mul_lo32(a: __m256i, b: __m256i) -> __m256i = _mm256_mul_epi32(a, b);
        fn shr16(a: __m256i) -> __m256i = _mm256_srli_epi64::<16>(a);
        fn shr52(a: __m256i) -> __m256i = _mm256_srli_epi64::<52>(a);
        fn shl52(a: __m256i) -> __m256i = _mm256_slli_epi64::<52>(a);
        fn gt_i(a: __m256i, b: __m256i) -> __m256d = _mm256_castsi256_pd(_mm256_cmpgt_epi64(a, b));
        fn eq_i(a: __m256i, b: __m256i) -> __m256d = _mm256_castsi256_pd(_mm256_cmpeq_epi64(a, b));
        fn select_i(m: __m256d, yes: __m256i, no: __m256i) -> __m256i =
            _mm256_blendv_epi8(no, yes, _mm256_castpd_si256(m));
        // An all-ones lane is −1.
        fn count(acc: __m256i, m: __m256d) -> __m256i = _mm256_sub_epi64(acc, _mm256_castpd_si256(m));
        fn all_lanes() -> __m256d = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
        fn and_m(a: __m256d, b: __m256d) -> __m256d = _mm256_and_pd(a, b);
        fn andnot_m(a: __m256d, b: __m256d) -> __m256d = _mm256_andnot_pd(a, b);
        fn or_m(a: __m256d, b: __m256d) -> __m256d = _mm256_or_pd(a, b);
        fn bits(m: __m256d) -> u32 = _mm256_movemask_pd(m) as u32;
        fn gather_u32_at_i16(base: *const i16, idx: __m256i, m: __m256d) -> __m256i = {
            let mask = low_halves(_mm256_castpd_si256(m));
            _mm256_cvtepu32_epi64(_mm256_mask_i64gather_epi32::<2>(_mm_setzero_si128(), base as *const i32, idx, mask))
        };
        fn gather_f64(src: __m256d, base: *const f64, idx: __m256i, m: __m256d) -> __m256d =
            _mm256_mask_i64gather_pd::<8>(src, base, idx, m);
    }
}

/// [`super::march`] with four lanes.
///
/// # Safety
/// The CPU must have AVX2.
#[target_feature(enable = "avx2")]
pub(in crate::utility) unsafe fn march<const GRAD: bool>(
    args: &super::MarchArgs,
    d: &[nalgebra::Vector3<f64>],
    out: &mut [crate::utility::RayResult],
) {
    super::march::<Avx2, GRAD>(args, d, out)
}

/// [`super::march_transmittance`] with four lanes.
///
/// # Safety
/// The CPU must have AVX2.
#[target_feature(enable = "avx2")]
pub(in crate::utility) unsafe fn march_transmittance<const GRAD: bool>(
    args: &super::MarchArgs,
    d: &[nalgebra::Vector3<f64>],
    spans: &[Option<crate::utility::SampleSpan>],
    runs: &mut crate::utility::TransmittanceRuns,
) {
    super::march_transmittance::<Avx2, GRAD>(args, d, spans, runs)
}

/// True when this CPU can run [`march`].
pub(in crate::utility) fn available() -> bool {
    is_x86_feature_detected!("avx2")
}
