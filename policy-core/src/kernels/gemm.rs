//! The GEMM skeleton, one matrix against `n` vectors (`y[v * ldy + r] = finish(W_r . x_v)`),
//! for every weight type and target, and the tile driver it shares with the attention
//! scores: the clamping, the shape check, the portable fallback and the walk over 2 x 4
//! tiles are here once; a [`TileKernel`] supplies only a tile's sums.
//!
//! A tile's shape never changes a sum: each output is one row against one vector, its
//! columns in the kernel's order, whatever tile it was computed in.

#[cfg(any(arm_dsp, target_arch = "aarch64", test))]
use super::gemv::{gemv, RowKernel};
use super::matrix::{Matrix, Weight};
use super::portable::Portable;

/// Rows and vectors per full tile: each weight loaded once for four vectors.
const TILE_ROWS: usize = 2;
const TILE_VECTORS: usize = 4;

/// One weight type's GEMM inner loop on one target.
pub(crate) trait TileKernel<W: Weight> {
    /// The sums `W_r . x_v` of rows `r0..r0 + R` against vectors `v0..v0 + V` (`x_v` the
    /// `cols`-long `v`-th slice of `x`), as `out[i][j]` for row `r0 + i` and vector `v0 + j`.
    ///
    /// # Safety
    /// The kernel's target is available; the rows are inside `m` and the vectors inside `x`.
    unsafe fn tile<const R: usize, const V: usize>(
        m: &Matrix<'_, W>,
        r0: usize,
        x: &[f32],
        v0: usize,
    ) -> [[f32; V]; R];
}

/// The portable twin: each output one [`Weight::dot`].
impl<W: Weight> TileKernel<W> for Portable {
    unsafe fn tile<const R: usize, const V: usize>(
        m: &Matrix<'_, W>,
        r0: usize,
        x: &[f32],
        v0: usize,
    ) -> [[f32; V]; R] {
        dot_tile(m, r0, x, v0, W::dot)
    }
}

/// A tile whose every output is one `dot(W_r, x_v)` (the portable kernels', and the f32 one
/// on x86): the rows and vectors inside `m` and `x`, as [`TileKernel::tile`] requires.
#[inline(always)]
pub(crate) fn dot_tile<W, const R: usize, const V: usize>(
    m: &Matrix<'_, W>,
    r0: usize,
    x: &[f32],
    v0: usize,
    dot: impl Fn(&[W], &[f32]) -> f32,
) -> [[f32; V]; R] {
    let c = m.cols;
    core::array::from_fn(|i| {
        let row = m.row(r0 + i);
        core::array::from_fn(|j| dot(row, &x[(v0 + j) * c..(v0 + j + 1) * c]))
    })
}

/// Something computed tile by tile over `rows x vectors`.
pub(crate) trait Tiles {
    /// Rows `r0..r0 + R` against vectors `v0..v0 + V`.
    ///
    /// # Safety
    /// As the implementor's kernel: its target available, the tile inside the shapes the
    /// implementor was checked against.
    unsafe fn tile<const R: usize, const V: usize>(&mut self, r0: usize, v0: usize);
}

/// Every tile of `rows x vectors`: full 2 x 4 tiles, then the leftover vectors of each row
/// pair one by one, then the last row (if `rows` is odd) the same way.
///
/// Inlined into its caller, so that under a kernel's `target_feature` entry (the scores') the
/// tiles inline too.
///
/// # Safety
/// Every tile inside `rows x vectors` is sound to compute with `t`.
#[inline(always)]
pub(crate) unsafe fn drive<T: Tiles>(t: &mut T, rows: usize, vectors: usize) {
    /// The tiles of rows `r..r + R`.
    ///
    /// # Safety
    /// Those rows are inside the shapes `t` was checked against.
    #[inline(always)]
    unsafe fn row_tiles<T: Tiles, const R: usize>(t: &mut T, r: usize, vectors: usize) {
        let mut v = 0;
        while v + TILE_VECTORS <= vectors {
            // SAFETY: vectors `v..v + 4` are below `vectors`; the rows are our contract.
            unsafe { t.tile::<R, TILE_VECTORS>(r, v) };
            v += TILE_VECTORS;
        }
        while v < vectors {
            // SAFETY: vector `v` is below `vectors`; the rows are our contract.
            unsafe { t.tile::<R, 1>(r, v) };
            v += 1;
        }
    }
    let mut r = 0;
    while r + TILE_ROWS <= rows {
        // SAFETY: rows `r..r + 2` are below `rows`.
        unsafe { row_tiles::<T, TILE_ROWS>(t, r, vectors) };
        r += TILE_ROWS;
    }
    if r < rows {
        // SAFETY: row `r` is below `rows`.
        unsafe { row_tiles::<T, 1>(t, r, vectors) };
    }
}

/// A GEMM in flight: the kernel `K`'s tiles finished into `y`.
struct Gemm<'a, 'o, W, K> {
    m: Matrix<'a, W>,
    x: &'a [f32],
    bias: &'a [f32],
    y: &'o mut [f32],
    ldy: usize,
    kernel: core::marker::PhantomData<K>,
}

impl<W: Weight, K: TileKernel<W>> Tiles for Gemm<'_, '_, W, K> {
    unsafe fn tile<const R: usize, const V: usize>(&mut self, r0: usize, v0: usize) {
        // SAFETY: the tile is inside the checked shapes (the driver's contract).
        let sums = unsafe { K::tile::<R, V>(&self.m, r0, self.x, v0) };
        for (i, row) in sums.iter().enumerate() {
            let r = r0 + i;
            for (j, s) in row.iter().enumerate() {
                self.y[(v0 + j) * self.ldy + r] = W::finish(&self.m, r, *s, self.bias);
            }
        }
    }
}

/// Whether `m` holds its rows, `x` its `n` vectors and `y` every `y[v * ldy + r]` (no
/// overflow): what the kernels' unchecked shapes rely on.
fn fits<W>(m: &Matrix<'_, W>, x_len: usize, n: usize, y_len: usize, ldy: usize) -> bool {
    let holds_x = n.checked_mul(m.cols).is_some_and(|p| p <= x_len);
    let last = n
        .checked_sub(1)
        .and_then(|k| k.checked_mul(ldy))
        .and_then(|k| k.checked_add(m.rows));
    let holds_y = n == 0 || last.is_some_and(|l| l <= y_len);
    m.holds_rows() && holds_x && holds_y
}

/// `y[v * ldy + r] = finish(W_r . x_v)` for the `n` vectors laid one after the other in `x`
/// (each `cols` long), as far as `y` reaches.
///
/// # Safety
/// `K`'s target is available.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm<W: Weight, K: TileKernel<W>>(
    m: &Matrix<'_, W>,
    x: &[f32],
    n: usize,
    bias: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
    if m.cols == 0 {
        return;
    }
    if !fits(m, x.len(), n, y.len(), ldy) {
        return portable_tiles(m, x, n, bias, y, ldy);
    }
    // (With `ldy < rows` the vectors' outputs overlap in `y`; still in bounds, later ones
    // win.)
    let mut g = Gemm::<W, K> {
        m: *m,
        x,
        bias,
        y,
        ldy,
        kernel: core::marker::PhantomData,
    };
    // SAFETY: rows below `rows` and vectors below `n` lie inside `m` and `x`, and every
    // `y[v * ldy + r] <= (n - 1) * ldy + rows - 1 < y.len()` (all checked above); the
    // target is there (our contract).
    unsafe { drive(&mut g, m.rows, n) };
}

/// The GEMM as one GEMV per vector through the row kernel `K`: for kernels that prepare `x`
/// per call (the Cortex-M integer kernels quantise each vector with its own scale), so each
/// vector's outputs are exactly its GEMV's. Same shapes, clamping and fallback as [`gemm`].
///
/// # Safety
/// `K`'s target is available.
#[cfg(any(arm_dsp, target_arch = "aarch64", test))]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm_by_rows<W: Weight, K: RowKernel<W>>(
    m: &Matrix<'_, W>,
    x: &[f32],
    n: usize,
    bias: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
    if m.cols == 0 {
        return;
    }
    if !fits(m, x.len(), n, y.len(), ldy) {
        return portable_tiles(m, x, n, bias, y, ldy);
    }
    for v in 0..n {
        let xv = &x[v * m.cols..(v + 1) * m.cols];
        // SAFETY: the target is there (our contract); `gemv` checks its own shapes.
        unsafe { gemv::<W, K>(m, xv, bias, &mut y[v * ldy..v * ldy + m.rows]) };
    }
}

/// The fallback where the shapes do not fit the slices: each output `W::dot`'s, row by row,
/// as far as the weights, `x` and `y` reach.
fn portable_tiles<W: Weight>(
    m: &Matrix<'_, W>,
    x: &[f32],
    n: usize,
    bias: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
    for (r, row) in m.data.chunks_exact(m.cols).take(m.rows).enumerate() {
        for (v, xv) in x.chunks_exact(m.cols).take(n).enumerate() {
            if let Some(o) = y.get_mut(v * ldy + r) {
                *o = W::finish(m, r, W::dot(row, xv), bias);
            }
        }
    }
}
