//! The attention skeletons: the scores of several queries against a block of tokens (the
//! shape check, the fallback and the GEMM's tile driver once; a [`ScoreKernel`] supplies a
//! tile's dot products), and the kernel type of the online softmax's pooling of a block of
//! tokens (each kernel a single pass, nothing to share).

use super::gemm::{drive, Tiles};
use super::portable::{self, dot_f32, Portable};

/// One target's score tile.
pub(crate) trait ScoreKernel {
    /// `a_i . b_j` for the `k`-long rows `i0..i0 + M` of `a` and `j0..j0 + N` of `b`, as
    /// `out[i][j]`. Every score is formed the same way whatever the tile, so a score does not
    /// depend on how the tokens were blocked.
    ///
    /// # Safety
    /// The kernel's target is available; the rows are inside `a` and `b`.
    unsafe fn tile<const M: usize, const N: usize>(
        a: &[f32],
        b: &[f32],
        k: usize,
        i0: usize,
        j0: usize,
    ) -> [[f32; N]; M];
}

/// The portable twin: each score one portable dot product.
impl ScoreKernel for Portable {
    unsafe fn tile<const M: usize, const N: usize>(
        a: &[f32],
        b: &[f32],
        k: usize,
        i0: usize,
        j0: usize,
    ) -> [[f32; N]; M] {
        core::array::from_fn(|i| {
            let ai = &a[(i0 + i) * k..(i0 + i + 1) * k];
            core::array::from_fn(|j| dot_f32(ai, &b[(j0 + j) * k..(j0 + j + 1) * k]))
        })
    }
}

/// One target's pooling: for each token t in turn, `g = s[t] * g + w[t] * b_t` (a missing
/// `s[t]` is 1) over the `g.len()`-long rows of `b`, the same arithmetic per element as one
/// scale-and-add per token.
pub(crate) type Pool = unsafe fn(&mut [f32], &[f32], &[f32], &[f32]);

/// A score matrix in flight.
struct Scores<'a, K> {
    a: &'a [f32],
    b: &'a [f32],
    k: usize,
    n: usize,
    out: &'a mut [f32],
    kernel: core::marker::PhantomData<K>,
}

impl<K: ScoreKernel> Tiles for Scores<'_, K> {
    #[inline(always)]
    unsafe fn tile<const R: usize, const V: usize>(&mut self, i0: usize, j0: usize) {
        // SAFETY: the tile is inside the checked shapes (the driver's contract).
        let s = unsafe { K::tile::<R, V>(self.a, self.b, self.k, i0, j0) };
        for (i, row) in s.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                self.out[(i0 + i) * self.n + j0 + j] = *v;
            }
        }
    }
}

/// `out[i * n + j] = a_i . b_j` for the `k`-long rows of `a` (m of them) and `b` (n).
///
/// A SIMD kernel's table entry is a `target_feature` function of its own that calls this
/// (inlined there, with the tile driver): a score tile is a few dozen FMAs (SAP's `k` is the
/// query/key width), too little to pay a call per tile.
///
/// # Safety
/// `K`'s target is available.
#[inline(always)]
pub(crate) unsafe fn scores<K: ScoreKernel>(a: &[f32], b: &[f32], k: usize, out: &mut [f32]) {
    if k == 0 {
        return;
    }
    let (m, n) = (a.len() / k, b.len() / k);
    if !matches!(m.checked_mul(n), Some(mn) if mn <= out.len()) {
        return portable::scores(a, b, k, out);
    }
    let mut s = Scores::<K> {
        a,
        b,
        k,
        n,
        out,
        kernel: core::marker::PhantomData,
    };
    // SAFETY: rows below m of `a` and below n of `b`, outputs below m * n <= out.len()
    // (checked above); the target is there (our contract).
    unsafe { drive(&mut s, m, n) };
}
