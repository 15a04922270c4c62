//! The f16 GEMV on NEON: per 16 columns of a row, two 128-bit loads of halves, four `FCVTL` /
//! `FCVTL2` into f32 and four FMAs into two accumulators, against `x` loaded once for the
//! four far-apart rows the GEMV skeleton streams at once (eight independent FMA chains, what
//! a core with two FMA pipes of four cycles' latency needs). The product `w * x` is exact in
//! the FMA, so only the association of the sum differs from the portable twin.
//!
//! On paper the conversion is no bottleneck here (unlike x86's single F16C port): `FCVTL`
//! issues on both SIMD pipes of a Cortex-A76/A78, one per four weights, beside one FMA per
//! four weights; a row of a paper-size GEMV is bound by the bytes it streams.

use core::arch::aarch64::*;

use half::f16;

use super::{reduce, widen};
use crate::kernels::gemv::RowKernel;
use crate::kernels::matrix::Matrix;

/// The f16 GEMV and GEMM (`f16_gemm.rs`) on NEON.
pub(crate) struct F16Neon;

/// Columns per loop turn.
const BLOCK: usize = 16;

impl RowKernel<f16> for F16Neon {
    const BLOCK: usize = BLOCK;
    const STREAMED: bool = true;
    type X<'x> = &'x [f32];

    unsafe fn with_x<R>(
        _: &Matrix<'_, f16>,
        x: &[f32],
        _: usize,
        f: impl FnOnce(&&[f32]) -> R,
    ) -> R {
        f(&x)
    }

    #[allow(clippy::needless_range_loop)]
    #[inline]
    #[target_feature(enable = "neon")]
    unsafe fn rows<const N: usize>(
        m: &Matrix<'_, f16>,
        main: usize,
        first: usize,
        stride: usize,
        x: &&[f32],
    ) -> [f32; N] {
        let (w, cols) = (m.data, m.cols);
        let wp = w.as_ptr() as *const u16;
        let xp = x.as_ptr();
        let mut ptr = [wp; N];
        let mut acc = [[vdupq_n_f32(0.0); 2]; N];
        // SAFETY: row `first + k * stride` (k < N) is inside `w` and `x` has `cols` values
        // (the caller's contract); column offsets stay below `main <= cols`.
        unsafe {
            for (k, p) in ptr.iter_mut().enumerate() {
                *p = wp.add((first + k * stride) * cols);
            }
            let mut c = 0;
            while c < main {
                let xv = [
                    vld1q_f32(xp.add(c)),
                    vld1q_f32(xp.add(c + 4)),
                    vld1q_f32(xp.add(c + 8)),
                    vld1q_f32(xp.add(c + 12)),
                ];
                for k in 0..N {
                    let q = ptr[k].add(c);
                    let (h0, h1) = (vld1q_u16(q), vld1q_u16(q.add(8)));
                    let ([w0, w1], [w2, w3]) = (widen(h0), widen(h1));
                    acc[k][0] = vfmaq_f32(acc[k][0], w0, xv[0]);
                    acc[k][1] = vfmaq_f32(acc[k][1], w1, xv[1]);
                    acc[k][0] = vfmaq_f32(acc[k][0], w2, xv[2]);
                    acc[k][1] = vfmaq_f32(acc[k][1], w3, xv[3]);
                }
                c += BLOCK;
            }
        }
        let mut sums = [0f32; N];
        for (k, s) in sums.iter_mut().enumerate() {
            let r = first + k * stride;
            *s = reduce(acc[k][0], acc[k][1])
                + tail(&w[r * cols + main..(r + 1) * cols], &x[main..]);
        }
        sums
    }
}

/// `sum w[c] x[c]` of a row's last columns (fewer than a block), in order.
#[inline]
pub(super) fn tail(w: &[f16], x: &[f32]) -> f32 {
    w.iter().zip(x).map(|(a, b)| a.to_f32() * b).sum()
}
