//! One f16 matrix against a few f32 vectors on NEON: each group of eight weights of a row is
//! widened once (`FCVTL` / `FCVTL2`) and used for every vector of the tile (the projectors
//! that apply a small matrix to every token, CAP's value projection).

use core::arch::aarch64::*;

use half::f16;

use super::f16_gemv::{tail, F16Neon};
use super::{reduce, widen};
use crate::kernels::gemm::TileKernel;
use crate::kernels::matrix::Matrix;

impl TileKernel<f16> for F16Neon {
    #[allow(clippy::needless_range_loop)]
    #[inline]
    #[target_feature(enable = "neon")]
    unsafe fn tile<const R: usize, const V: usize>(
        m: &Matrix<'_, f16>,
        r0: usize,
        x: &[f32],
        v0: usize,
    ) -> [[f32; V]; R] {
        let cols = m.cols;
        let main = cols / 8 * 8;
        let (wp, xp) = (m.data.as_ptr() as *const u16, x.as_ptr());
        // Two accumulators per output (the low and high four columns of each group), so every
        // output is formed the same way whatever the tile's shape.
        let mut acc = [[[vdupq_n_f32(0.0); 2]; V]; R];
        // SAFETY: rows r0..r0+R and vectors v0..v0+V are inside `m` and `x` (the caller's
        // contract), and `c + 8 <= main <= cols`.
        unsafe {
            let mut c = 0;
            while c < main {
                let mut wv = [[vdupq_n_f32(0.0); 2]; R];
                for i in 0..R {
                    let h = vld1q_u16(wp.add((r0 + i) * cols + c));
                    wv[i] = widen(h);
                }
                for j in 0..V {
                    let q = xp.add((v0 + j) * cols + c);
                    let (lo, hi) = (vld1q_f32(q), vld1q_f32(q.add(4)));
                    for i in 0..R {
                        acc[i][j][0] = vfmaq_f32(acc[i][j][0], wv[i][0], lo);
                        acc[i][j][1] = vfmaq_f32(acc[i][j][1], wv[i][1], hi);
                    }
                }
                c += 8;
            }
        }
        let mut out = [[0f32; V]; R];
        for i in 0..R {
            let row = m.row(r0 + i);
            for j in 0..V {
                let v = v0 + j;
                let xv = &x[v * cols + main..(v + 1) * cols];
                out[i][j] = reduce(acc[i][j][0], acc[i][j][1]) + tail(&row[main..], xv);
            }
        }
        out
    }
}
