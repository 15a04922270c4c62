//! Products with f32 weights on AVX2 + FMA: the tensors a precision plan keeps wide (SAP's
//! query and key projections, whose scores feed an exp), and the dot product of two f32
//! vectors. The matrices are small, so each output is one dot product: 16 columns per step
//! into two accumulators, then 8, then the scalar tail.

use core::arch::x86_64::*;

use super::hsum;
use crate::kernels::gemv::Dot;

/// `sum_i a[i] b[i]` over the common length.
///
/// # Safety
/// AVX2 and FMA are available.
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (ap, bp) = (a.as_ptr(), b.as_ptr());
    // SAFETY: every pointer offset stays below `n`, the common length.
    unsafe {
        let mut a0 = _mm256_setzero_ps();
        let mut a1 = _mm256_setzero_ps();
        let mut i = 0;
        while i + 16 <= n {
            a0 = _mm256_fmadd_ps(_mm256_loadu_ps(ap.add(i)), _mm256_loadu_ps(bp.add(i)), a0);
            a1 = _mm256_fmadd_ps(
                _mm256_loadu_ps(ap.add(i + 8)),
                _mm256_loadu_ps(bp.add(i + 8)),
                a1,
            );
            i += 16;
        }
        while i + 8 <= n {
            a0 = _mm256_fmadd_ps(_mm256_loadu_ps(ap.add(i)), _mm256_loadu_ps(bp.add(i)), a0);
            i += 8;
        }
        let mut s = hsum(_mm256_add_ps(a0, a1));
        while i < n {
            s += a[i] * b[i];
            i += 1;
        }
        s
    }
}

/// The f32 GEMV and GEMM on AVX2 + FMA (`Dots<F32Avx2>`): one [`dot`] per output.
pub(crate) struct F32Avx2;

impl Dot<f32> for F32Avx2 {
    #[target_feature(enable = "avx2,fma")]
    unsafe fn dot(w: &[f32], x: &[f32]) -> f32 {
        // SAFETY: the features are on (this function's own).
        unsafe { dot(w, x) }
    }
}
