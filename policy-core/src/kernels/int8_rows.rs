//! The row-block driver of both x86 int8 GEMVs (AVX2 in `int8_x86`, AVX-512F in
//! `int8_avx512`): the shape check with the portable fallback where the shapes do not fit the
//! slices, then `STREAMS` far-apart rows at once (four memory streams keep the prefetchers
//! busy) and the leftover rows one by one. Only the inner kernel differs between the two.

use super::int8_portable;

/// Row blocks streamed at once.
pub(super) const STREAMS: usize = 4;

/// A kernel for `N` rows at once: `(q, scales, cols, main, first, stride, x, bias, y)` writes
/// `y[r]` for the rows `r = first + k * stride`, `k < N`, the columns below `main` by SIMD
/// and the rest by the portable dot.
pub(super) type Rows =
    unsafe fn(&[i8], &[f32], usize, usize, usize, usize, &[f32], &[f32], &mut [f32]);

/// [`int8_portable::gemv_i8`] by `streams` (`STREAMS` rows) and `single` (one row), `block`
/// columns per SIMD iteration.
///
/// # Safety
/// The CPU has the target features of `streams` and `single`, and each is sound for rows
/// inside `q` (rows of `cols`) and `y`, `x` of `cols` values and `main <= cols` a multiple
/// of `block`: all that is left to the caller once this function has checked the shapes.
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn gemv(
    q: &[i8],
    scales: &[f32],
    rows: usize,
    cols: usize,
    x: &[f32],
    bias: &[f32],
    y: &mut [f32],
    block: usize,
    streams: Rows,
    single: Rows,
) {
    let rows = rows.min(y.len());
    let fits = rows.checked_mul(cols).is_some_and(|n| n <= q.len()) && x.len() >= cols;
    if cols == 0 || block == 0 || !fits {
        return int8_portable::gemv_i8(q, scales, rows, cols, x, bias, y);
    }
    let main = cols / block * block;
    let blk = rows / STREAMS;
    // SAFETY (both loops): every listed row is below `rows`, inside `q` and `y` (checked
    // above), `x` has `cols` values, and the features are there (the caller's contract).
    for r in 0..blk {
        unsafe { streams(q, scales, cols, main, r, blk, x, bias, y) };
    }
    for r in blk * STREAMS..rows {
        unsafe { single(q, scales, cols, main, r, 1, x, bias, y) };
    }
}
