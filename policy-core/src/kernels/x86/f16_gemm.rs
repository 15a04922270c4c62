//! One f16 matrix against a few f32 vectors (AVX2 + FMA + F16C): each weight is converted
//! once and used for four vectors, which the FMA rate, not the conversion, then bounds. For
//! the projectors that apply a small matrix to every token (LPR, PCA, SAP) and CAP's value
//! projection (one head's block of `W_v` against every query's pooled token).

use core::arch::x86_64::*;

use half::f16;

use super::hsum;
use crate::kernels::gemm::TileKernel;
use crate::kernels::matrix::Matrix;

/// The f16 GEMM tile on AVX2 + FMA + F16C.
pub(crate) struct F16Avx2;

impl TileKernel<f16> for F16Avx2 {
    #[allow(clippy::needless_range_loop)]
    #[inline]
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn tile<const R: usize, const V: usize>(
        m: &Matrix<'_, f16>,
        r0: usize,
        x: &[f32],
        v0: usize,
    ) -> [[f32; V]; R] {
        let (w, cols) = (m.data, m.cols);
        let main = cols / 8 * 8;
        let (wp, xp) = (w.as_ptr() as *const u16, x.as_ptr());
        let mut acc = [[_mm256_setzero_ps(); V]; R];
        let mut c = 0;
        // SAFETY: rows r0..r0+R and vectors v0..v0+V are inside `w` and `x` (the caller's
        // contract), and `c + 8 <= main <= cols`.
        unsafe {
            while c < main {
                let wv: [__m256; R] = core::array::from_fn(|i| {
                    _mm256_cvtph_ps(_mm_loadu_si128(
                        wp.add((r0 + i) * cols + c) as *const __m128i
                    ))
                });
                for j in 0..V {
                    let xv = _mm256_loadu_ps(xp.add((v0 + j) * cols + c));
                    for i in 0..R {
                        acc[i][j] = _mm256_fmadd_ps(wv[i], xv, acc[i][j]);
                    }
                }
                c += 8;
            }
        }
        core::array::from_fn(|i| {
            let row = m.row(r0 + i);
            core::array::from_fn(|j| {
                let v = v0 + j;
                let xv = &x[v * cols..(v + 1) * cols];
                let tail: f32 = row[main..]
                    .iter()
                    .zip(&xv[main..])
                    .map(|(a, b)| a.to_f32() * b)
                    .sum();
                hsum(acc[i][j]) + tail
            })
        })
    }
}
