//! The x86-64 kernels, after ggml's `vec_dot_f16`: F16C converts eight weights at a time,
//! FMA accumulates into independent f32 lanes, one reduction at the end. One file per
//! operation and weight type; each kernel's entry points carry its `target_feature`s, and
//! the table (`super::table`) calls them only where `super::Target` found the features.

pub(crate) mod attention;
pub(crate) mod f16_gemm;
pub(crate) mod f16_gemv;
pub(crate) mod f32_products;
pub(crate) mod int8;
pub(crate) mod int8q;
pub(crate) mod vector;

use core::arch::x86_64::*;

/// The sum of a vector's eight lanes (one reduction, shared by every x86 kernel).
///
/// # Safety
/// AVX2 and FMA are available.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(crate) fn hsum(v: __m256) -> f32 {
    let lo = _mm256_castps256_ps128(v);
    let hi = _mm256_extractf128_ps(v, 1);
    let s = _mm_add_ps(lo, hi);
    let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    let s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 1));
    _mm_cvtss_f32(s)
}
