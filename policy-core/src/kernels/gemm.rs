//! The GEMM skeleton, one matrix against `n` vectors (`y[v * ldy + r] = finish(W_r . x_v)`),
//! for every weight type and target, and the tile driver it shares with the attention
//! scores: the clamping, the shape check and the portable fallback are here once ([`gemm`]),
//! then a [`GemmKernel`] fills the outputs: [`Tiled`], the walk over 2 x 4 tiles, where a
//! [`TileKernel`] supplies only a tile's sums, or `ByRows`, one GEMV per vector.
//!
//! A tile's shape never changes a sum: each output is one row against one vector, its
//! columns in the kernel's order, whatever tile it was computed in.

use core::marker::PhantomData;

use super::gemv::{gemv, RowKernel};
use super::gemv::{Dot, Dots};
use super::matrix::{Matrix, Weight};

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

/// A kernel whose every output is one `D::dot` (the portable twin, the f32 kernels).
impl<W: Weight, D: Dot<W>> TileKernel<W> for Dots<D> {
    unsafe fn tile<const R: usize, const V: usize>(
        m: &Matrix<'_, W>,
        r0: usize,
        x: &[f32],
        v0: usize,
    ) -> [[f32; V]; R] {
        let c = m.cols;
        core::array::from_fn(|i| {
            let row = m.row(r0 + i);
            // SAFETY: the target is there (our contract).
            core::array::from_fn(|j| unsafe { D::dot(row, &x[(v0 + j) * c..(v0 + j + 1) * c]) })
        })
    }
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

/// A GEMM's arguments: `y[v * ldy + r] = finish(W_r . x_v)` for the `n` vectors of `x`.
pub(crate) struct Gemm<'a, 'o, W> {
    m: Matrix<'a, W>,
    x: &'a [f32],
    n: usize,
    bias: &'a [f32],
    y: &'o mut [f32],
    ldy: usize,
}

/// How a GEMM's outputs are computed once the skeleton ([`gemm`]) has checked its shapes.
pub(crate) trait GemmKernel<W: Weight> {
    /// Fills every `y[v * ldy + r]`.
    ///
    /// # Safety
    /// The kernel's target is available; `m.cols > 0`; `m` holds its rows, `x` its `n`
    /// vectors and `y` every `y[v * ldy + r]` (`fits`).
    unsafe fn run(g: Gemm<'_, '_, W>);
}

/// Tile by tile through the tile kernel `K`.
pub(crate) struct Tiled<K>(PhantomData<K>);

impl<W: Weight, K: TileKernel<W>> GemmKernel<W> for Tiled<K> {
    unsafe fn run(mut g: Gemm<'_, '_, W>) {
        let (rows, n) = (g.m.rows, g.n);
        // (With `ldy < rows` the vectors' outputs overlap in `y`; still in bounds, later ones
        // win.)
        // SAFETY: rows below `rows` and vectors below `n` lie inside `m` and `x`, and every
        // `y[v * ldy + r] <= (n - 1) * ldy + rows - 1 < y.len()` (our contract); so is the
        // target.
        unsafe { drive(&mut (&mut g, PhantomData::<K>), rows, n) };
    }
}

/// A GEMM in flight: the kernel `K`'s tiles finished into `y`.
impl<W: Weight, K: TileKernel<W>> Tiles for (&mut Gemm<'_, '_, W>, PhantomData<K>) {
    unsafe fn tile<const R: usize, const V: usize>(&mut self, r0: usize, v0: usize) {
        let g = &mut *self.0;
        // SAFETY: the tile is inside the checked shapes (the driver's contract).
        let sums = unsafe { K::tile::<R, V>(&g.m, r0, g.x, v0) };
        for (i, row) in sums.iter().enumerate() {
            let r = r0 + i;
            for (j, s) in row.iter().enumerate() {
                g.y[(v0 + j) * g.ldy + r] = W::finish(&g.m, r, *s, g.bias);
            }
        }
    }
}

/// One GEMV per vector through the row kernel `K`: for kernels that prepare `x` per call
/// (the integer kernels quantise each vector with its own scale), so each vector's outputs
/// are exactly its GEMV's.
pub(crate) struct ByRows<K>(PhantomData<K>);

impl<W: Weight, K: RowKernel<W>> GemmKernel<W> for ByRows<K> {
    unsafe fn run(g: Gemm<'_, '_, W>) {
        let (m, cols) = (&g.m, g.m.cols);
        for v in 0..g.n {
            let y = &mut g.y[v * g.ldy..v * g.ldy + m.rows];
            // SAFETY: the target is there (our contract); `gemv` checks its own shapes.
            unsafe { gemv::<W, K>(m, &g.x[v * cols..(v + 1) * cols], g.bias, y) };
        }
    }
}

/// Whether `m` holds its rows, `x` its `n` vectors and `y` every `y[v * ldy + r]` (no
/// overflow): what the kernels' unchecked shapes rely on.
fn fits<W>(g: &Gemm<'_, '_, W>) -> bool {
    let m = &g.m;
    let holds_x = g.n.checked_mul(m.cols).is_some_and(|p| p <= g.x.len());
    let last =
        g.n.checked_sub(1)
            .and_then(|k| k.checked_mul(g.ldy))
            .and_then(|k| k.checked_add(m.rows));
    let holds_y = g.n == 0 || last.is_some_and(|l| l <= g.y.len());
    m.holds_rows() && holds_x && holds_y
}

/// `y[v * ldy + r] = finish(W_r . x_v)` for the `n` vectors laid one after the other in `x`
/// (each `cols` long), as far as `y` reaches: the skeleton of every GEMM, its shapes checked
/// here once (no columns: `y` keeps its values, as it always has; shapes that do not fit
/// the slices: the portable fallback), its outputs `K`'s.
///
/// # Safety
/// `K`'s target is available.
pub(crate) unsafe fn gemm<W: Weight, K: GemmKernel<W>>(
    m: &Matrix<'_, W>,
    x: &[f32],
    n: usize,
    bias: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
    let g = Gemm {
        m: *m,
        x,
        n,
        bias,
        y,
        ldy,
    };
    if m.cols == 0 {
        return;
    }
    if !fits(&g) {
        return portable_tiles(g);
    }
    // SAFETY: the shapes fit (checked above); the target is there (our contract).
    unsafe { K::run(g) }
}

/// The fallback where the shapes do not fit the slices: each output `W::dot`'s, row by row,
/// as far as the weights, `x` and `y` reach.
fn portable_tiles<W: Weight>(g: Gemm<'_, '_, W>) {
    let m = &g.m;
    for (r, row) in m.data.chunks_exact(m.cols).take(m.rows).enumerate() {
        for (v, xv) in g.x.chunks_exact(m.cols).take(g.n).enumerate() {
            if let Some(o) = g.y.get_mut(v * g.ldy + r) {
                *o = W::finish(m, r, W::dot(row, xv), g.bias);
            }
        }
    }
}
