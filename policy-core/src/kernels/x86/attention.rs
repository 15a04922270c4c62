//! AVX2 + FMA kernels for attention over a block of tokens: the scores of several query rows
//! against several tokens at once (each load feeds several FMAs), and the weighted pooling of
//! the tokens into an accumulator row (one pass over the row per four tokens).

use core::arch::x86_64::*;

use super::hsum;
use crate::kernels::attention::{self, ScoreKernel};

/// The scores skeleton under AVX2 + FMA, its tiles inlined.
///
/// # Safety
/// AVX2 and FMA are available.
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn scores(a: &[f32], b: &[f32], k: usize, out: &mut [f32]) {
    // SAFETY: the features are on (this function's own), which is the skeleton's contract.
    unsafe { attention::scores::<ScoresAvx2>(a, b, k, out) }
}

/// The score tile on AVX2 + FMA: one accumulator per score, columns in order, the same
/// reduction whatever the tile.
pub(crate) struct ScoresAvx2;

impl ScoreKernel for ScoresAvx2 {
    #[allow(clippy::needless_range_loop)]
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile<const M: usize, const N: usize>(
        a: &[f32],
        b: &[f32],
        k: usize,
        i0: usize,
        j0: usize,
    ) -> [[f32; N]; M] {
        let main = k / 8 * 8;
        let (ap, bp) = (a.as_ptr(), b.as_ptr());
        let mut acc = [[_mm256_setzero_ps(); N]; M];
        let mut c = 0;
        // SAFETY: rows i0..i0+M of `a` and j0..j0+N of `b` are inside the slices (the
        // caller's contract) and `c + 8 <= main <= k`.
        unsafe {
            while c < main {
                let av: [__m256; M] =
                    core::array::from_fn(|i| _mm256_loadu_ps(ap.add((i0 + i) * k + c)));
                for j in 0..N {
                    let bv = _mm256_loadu_ps(bp.add((j0 + j) * k + c));
                    for i in 0..M {
                        acc[i][j] = _mm256_fmadd_ps(av[i], bv, acc[i][j]);
                    }
                }
                c += 8;
            }
        }
        core::array::from_fn(|i| {
            core::array::from_fn(|j| {
                let (r, q) = (i0 + i, j0 + j);
                let (ar, br) = (&a[r * k..(r + 1) * k], &b[q * k..(q + 1) * k]);
                let mut s = hsum(acc[i][j]);
                for (x, y) in ar[main..].iter().zip(&br[main..]) {
                    s += x * y;
                }
                s
            })
        })
    }
}

/// The pooling kernel (`crate::kernels::attention::Pool`) with the accumulator row kept in registers across the tokens: per
/// element the same operations in the same order as [`super::vector::scale_add`] token by token
/// (`g * s` then a fused `+ w * b`; a factor of 1 is skipped, which is exact).
///
/// # Safety
/// AVX2 and FMA are available.
#[allow(clippy::needless_range_loop)]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn pool(g: &mut [f32], s: &[f32], w: &[f32], b: &[f32]) {
    let k = g.len();
    if k == 0 {
        return;
    }
    let nt = w.len().min(b.len() / k);
    let rescale = s.iter().take(nt).any(|x| *x != 1.0);
    let main = k / 8 * 8;
    let (gp, bp) = (g.as_mut_ptr(), b.as_ptr());
    // Tokens in groups of up to 8, their factors broadcast once per group, not per column.
    let mut t0 = 0;
    while t0 < nt {
        let m = (nt - t0).min(8);
        let wv: [__m256; 8] = core::array::from_fn(|t| _mm256_set1_ps(w[t0 + t.min(m - 1)]));
        let sv: [__m256; 8] =
            core::array::from_fn(|t| _mm256_set1_ps(s.get(t0 + t).copied().unwrap_or(1.0)));
        // SAFETY: offsets into `g` stay below `main <= k = g.len()`; token rows
        // t0 + t < nt lie inside `b` (nt * k <= b.len()).
        unsafe {
            let mut c = 0;
            while c < main {
                let mut acc = _mm256_loadu_ps(gp.add(c));
                for t in 0..m {
                    if rescale {
                        acc = _mm256_mul_ps(acc, sv[t]);
                    }
                    let x = _mm256_loadu_ps(bp.add((t0 + t) * k + c));
                    acc = _mm256_fmadd_ps(wv[t], x, acc);
                }
                _mm256_storeu_ps(gp.add(c), acc);
                c += 8;
            }
        }
        t0 += m;
    }
    // The columns past the last multiple of 8 as `scale_add`'s scalar tail does them.
    for c in main..k {
        let mut x = g[c];
        for (t, wt) in w.iter().enumerate().take(nt) {
            x = s.get(t).copied().unwrap_or(1.0) * x + wt * b[t * k + c];
        }
        g[c] = x;
    }
}
