//! One f16 matrix against a few f32 vectors (AVX2 + FMA + F16C): each weight is converted
//! once and used for four vectors, which the FMA rate, not the conversion, then bounds. For
//! the projectors that apply a small matrix to every token (LPR, PCA, SAP) and CAP's value
//! projection (one head's block of `W_v` against every query's pooled token).

use super::x86::hsum;
use core::arch::x86_64::*;

use half::f16;

use super::portable;

/// `R` rows against `V` vectors: `y[v * ldy + r]` for rows `r0..r0+R`, vectors `v0..v0+V`.
///
/// # Safety
/// The features are available; the rows are inside `w` (each `cols` long), the vectors inside
/// `x`, and every written index inside `y`.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
#[inline]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn tile<const R: usize, const V: usize>(
    w: &[f16],
    cols: usize,
    r0: usize,
    x: &[f32],
    v0: usize,
    bias: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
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
    for i in 0..R {
        let r = r0 + i;
        let row = &w[r * cols..(r + 1) * cols];
        for j in 0..V {
            let v = v0 + j;
            let xv = &x[v * cols..(v + 1) * cols];
            let tail: f32 = row[main..]
                .iter()
                .zip(&xv[main..])
                .map(|(a, b)| a.to_f32() * b)
                .sum();
            y[v * ldy + r] = hsum(acc[i][j]) + tail + bias.get(r).copied().unwrap_or(0.0);
        }
    }
}

/// [`portable::gemm`].
///
/// # Safety
/// AVX2, FMA and F16C are available.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma,f16c")]
pub(super) unsafe fn gemm(
    w: &[f16],
    rows: usize,
    cols: usize,
    x: &[f32],
    n: usize,
    bias: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
    let fits = |a: usize, b: usize, len: usize| a.checked_mul(b).is_some_and(|p| p <= len);
    let last = n
        .checked_sub(1)
        .and_then(|k| k.checked_mul(ldy))
        .and_then(|k| k.checked_add(rows));
    let y_fits = n == 0 || last.is_some_and(|l| l <= y.len());
    if cols == 0 || !fits(rows, cols, w.len()) || !fits(n, cols, x.len()) || !y_fits {
        return portable::gemm(w, rows, cols, x, n, bias, y, ldy);
    }
    // (With `ldy < rows` the vectors' outputs overlap in `y`; still in bounds, later ones win,
    // as in the portable kernel.)
    // SAFETY (every call): the tiles list rows below `rows` and vectors below `n`, inside `w`
    // and `x` (checked above), and write `y[v * ldy + r] <= (n - 1) * ldy + rows - 1`.
    let mut r = 0;
    while r + 2 <= rows {
        let mut v = 0;
        while v + 4 <= n {
            unsafe { tile::<2, 4>(w, cols, r, x, v, bias, y, ldy) };
            v += 4;
        }
        while v < n {
            unsafe { tile::<2, 1>(w, cols, r, x, v, bias, y, ldy) };
            v += 1;
        }
        r += 2;
    }
    if r < rows {
        let mut v = 0;
        while v + 4 <= n {
            unsafe { tile::<1, 4>(w, cols, r, x, v, bias, y, ldy) };
            v += 4;
        }
        while v < n {
            unsafe { tile::<1, 1>(w, cols, r, x, v, bias, y, ldy) };
            v += 1;
        }
    }
}
