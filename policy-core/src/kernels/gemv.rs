//! The GEMV skeleton, `y[r] = finish(W_r . x)` for every weight type and target: the
//! clamping and shape check, the portable fallback, the once-per-call preparation of `x`,
//! and the row-block driver are here once; a [`RowKernel`] supplies only the sums of a few
//! rows.

use core::marker::PhantomData;

use super::matrix::{Matrix, Weight};
use super::portable::Portable;

/// Far-apart rows a streamed kernel computes at once: one sequential stream does not reach a
/// core's memory bandwidth, four keep the prefetchers busy.
pub(crate) const STREAMS: usize = 4;

/// One weight type's GEMV inner loop on one target.
pub(crate) trait RowKernel<W: Weight> {
    /// Columns per SIMD step: [`RowKernel::rows`] gets `main = cols / BLOCK * BLOCK` and
    /// does the columns past it itself.
    const BLOCK: usize;
    /// Whether rows come `STREAMS` far-apart at once (`first + k * rows / STREAMS`, the
    /// leftover rows one by one), or one after the other.
    const STREAMED: bool;

    /// `x` as [`RowKernel::rows`] reads it.
    type X<'x>;

    /// Calls `f` with `x` prepared once for all the rows (a copy in another layout, say).
    ///
    /// # Safety
    /// The kernel's target is available; `x` has at least `m.cols` values and `main` is
    /// `m.cols / BLOCK * BLOCK`.
    unsafe fn with_x<R>(
        m: &Matrix<'_, W>,
        x: &[f32],
        main: usize,
        f: impl FnOnce(&Self::X<'_>) -> R,
    ) -> R;

    /// The sums `W_r . x` of the `N` rows `r = first + k * stride`, `k < N`.
    ///
    /// # Safety
    /// The kernel's target is available; `m` holds every listed row; `x` and `main` are
    /// those [`RowKernel::with_x`] was given for `m`.
    unsafe fn rows<const N: usize>(
        m: &Matrix<'_, W>,
        main: usize,
        first: usize,
        stride: usize,
        x: &Self::X<'_>,
    ) -> [f32; N];
}

/// A dot product of rows with `x`: all that a kernel whose every output is one dot product
/// supplies (the portable twin's, [`Weight::dot`]; the f32 kernels', whose matrices are
/// small). [`Dots`] makes it a [`RowKernel`] and a `TileKernel`.
pub(crate) trait Dot<W> {
    /// `sum_c w[c] x[c]` over the common length.
    ///
    /// # Safety
    /// The kernel's target is available.
    unsafe fn dot(w: &[W], x: &[f32]) -> f32;
}

/// The portable twin's: [`Weight::dot`].
impl<W: Weight> Dot<W> for Portable {
    unsafe fn dot(w: &[W], x: &[f32]) -> f32 {
        W::dot(w, x)
    }
}

/// The kernel whose every output is one `D::dot`.
pub(crate) struct Dots<D>(PhantomData<D>);

impl<W: Weight, D: Dot<W>> RowKernel<W> for Dots<D> {
    const BLOCK: usize = 1;
    const STREAMED: bool = false;
    type X<'x> = &'x [f32];

    unsafe fn with_x<R>(_: &Matrix<'_, W>, x: &[f32], _: usize, f: impl FnOnce(&&[f32]) -> R) -> R {
        f(&x)
    }

    unsafe fn rows<const N: usize>(
        m: &Matrix<'_, W>,
        _: usize,
        first: usize,
        stride: usize,
        x: &&[f32],
    ) -> [f32; N] {
        // SAFETY: the target is there (our contract).
        core::array::from_fn(|k| unsafe { D::dot(m.row(first + k * stride), x) })
    }
}

/// `y[r] = finish(W_r . x)` for the rows `y` has room for.
///
/// # Safety
/// `K`'s target is available.
pub(crate) unsafe fn gemv<W: Weight, K: RowKernel<W>>(
    m: &Matrix<'_, W>,
    x: &[f32],
    bias: &[f32],
    y: &mut [f32],
) {
    let m = &Matrix {
        rows: m.rows.min(y.len()),
        ..*m
    };
    if m.cols == 0 {
        for (r, out) in y.iter_mut().enumerate().take(m.rows) {
            *out = W::finish(m, r, W::EMPTY_SUM, bias);
        }
        return;
    }
    if !m.holds_rows() || x.len() < m.cols {
        return portable_rows(m, x, bias, y);
    }
    let main = m.cols / K::BLOCK * K::BLOCK;
    // SAFETY: the target is there (our contract); `m` holds its `rows <= y.len()` rows and
    // `x` has `cols` values (both checked above), so every row listed below is inside `m`
    // and `y`.
    unsafe {
        K::with_x(m, x, main, |xk| {
            let blk = if K::STREAMED { m.rows / STREAMS } else { 0 };
            for r in 0..blk {
                let sums = K::rows::<STREAMS>(m, main, r, blk, xk);
                for (k, s) in sums.into_iter().enumerate() {
                    let row = r + k * blk;
                    y[row] = W::finish(m, row, s, bias);
                }
            }
            for (r, out) in y.iter_mut().enumerate().take(m.rows).skip(blk * STREAMS) {
                let [s] = K::rows::<1>(m, main, r, 1, xk);
                *out = W::finish(m, r, s, bias);
            }
        })
    }
}

/// The portable row loop, and the fallback of every kernel where the shapes do not fit the
/// slices: each row `W::dot`'s, as far as the weights, `x` and `y` reach.
pub(crate) fn portable_rows<W: Weight>(m: &Matrix<'_, W>, x: &[f32], bias: &[f32], y: &mut [f32]) {
    let rows = m.rows.min(y.len());
    for (r, (row, out)) in m
        .data
        .chunks_exact(m.cols.max(1))
        .zip(y.iter_mut())
        .enumerate()
        .take(rows)
    {
        *out = W::finish(m, r, W::dot(row, x), bias);
    }
}
