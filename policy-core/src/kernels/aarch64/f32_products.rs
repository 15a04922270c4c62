//! Products with f32 weights on NEON (the tensors a precision plan keeps wide, SAP's query
//! and key projections) and the dot product of two f32 vectors: 16 columns per step into four
//! accumulators, then four, then the scalar tail. The matrices are small, so each output is
//! one dot product.

use core::arch::aarch64::*;

use super::reduce;
use crate::kernels::gemv::Dot;

/// `sum_i a[i] b[i]` over the common length.
///
/// # Safety
/// NEON is available.
#[target_feature(enable = "neon")]
pub(crate) unsafe fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (ap, bp) = (a.as_ptr(), b.as_ptr());
    let mut acc = [vdupq_n_f32(0.0); 4];
    let mut i = 0;
    // SAFETY: every load ends at or before `n`, the common length.
    unsafe {
        while i + 16 <= n {
            for (k, s) in acc.iter_mut().enumerate() {
                let o = i + 4 * k;
                *s = vfmaq_f32(*s, vld1q_f32(ap.add(o)), vld1q_f32(bp.add(o)));
            }
            i += 16;
        }
        while i + 4 <= n {
            acc[0] = vfmaq_f32(acc[0], vld1q_f32(ap.add(i)), vld1q_f32(bp.add(i)));
            i += 4;
        }
    }
    let mut s = reduce(vaddq_f32(acc[0], acc[1]), vaddq_f32(acc[2], acc[3]));
    for (x, y) in a[i..n].iter().zip(&b[i..n]) {
        s += x * y;
    }
    s
}

/// The f32 GEMV and GEMM on NEON (`Dots<F32Neon>`): one [`dot`] per output.
pub(crate) struct F32Neon;

impl Dot<f32> for F32Neon {
    #[target_feature(enable = "neon")]
    unsafe fn dot(w: &[f32], x: &[f32]) -> f32 {
        // SAFETY: the feature is on (this function's own).
        unsafe { dot(w, x) }
    }
}
