//! The activation vector as 15-bit integers, for the int8q GEMVs: the Cortex-M ones
//! (`arm/int8.rs`), the AArch64 ones (`aarch64/int8.rs`, `SDOT` / `SMLAL`), x86's
//! (`x86/int8q.rs`, `vpmaddwd`), and their one driver ([`Int16`]:
//! each kernel supplies its inner loop, [`IntSums`]): `SMLAD` and `VMLADAVA` multiply
//! integers, so `x` is quantised once per
//! GEMV with one scale for the whole vector, `x[c] ~ s * q[c]`, and each row's sum
//! `sum_c w[c] q[c]` is an exact integer. Written once here, in plain Rust, so the on-target
//! check (`on_target_check.rs`) and the host tests can recompute every sum bit for bit.
//!
//! Why 15 bits and not 16 or 8: an int8 x int8 product stream (CMSIS-NN's) would add an error
//! of `s/2 ~ max|x| / 254` per activation, as large as the weights' own rounding; 16-bit
//! activations put it 128 times below. `|q| <= 2^14 - 1` (not `2^15 - 1`) is what keeps a
//! 32-bit accumulator exact: `1024 * 128 * 16383 < 2^31`, so a kernel may sum [`CHUNK`]
//! columns in an `i32` (`SMLAD`, `VMLADAVA` wrap silently) before widening to `i64`, for any
//! int8 weight, -128 included.
//!
//! The error against the f32 product, per row: `|sum_c w[c] (x[c] - s q[c])| <= 0.51 s sum_c
//! |w[c]|` (half a step per activation, plus the rounding of `1 / s`), with `s = max|x| /
//! 16383`: 2^-15 of the largest activation per unit of weight, far below the int8 weights'
//! own rounding. Where an activation is not finite, or the vector is longer than
//! [`MAX_COLS`], the kernels fall back to the f32 products.

use super::gemv::RowKernel;
use super::matrix::Matrix;
use super::portable::dot_i8;

/// The largest `|q|`.
pub(crate) const LEVELS: i32 = (1 << 14) - 1;
/// Columns a kernel may sum in 32 bits: `CHUNK * 128 * LEVELS < 2^31`.
#[cfg(any(arm_dsp, target_arch = "aarch64", target_arch = "x86_64", test))]
pub(crate) const CHUNK: usize = 1024;
/// The longest vector quantised (the paper's CAP K=4 projection takes 3072): the copy lives
/// on the stack of one GEMV call, 8 KiB.
pub(crate) const MAX_COLS: usize = 4096;

/// The stack copy of a quantised `x`, aligned for the DSP kernel's `LDRD`.
#[repr(C, align(8))]
pub(crate) struct QuantisedX(pub [i16; MAX_COLS]);

impl QuantisedX {
    pub const fn new() -> Self {
        QuantisedX([0; MAX_COLS])
    }
}

/// Fills `q[..x.len()]` with `x` as integers and returns the scale `s` (`x[c] ~ s * q[c]`),
/// or `None` (nothing usable written) when `x` holds a non-finite value, is too long for `q`,
/// or is so small that `1 / s` overflows.
pub(crate) fn quantise(x: &[f32], q: &mut [i16]) -> Option<f32> {
    let q = q.get_mut(..x.len())?;
    let mut amax = 0f32;
    for v in x {
        if !v.is_finite() {
            return None;
        }
        amax = amax.max(v.abs());
    }
    if amax == 0.0 {
        q.fill(0);
        return Some(0.0);
    }
    let inv = LEVELS as f32 / amax;
    if !inv.is_finite() {
        return None;
    }
    for (qc, v) in q.iter_mut().zip(x) {
        // Half away from zero; `as` saturates, and `|v * inv| <= LEVELS` up to rounding.
        let r = (v.abs() * inv + 0.5) as i32;
        let r = r.min(LEVELS);
        *qc = if *v < 0.0 { -r as i16 } else { r as i16 };
    }
    Some(amax / LEVELS as f32)
}

/// `sum_c w[c] q[c]`, exactly.
pub(crate) fn dot(w: &[i8], q: &[i16]) -> i64 {
    w.iter()
        .zip(q)
        .map(|(a, b)| i64::from(*a) * i64::from(*b))
        .sum()
}

/// A row's f32 sum from its exact integer one: what every integer kernel returns, so that
/// they all give the same bits (the row scale and bias follow, in `Weight::finish`).
#[inline]
pub(crate) fn to_f32(sum: i64, s: f32) -> f32 {
    sum as f32 * s
}

/// `x` as the integer kernels read it.
pub(crate) enum Activations<'a> {
    /// Quantised: `x[c] ~ scale * q[c]`, `q` in the kernel's order over the main columns.
    Int { q: &'a [i16], scale: f32 },
    /// Not quantisable (a non-finite value, or too long): the f32 products.
    Float(&'a [f32]),
}

/// Calls `f` with `x` quantised on the stack (`arrange` then puts it in the kernel's order),
/// or, where it cannot be, as it is.
#[inline(always)]
pub(crate) fn with_quantised<R>(
    x: &[f32],
    arrange: impl FnOnce(&mut [i16]),
    f: impl FnOnce(&Activations<'_>) -> R,
) -> R {
    let mut buf = QuantisedX::new();
    match quantise(x, &mut buf.0) {
        Some(scale) => {
            let q = &mut buf.0[..x.len()];
            arrange(q);
            f(&Activations::Int { q, scale })
        }
        None => f(&Activations::Float(x)),
    }
}

/// What an integer kernel supplies: its inner loop over four rows, and the order it wants
/// `x` in. [`Int16`] makes it a [`RowKernel`]; the quantisation, the chunking into 32-bit
/// sums, the leftover rows and columns and the fallback to f32 are written once there.
#[cfg(any(arm_dsp, target_arch = "aarch64", target_arch = "x86_64"))]
pub(crate) trait IntSums {
    /// Columns per loop turn of [`IntSums::sums4`].
    const BLOCK: usize;

    /// Puts the quantised main columns (a whole number of blocks) in the order `sums4` reads
    /// them; as they are by default.
    fn arrange(_q: &mut [i16]) {}

    /// The 32-bit sums of `len` columns of the four rows at `rows` against `q` (in the
    /// kernel's order, from a block's start).
    ///
    /// # Safety
    /// The kernel's target is available; the four rows' `len` bytes and `q`'s `len` values
    /// are readable, the rows equally spaced (as [`Int16`] lists them); `q` starts a
    /// [`QuantisedX`] plus a multiple of the block; `len` is a positive multiple of the
    /// block, at most [`CHUNK`].
    unsafe fn sums4(rows: [*const i8; 4], q: *const i16, len: usize) -> [i32; 4];

    /// `sum w[c] x[c]` over a row's main columns, `q` in the kernel's order, exactly: the
    /// rows not in a group of four. [`dot`] by default.
    fn leftover(w: &[i8], q: &[i16]) -> i64 {
        dot(w, q)
    }
}

/// The int8 GEMV of the integer kernel `K`: `x` quantised once per call (then arranged for
/// `K`), four far-apart rows in [`CHUNK`]s of the main columns through `K::sums4`, widened
/// to `i64` and summed; the columns past `main`, and rows not in a group of four, exactly in
/// plain Rust. The f32 products where `x` was not quantised.
#[cfg(any(arm_dsp, target_arch = "aarch64", target_arch = "x86_64"))]
pub(crate) struct Int16<K>(core::marker::PhantomData<K>);

#[cfg(any(arm_dsp, target_arch = "aarch64", target_arch = "x86_64"))]
impl<K: IntSums> RowKernel<i8> for Int16<K> {
    const BLOCK: usize = K::BLOCK;
    const STREAMED: bool = true;
    type X<'x> = Activations<'x>;

    unsafe fn with_x<R>(
        m: &Matrix<'_, i8>,
        x: &[f32],
        main: usize,
        f: impl FnOnce(&Activations<'_>) -> R,
    ) -> R {
        with_quantised(&x[..m.cols], |q| K::arrange(&mut q[..main]), f)
    }

    #[inline(always)]
    unsafe fn rows<const N: usize>(
        m: &Matrix<'_, i8>,
        main: usize,
        first: usize,
        stride: usize,
        x: &Activations<'_>,
    ) -> [f32; N] {
        let cols = m.cols;
        let row = |k: usize| m.row(first + k * stride);
        let (q, scale) = match x {
            Activations::Int { q, scale } => (*q, *scale),
            Activations::Float(x) => return core::array::from_fn(|k| dot_i8(row(k), x)),
        };
        let mut sums = [0i64; N];
        if N == 4 && main > 0 && main <= CHUNK {
            // One chunk (every row up to 1024 wide): its 32-bit sums are the rows' sums, no
            // 64-bit running totals to keep (a Cortex-M spills them around the loop).
            let at = |k: usize| m.data.as_ptr().wrapping_add((first + k * stride) * cols);
            // SAFETY: the target is there and the four rows are inside `m` (our contract); `q`
            // holds `cols >= main` values, so each row's columns `0..main` and `q[..main]`
            // exist; `main` is a positive multiple of the block (`main` is), at most `CHUNK`.
            let s = unsafe { K::sums4([at(0), at(1), at(2), at(3)], q.as_ptr(), main) };
            for (t, v) in sums.iter_mut().zip(s) {
                *t = i64::from(v);
            }
        } else if N == 4 {
            let mut c0 = 0;
            while c0 < main {
                let len = CHUNK.min(main - c0);
                let at = |k: usize| {
                    m.data
                        .as_ptr()
                        .wrapping_add((first + k * stride) * cols + c0)
                };
                // SAFETY: the target is there and the four rows are inside `m` (our
                // contract); `q` holds `cols >= main` values, so each row's columns `c0..c0 +
                // len` and `q[c0..c0 + len]` exist; `len` is a positive multiple of the block
                // (`main` and `CHUNK` are), at most `CHUNK`.
                let s = unsafe { K::sums4([at(0), at(1), at(2), at(3)], q.as_ptr().add(c0), len) };
                for (t, v) in sums.iter_mut().zip(s) {
                    *t += i64::from(v);
                }
                c0 += len;
            }
        } else {
            for (k, t) in sums.iter_mut().enumerate() {
                *t = K::leftover(&row(k)[..main], &q[..main]);
            }
        }
        // Most rows have no columns past the blocks: skip the tails' setup, ~60 instructions a
        // group of four on a Cortex-M.
        if main < cols {
            for (k, t) in sums.iter_mut().enumerate() {
                *t += dot(&row(k)[main..], &q[main..cols]);
            }
        }
        sums.map(|s| to_f32(s, scale))
    }
}

/// The portable twin of the integer kernels: the same quantised `x`, each row's sum in
/// plain Rust. The int8q table's last resort (`table::INT8_Q15`: a core without SIMD runs it), and what the
/// check (`int8_check.rs`) compares every integer kernel with.
pub(crate) struct Int16Portable;

impl RowKernel<i8> for Int16Portable {
    const BLOCK: usize = 1;
    const STREAMED: bool = false;
    type X<'x> = Activations<'x>;

    unsafe fn with_x<R>(
        m: &Matrix<'_, i8>,
        x: &[f32],
        _: usize,
        f: impl FnOnce(&Activations<'_>) -> R,
    ) -> R {
        with_quantised(&x[..m.cols], |_| {}, f)
    }

    unsafe fn rows<const N: usize>(
        m: &Matrix<'_, i8>,
        _: usize,
        first: usize,
        stride: usize,
        x: &Activations<'_>,
    ) -> [f32; N] {
        core::array::from_fn(|k| {
            let row = m.row(first + k * stride);
            match x {
                Activations::Int { q, scale } => to_f32(dot(row, q), *scale),
                Activations::Float(x) => dot_i8(row, x),
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec::Vec;
    use test_support::Rng;

    #[test]
    fn quantised_vectors_are_within_half_a_step_and_use_the_full_range() {
        let mut rng = Rng::new(21);
        let mut q = QuantisedX::new();
        for n in [1, 7, 64, 1184, MAX_COLS] {
            let mag = [1e-30f32, 1e-3, 1.0, 3e4][rng.below(4)];
            let x: Vec<f32> = (0..n).map(|_| rng.uniform() * mag).collect();
            let s = quantise(&x, &mut q.0).expect("finite and short enough");
            let amax = x.iter().fold(0f32, |m, v| m.max(v.abs()));
            assert!(q.0[..n].iter().any(|v| i32::from(*v).abs() == LEVELS));
            for (v, qc) in x.iter().zip(&q.0[..n]) {
                assert!(i32::from(*qc).abs() <= LEVELS);
                let err = (*v as f64 - s as f64 * *qc as f64).abs();
                assert!(err <= 0.51 * s as f64, "{v} as {qc} * {s}: off by {err}");
            }
            assert!((s as f64 * LEVELS as f64 - amax as f64).abs() <= 1e-6 * amax as f64);
        }
    }

    #[test]
    fn non_finite_long_or_tiny_vectors_are_refused_and_zero_is_exact() {
        let mut q = QuantisedX::new();
        assert_eq!(quantise(&[1.0, f32::NAN], &mut q.0), None);
        assert_eq!(quantise(&[f32::INFINITY], &mut q.0), None);
        assert_eq!(quantise(&[f32::NEG_INFINITY, 0.0], &mut q.0), None);
        assert_eq!(quantise(&[1e-44], &mut q.0), None);
        assert_eq!(quantise(&[0.5; MAX_COLS + 1], &mut q.0), None);
        q.0[..3].fill(9);
        assert_eq!(quantise(&[0.0, -0.0, 0.0], &mut q.0), Some(0.0));
        assert_eq!(q.0[..3], [0, 0, 0]);
    }

    #[test]
    fn a_chunk_of_extreme_products_fits_in_32_bits() {
        let worst = CHUNK as i64 * 128 * i64::from(LEVELS);
        assert!(worst <= i64::from(i32::MAX));
        let w = [-128i8; CHUNK];
        let q = [-(LEVELS as i16); CHUNK];
        assert_eq!(dot(&w, &q), worst);
    }
}
