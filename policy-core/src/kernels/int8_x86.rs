//! Int8-weight GEMV and GEMM for x86-64 (AVX2 + FMA), the twins of `int8_portable`.
//!
//! Each group of eight weights is sign-extended (`vpmovsxbd`, straight from memory) and
//! converted (`vcvtdq2ps`) exactly to f32, then FMA'd against f32 activations: the products are
//! the portable kernel's, only the association of the sum differs. The row scale multiplies
//! the finished sum, as in the portable kernel. Half the bytes of f16 per weight, and no F16C
//! conversion on the one port it has; like the f16 GEMV, four far-apart rows stream at once.

use core::arch::x86_64::*;

use super::int8_portable::{self, finish};
use super::int8_rows::{self, Rows, STREAMS};
use super::x86::hsum;

/// Columns per iteration: four groups of eight, two accumulators per row.
const BLOCK: usize = 32;
/// Prefetch distance in bytes ahead of each row stream.
const PREFETCH: usize = 512;

/// Eight int8 weights at `q`, exactly as f32.
///
/// # Safety
/// AVX2 is available and 8 bytes at `q` are readable.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn widen8(q: *const i8) -> __m256 {
    // SAFETY: the caller's contract.
    unsafe { _mm256_cvtepi32_ps(_mm256_cvtepi8_epi32(_mm_loadl_epi64(q as *const __m128i))) }
}

/// The dot products of `N` rows (`first + k * stride`) with `x`, scaled and biased into `y`.
///
/// # Safety
/// The features are available; each listed row is inside `q` (rows of `cols`) and `y`, and
/// `x` has `cols` values; `main <= cols` is a multiple of 32.
#[allow(clippy::too_many_arguments)]
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn rows_at_once<const N: usize>(
    q: &[i8],
    scales: &[f32],
    cols: usize,
    main: usize,
    first: usize,
    stride: usize,
    x: &[f32],
    bias: &[f32],
    y: &mut [f32],
) {
    // SAFETY: rows and columns as the caller promised; prefetch addresses are built with
    // `wrapping_add` and never dereferenced.
    unsafe {
        let ptr: [*const i8; N] =
            core::array::from_fn(|k| q.as_ptr().add((first + k * stride) * cols));
        let xp = x.as_ptr();
        let mut acc = [[_mm256_setzero_ps(); 2]; N];
        let mut c = 0;
        while c < main {
            let xv: [__m256; 4] = core::array::from_fn(|k| _mm256_loadu_ps(xp.add(c + 8 * k)));
            for k in 0..N {
                let p = ptr[k].add(c);
                _mm_prefetch(p.wrapping_add(PREFETCH), _MM_HINT_T0);
                acc[k][0] = _mm256_fmadd_ps(widen8(p), xv[0], acc[k][0]);
                acc[k][1] = _mm256_fmadd_ps(widen8(p.add(8)), xv[1], acc[k][1]);
                acc[k][0] = _mm256_fmadd_ps(widen8(p.add(16)), xv[2], acc[k][0]);
                acc[k][1] = _mm256_fmadd_ps(widen8(p.add(24)), xv[3], acc[k][1]);
            }
            c += BLOCK;
        }
        for (k, a) in acc.iter().enumerate() {
            let r = first + k * stride;
            let row = &q[r * cols + main..(r + 1) * cols];
            let sum = hsum(_mm256_add_ps(a[0], a[1])) + int8_portable::dot_i8(row, &x[main..]);
            y[r] = finish(sum, r, scales, bias);
        }
    }
}

/// [`int8_portable::gemv_i8`], falling back to it where the shapes do not fit the slices.
///
/// # Safety
/// AVX2 and FMA are available.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn gemv_i8(
    q: &[i8],
    scales: &[f32],
    rows: usize,
    cols: usize,
    x: &[f32],
    bias: &[f32],
    y: &mut [f32],
) {
    let (streams, single): (Rows, Rows) = (rows_at_once::<STREAMS>, rows_at_once::<1>);
    // SAFETY: the features are there (our contract); `int8_rows::gemv` checks the shapes
    // that `rows_at_once` relies on.
    unsafe { int8_rows::gemv(q, scales, rows, cols, x, bias, y, BLOCK, streams, single) }
}

/// One row against `V` vectors: each group of weights is widened once and used `V` times.
///
/// # Safety
/// The features are available; row `r` is inside `q`, vectors `v0..v0 + V` inside `x`, and
/// every `y[v * ldy + r]` written inside `y`.
#[allow(clippy::too_many_arguments)]
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn tile<const V: usize>(
    q: &[i8],
    scales: &[f32],
    cols: usize,
    r: usize,
    x: &[f32],
    v0: usize,
    bias: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
    let main = cols / 8 * 8;
    let mut acc = [_mm256_setzero_ps(); V];
    // SAFETY: the caller's contract; `c + 8 <= main <= cols`.
    unsafe {
        let (qp, xp) = (q.as_ptr().add(r * cols), x.as_ptr());
        let mut c = 0;
        while c < main {
            let w = widen8(qp.add(c));
            for (j, a) in acc.iter_mut().enumerate() {
                *a = _mm256_fmadd_ps(w, _mm256_loadu_ps(xp.add((v0 + j) * cols + c)), *a);
            }
            c += 8;
        }
    }
    let row = &q[r * cols + main..(r + 1) * cols];
    for (j, a) in acc.iter().enumerate() {
        let v = v0 + j;
        let sum = hsum(*a) + int8_portable::dot_i8(row, &x[v * cols + main..(v + 1) * cols]);
        y[v * ldy + r] = finish(sum, r, scales, bias);
    }
}

/// [`int8_portable::gemm_i8`], falling back to it where the shapes do not fit the slices.
///
/// # Safety
/// AVX2 and FMA are available.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn gemm_i8(
    q: &[i8],
    scales: &[f32],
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
    if cols == 0 || !fits(rows, cols, q.len()) || !fits(n, cols, x.len()) || !y_fits {
        return int8_portable::gemm_i8(q, scales, rows, cols, x, n, bias, y, ldy);
    }
    // SAFETY (every call): rows below `rows` and vectors below `n` lie inside `q` and `x`
    // (checked above), and `y[v * ldy + r] <= (n - 1) * ldy + rows - 1 < y.len()`.
    for r in 0..rows {
        let mut v = 0;
        while v + 4 <= n {
            unsafe { tile::<4>(q, scales, cols, r, x, v, bias, y, ldy) };
            v += 4;
        }
        while v < n {
            unsafe { tile::<1>(q, scales, cols, r, x, v, bias, y, ldy) };
            v += 1;
        }
    }
}
