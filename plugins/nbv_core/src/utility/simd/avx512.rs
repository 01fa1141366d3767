//! Eight lanes with AVX-512F: masks are `__mmask8` bit masks.

use std::arch::x86_64::*;

use super::Lanes;

/// The AVX-512 backend: eight f64 lanes per `__m512d`.
#[derive(Clone, Copy)]
pub(in crate::utility) struct Avx512;

impl Lanes for Avx512 {
    const N: usize = 8;
    type F = __m512d;
    type I = __m512i;
    type M = __mmask8;
    type FA = [f64; 8];
    type IA = [i64; 8];

    super::forward! { "avx512f";
        fn splat(x: f64) -> __m512d = _mm512_set1_pd(x);
        fn load(a: &[f64; 8]) -> __m512d = _mm512_loadu_pd(a.as_ptr());
        fn store(v: __m512d) -> [f64; 8] = {
            let mut a = [0.0; 8];
            _mm512_storeu_pd(a.as_mut_ptr(), v);
            a
        };
        fn add(a: __m512d, b: __m512d) -> __m512d = _mm512_add_pd(a, b);
        fn sub(a: __m512d, b: __m512d) -> __m512d = _mm512_sub_pd(a, b);
        fn mul(a: __m512d, b: __m512d) -> __m512d = _mm512_mul_pd(a, b);
        fn div(a: __m512d, b: __m512d) -> __m512d = _mm512_div_pd(a, b);
        fn min(a: __m512d, b: __m512d) -> __m512d = _mm512_min_pd(a, b);
        fn max(a: __m512d, b: __m512d) -> __m512d = _mm512_max_pd(a, b);
        fn floor(a: __m512d) -> __m512d = _mm512_roundscale_pd::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(a);
        fn round(a: __m512d) -> __m512d =
            _mm512_roundscale_pd::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a);
        fn gt(a: __m512d, b: __m512d) -> __mmask8 = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(a, b);
        fn lt(a: __m512d, b: __m512d) -> __mmask8 = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(a, b);
        fn eq(a: __m512d, b: __m512d) -> __mmask8 = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(a, b);
        fn select(m: __mmask8, yes: __m512d, no: __m512d) -> __m512d = _mm512_mask_blend_pd(m, no, yes);
        fn keep(m: __mmask8, a: __m512d) -> __m512d = _mm512_maskz_mov_pd(m, a);
        fn to_bits(a: __m512d) -> __m512i = _mm512_castpd_si512(a);
        fn from_bits(i: __m512i) -> __m512d = _mm512_castsi512_pd(i);
        fn small_int_to_f64(i: __m512i) -> __m512d = _mm512_cvtepi32_pd(_mm512_cvtepi64_epi32(i));
        fn integral_to_int(a: __m512d) -> __m512i = _mm512_cvtepi32_epi64(_mm512_cvtpd_epi32(a));
        fn splat_i(x: i64) -> __m512i = _mm512_set1_epi64(x);
        fn load_i(a: &[i64; 8]) -> __m512i = _mm512_loadu_si512(a.as_ptr() as *const _);
        fn store_i(v: __m512i) -> [i64; 8] = {
            let mut a = [0; 8];
            _mm512_storeu_si512(a.as_mut_ptr() as *mut _, v);
            a
        };
        fn add_i(a: __m512i, b: __m512i) -> __m512i = _mm512_add_epi64(a, b);
        fn sub_i(a: __m512i, b: __m512i) -> __m512i = _mm512_sub_epi64(a, b);
        fn and_i(a: __m512i, b: __m512i) -> __m512i = _mm512_and_si512(a, b);
        fn or_i(a: __m512i, b: __m512i) -> __m512i = _mm512_or_si512(a, b);
        fn mul_lo32(a: __m512i, b: __m512i) -> __m512i = _mm512_mul_epi32(a, b);
        fn shr16(a: __m512i) -> __m512i = _mm512_srli_epi64::<16>(a);
        fn shr52(a: __m512i) -> __m512i = _mm512_srli_epi64::<52>(a);
        fn shl52(a: __m512i) -> __m512i = _mm512_slli_epi64::<52>(a);
        fn gt_i(a: __m512i, b: __m512i) -> __mmask8 = _mm512_cmpgt_epi64_mask(a, b);
        fn eq_i(a: __m512i, b: __m512i) -> __mmask8 = _mm512_cmpeq_epi64_mask(a, b);
        fn select_i(m: __mmask8, yes: __m512i, no: __m512i) -> __m512i = _mm512_mask_blend_epi64(m, no, yes);
        fn count(acc: __m512i, m: __mmask8) -> __m512i = _mm512_mask_add_epi64(acc, m, acc, _mm512_set1_epi64(1));
        fn all_lanes() -> __mmask8 = 0xFF;
        fn and_m(a: __mmask8, b: __mmask8) -> __mmask8 = a & b;
        fn andnot_m(a: __mmask8, b: __mmask8) -> __mmask8 = !a & b;
        fn or_m(a: __mmask8, b: __mmask8) -> __mmask8 = a | b;
        fn bits(m: __mmask8) -> u32 = m as u32;
        fn gather_u32_at_i16(base: *const i16, idx: __m512i, m: __mmask8) -> __m512i =
            _mm512_cvtepu32_epi64(_mm512_mask_i64gather_epi32::<2>(_mm256_setzero_si256(), m, idx, base as *const i32));
        fn gather_f64(src: __m512d, base: *const f64, idx: __m512i, m: __mmask8) -> __m512d =
            _mm512_mask_i64gather_pd::<8>(src, m, idx, base);
    }
}

/// [`super::march_transmittance`] with eight lanes.
///
/// # Safety
/// The CPU must have AVX-512F.
#[target_feature(enable = "avx512f")]
pub(in crate::utility) unsafe fn march_transmittance<const GRAD: bool>(
    args: &super::MarchArgs,
    d: &[nalgebra::Vector3<f64>],
    spans: &[Option<crate::utility::SampleSpan>],
    runs: &mut crate::utility::TransmittanceRuns,
) {
    super::march_transmittance::<Avx512, GRAD>(args, d, spans, runs)
}

/// True when this CPU can run [`march`].
pub(in crate::utility) fn available() -> bool {
    is_x86_feature_detected!("avx512f")
}

/// [`super::march`] with eight lanes.
///
/// # Safety
/// The CPU must have AVX-512F.
#[target_feature(enable = "avx512f")]
pub(in crate::utility) unsafe fn march<const GRAD: bool>(
    args: &super::MarchArgs,
    d: &[nalgebra::Vector3<f64>],
    out: &mut [crate::utility::RayResult],
) {
    super::march::<Avx512, GRAD>(args, d, out)
}
