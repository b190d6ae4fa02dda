//! `fastmath::silu` on AVX-512 and AVX2 vectors, the same bits as the scalar one, for both
//! kernels ([`super::kernel`], [`super::lanes`]).

use super::fastmath::{EXP_POLY, EXP_POLY_SHORT, LN2_HI, LN2_LO, LOG2E};
use std::arch::x86_64::*;

/// `fastmath::silu` on 16 lanes, the same bits: `floor(y)` in one rounding instruction
/// where `fastmath::exp` truncates and corrects (the same integer for |y| < 2²³), and
/// `p · 2ⁿ` by `vscalefps` where it multiplies by the power of two built from n's bits (both
/// are the exact product, rounded once).
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn silu16(z: __m512) -> __m512 {
    let sign = _mm512_set1_epi32(i32::MIN);
    let x = _mm512_castsi512_ps(_mm512_xor_si512(_mm512_castps_si512(z), sign));
    let x = _mm512_max_ps(x, _mm512_set1_ps(-87.0));
    let x = _mm512_min_ps(x, _mm512_set1_ps(88.0));
    let y = _mm512_add_ps(_mm512_mul_ps(x, _mm512_set1_ps(LOG2E)), _mm512_set1_ps(0.5));
    let nf = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(y);
    let r = _mm512_sub_ps(
        _mm512_sub_ps(x, _mm512_mul_ps(nf, _mm512_set1_ps(LN2_HI))),
        _mm512_mul_ps(nf, _mm512_set1_ps(LN2_LO)),
    );
    let zz = _mm512_mul_ps(r, r);
    let mut p = _mm512_set1_ps(EXP_POLY[0]);
    for c in &EXP_POLY[1..] {
        p = _mm512_add_ps(_mm512_mul_ps(p, r), _mm512_set1_ps(*c));
    }
    let p = _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(p, zz), r), _mm512_set1_ps(1.0));
    let e = _mm512_scalef_ps(p, nf);
    _mm512_div_ps(z, _mm512_add_ps(_mm512_set1_ps(1.0), e))
}

/// `fastmath::silu` on 8 lanes, the same bits (floor as in [`silu16`]).
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(crate) fn silu8(z: __m256) -> __m256 {
    let x = _mm256_xor_ps(z, _mm256_set1_ps(-0.0));
    let x = _mm256_max_ps(x, _mm256_set1_ps(-87.0));
    let x = _mm256_min_ps(x, _mm256_set1_ps(88.0));
    let y = _mm256_add_ps(_mm256_mul_ps(x, _mm256_set1_ps(LOG2E)), _mm256_set1_ps(0.5));
    // floor(y) in one rounding instruction (the integer `fastmath::exp` makes).
    let nf = _mm256_floor_ps(y);
    let n = _mm256_cvttps_epi32(nf);
    let r = _mm256_sub_ps(
        _mm256_sub_ps(x, _mm256_mul_ps(nf, _mm256_set1_ps(LN2_HI))),
        _mm256_mul_ps(nf, _mm256_set1_ps(LN2_LO)),
    );
    let zz = _mm256_mul_ps(r, r);
    let mut p = _mm256_set1_ps(EXP_POLY[0]);
    for c in &EXP_POLY[1..] {
        p = _mm256_add_ps(_mm256_mul_ps(p, r), _mm256_set1_ps(*c));
    }
    let p = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(p, zz), r), _mm256_set1_ps(1.0));
    let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
        n,
        _mm256_set1_epi32(127),
    )));
    let e = _mm256_mul_ps(p, scale);
    _mm256_div_ps(z, _mm256_add_ps(_mm256_set1_ps(1.0), e))
}

/// `fastmath::silu_fma` on 16 lanes, the same bits.
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn silu16_fma(z: __m512) -> __m512 {
    let zc = _mm512_max_ps(z, _mm512_set1_ps(-88.0));
    let zc = _mm512_min_ps(zc, _mm512_set1_ps(87.0));
    let y = _mm512_fmadd_ps(zc, _mm512_set1_ps(-LOG2E), _mm512_set1_ps(0.5));
    let nf = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(y);
    let r = _mm512_fnmsub_ps(nf, _mm512_set1_ps(LN2_HI), zc);
    let r = _mm512_fnmadd_ps(nf, _mm512_set1_ps(LN2_LO), r);
    let rr = _mm512_mul_ps(r, r);
    let mut p = _mm512_set1_ps(EXP_POLY_SHORT[0]);
    for c in &EXP_POLY_SHORT[1..] {
        p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(*c));
    }
    let q = _mm512_add_ps(_mm512_fmadd_ps(p, rr, r), _mm512_set1_ps(1.0));
    let e = _mm512_scalef_ps(q, nf);
    _mm512_div_ps(z, _mm512_add_ps(_mm512_set1_ps(1.0), e))
}

/// `fastmath::silu_fma` on 8 lanes, the same bits.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(crate) fn silu8_fma(z: __m256) -> __m256 {
    let zc = _mm256_max_ps(z, _mm256_set1_ps(-88.0));
    let zc = _mm256_min_ps(zc, _mm256_set1_ps(87.0));
    let y = _mm256_fmadd_ps(zc, _mm256_set1_ps(-LOG2E), _mm256_set1_ps(0.5));
    let nf = _mm256_floor_ps(y);
    let n = _mm256_cvttps_epi32(nf);
    let r = _mm256_fnmsub_ps(nf, _mm256_set1_ps(LN2_HI), zc);
    let r = _mm256_fnmadd_ps(nf, _mm256_set1_ps(LN2_LO), r);
    let rr = _mm256_mul_ps(r, r);
    let mut p = _mm256_set1_ps(EXP_POLY_SHORT[0]);
    for c in &EXP_POLY_SHORT[1..] {
        p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(*c));
    }
    let q = _mm256_add_ps(_mm256_fmadd_ps(p, rr, r), _mm256_set1_ps(1.0));
    let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
        n,
        _mm256_set1_epi32(127),
    )));
    let e = _mm256_mul_ps(q, scale);
    _mm256_div_ps(z, _mm256_add_ps(_mm256_set1_ps(1.0), e))
}

/// Defines a block function for each vector width with `$block!` (a macro taking the name,
/// the target feature, the width and the intrinsics: setzero, set1, loadu, fmadd, storeu and
/// the width's SiLU, then its `silu_fma`): `$n512` for AVX-512, `$n256` for AVX2, so the two kernels' widths are
/// spelt out once.
macro_rules! for_both_widths {
    ($block:ident, $n512:ident, $n256:ident) => {
        $block!(
            $n512,
            "avx512f",
            16,
            _mm512_setzero_ps,
            _mm512_set1_ps,
            _mm512_loadu_ps,
            _mm512_fmadd_ps,
            _mm512_storeu_ps,
            $crate::nn::simd::silu16,
            $crate::nn::simd::silu16_fma
        );
        $block!(
            $n256,
            "avx2,fma",
            8,
            _mm256_setzero_ps,
            _mm256_set1_ps,
            _mm256_loadu_ps,
            _mm256_fmadd_ps,
            _mm256_storeu_ps,
            $crate::nn::simd::silu8,
            $crate::nn::simd::silu8_fma
        );
    };
}
pub(crate) use for_both_widths;
