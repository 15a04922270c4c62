//! The numeric kernels: f16, f32 or int8 weights (per-row scales), f32 activations, f32
//! accumulation.
//!
//! Three axes, each written once:
//! - **operations**, one skeleton each, generic over the weight type ([`Weight`]: f16, f32,
//!   int8): the GEMV (`gemv.rs`: clamping, shape check, portable fallback, the once-per-call
//!   preparation of `x`, the row-block driver), the GEMM and its tile driver (`gemm.rs`), the
//!   attention scores and pooling (`attention.rs`), the conversions and checks (below);
//! - **targets** ([`Target`], `target.rs`): the one place that asks the CPU what it has
//!   (cached cpuid with `std`, the build's target features without, `build.rs`'s `cfg`s on
//!   a Cortex-M);
//! - **kernels**, one per (operation, weight type, target), which supply only their inner
//!   loop ([`gemv::RowKernel`]: the sums of a few rows; [`gemm::TileKernel`]: a tile's sums;
//!   [`gemv::Dot`]: one dot product, for kernels whose every output is one;
//!   [`int16_activations::IntSums`]: four rows' integer sums, for int8 kernels over a
//!   quantised `x`; [`attention::ScoreKernel`]), listed best first in the table (`table.rs`,
//!   ggml's per-type `vec_dot` table: one line a kernel, its GEMV and GEMM together), the
//!   portable twin (`portable.rs`) last. A call runs the first kernel whose target the
//!   machine has, and [`backend`] reports exactly that choice.
//!
//! Matrices are row-major slices; the callers (the model) guarantee the shapes, and every
//! skeleton clamps to the given lengths (falling back to the portable loop) instead of
//! reading past them. Each kernel keeps its own summation order, so results are bit for bit
//! what that kernel has always given; `tests.rs` checks every kernel of every table this
//! machine can run against its portable twin.
//!
//! # Adding a kernel
//! A Cortex-M int8 GEMV, say (the DSP extension's is the example; a NEON f16 one is the
//! same with a `RowKernel<f16>` and a `TileKernel<f16>` in `aarch64/`, `Products::tiled`
//! and `Target::Neon`):
//! 1. in the kernel file of its target and weight type, `arm/int8.rs`: a type that
//!    implements [`int16_activations::IntSums`] — `BLOCK` (columns per loop turn),
//!    `arrange` (the order its loop wants `x` in, if not as it is), `sums4` (four rows'
//!    32-bit sums over a chunk), `leftover` (a row's sum in that order, if `arrange`
//!    changed it), each `unsafe` block with its `// SAFETY:` — and its name,
//!    `pub(crate) type I8Dsp = Int16<Smlad>;` (a kernel with f32 activations implements
//!    [`gemv::RowKernel<i8>`] itself instead);
//! 2. one line in `table.rs`, in `impl Tables for i8`'s list, above the kernels it beats:
//!    `#[cfg(arm_dsp)] Kernel { target: Target::ArmDsp, run:
//!    Products::by_rows::<arm::int8::I8Dsp>() },` (its GEMV, and its GEMM as one GEMV per
//!    vector).
//!
//! The skeletons, the dispatch, the report and the test against the portable twin then
//! cover it (the test runs every runnable kernel of every table; on a Cortex-M, the
//! firmware's on-target comparison). The targets the issues ahead need are declared in
//! [`Target`] with their detection: `ArmDsp` / `ArmMve` from `build.rs`'s `arm_dsp` /
//! `arm_mve`, `Neon` and `NeonDotprod` at run time on AArch64 (`aarch64/`).
//!
//! An int8 kernel that quantises `x` (the Cortex-M and AArch64 ones, over
//! `int16_activations.rs`) is not within float rounding of the portable twin, which keeps f32
//! activations: its sums are exact integers, so it must give the bits of the portable
//! *integer* twin (`Int16Portable`), which must stay within the quantisation bound of the f32
//! one. Such a kernel goes in the int8q table (`table::INT8_Q15`, the blob's dtype 4), never
//! in the int8 one: which products a tensor gets is the blob's choice, the same on every
//! target, and the tests hold each table's kernels to its own twin (`int8_check.rs`, on the
//! host and on the core).

#[cfg(target_arch = "aarch64")]
mod aarch64;
#[cfg(any(arm_f16_convert, arm_dsp, arm_mve))]
mod arm;
mod attention;
#[cfg(any(test, feature = "bench"))]
mod attention_check;
pub(crate) mod exp;
mod gemm;
mod gemv;
mod int16_activations;
#[cfg(any(test, all(feature = "bench", arm_dsp)))]
mod int8_check;
mod matrix;
mod portable;
mod table;
mod target;
#[cfg(test)]
mod tests;
#[cfg(target_arch = "x86_64")]
mod x86;

#[cfg(feature = "bench")]
pub use attention_check::{attention_kernel_check, AttentionCheck};
#[cfg(all(feature = "bench", arm_dsp))]
pub use int8_check::{int8_kernel_check, Int8Check};
pub(crate) use matrix::Matrix;
#[cfg(feature = "bench")]
pub use table::set_int8q_portable;
pub(crate) use table::Tables;
pub use table::{backend, Backend, PerDtype};
pub use target::Target;

/// `y[r] = bias[r] + W_r . x` (int8: `bias[r] + scale[r] * (q_r . x)`) for the rows `y` has
/// room for. An empty `bias` means zero.
#[inline]
pub(crate) fn gemv<W: Tables>(m: &Matrix<'_, W>, x: &[f32], bias: &[f32], y: &mut [f32]) {
    let (_, kernel) = table::pick_gemv::<W>();
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(m, x, bias, y) }
}

/// [`gemv`] for an int8q matrix: `x` quantised to 15-bit integers (one scale), each row's sum
/// exact, the same bits on every target.
#[inline]
pub(crate) fn gemv_q15(m: &Matrix<'_, i8>, x: &[f32], bias: &[f32], y: &mut [f32]) {
    let (_, kernel) = table::gemv_in(table::int8q());
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(m, x, bias, y) }
}

/// [`gemm`] for an int8q matrix: each vector quantised with its own scale, its outputs
/// exactly its [`gemv_q15`]'s.
#[inline]
pub(crate) fn gemm_q15(
    m: &Matrix<'_, i8>,
    x: &[f32],
    n: usize,
    bias: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
    let (_, kernel) = table::gemm_in(table::int8q());
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(m, x, n, bias, y, ldy) }
}

/// `y[v * ldy + r] = bias[r] + W_r . x_v` for the `n` vectors `x_v` laid one after the other
/// in `x` (each `cols` long): one matrix against several vectors at once.
#[inline]
pub(crate) fn gemm<W: Tables>(
    m: &Matrix<'_, W>,
    x: &[f32],
    n: usize,
    bias: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
    let (_, kernel) = table::pick_gemm::<W>();
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(m, x, n, bias, y, ldy) }
}

/// `sum_i a[i] b[i]` in f32 over the common length.
#[inline]
pub fn dot_f32(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (_, kernel) = table::DOT_F32.pick();
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(&a[..n], &b[..n]) }
}

/// `out[i * n + j] = a_i . b_j` for the `k`-long rows of `a` and `b` (n = rows of `b`): the
/// attention scores of several queries against a block of tokens.
#[inline]
pub fn scores(a: &[f32], b: &[f32], k: usize, out: &mut [f32]) {
    let (_, kernel) = table::SCORES.pick();
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(a, b, k, out) }
}

/// For each token t in turn, `g = s[t] * g + w[t] * b_t` (a missing `s[t]` is 1) over the
/// `g.len()`-long rows of `b`: an online softmax's pooling of a block of tokens, the same
/// arithmetic as one scale-and-add per token.
#[inline]
pub fn pool(g: &mut [f32], s: &[f32], w: &[f32], b: &[f32]) {
    let (_, kernel) = table::POOL.pick();
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(g, s, w, b) }
}

/// `dst = src` over the common length: a whole token gathered into a block (on Helium 16 values
/// a turn, where the library's `memcpy` moves a word at a time).
#[inline]
pub fn copy_f32(dst: &mut [f32], src: &[f32]) {
    let (_, kernel) = table::COPY_F32.pick();
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(dst, src) }
}

/// Converts little-endian f16 bytes to f32 (as many values as both `src` and `dst` hold).
#[inline]
pub fn f16_le_to_f32(src: &[u8], dst: &mut [f32]) {
    let n = dst.len().min(src.len() / 2);
    let (_, kernel) = table::F16_TO_F32.pick();
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(&src[..2 * n], &mut dst[..n]) }
}

#[cfg(any(feature = "bench", test))]
/// XOR of every little-endian 8-byte word of `bytes` (a last partial word zero-padded): reads
/// each byte once, as fast as this core can (`READ_STREAMS` far-apart streams, then the
/// rest), the floor a step over the same weights is measured against (`policy-tools bench`).
#[inline]
pub fn xor_read(bytes: &[u8]) -> u64 {
    let part = bytes.len() / portable::READ_STREAMS / 64 * 64;
    let (_, kernel) = table::XOR_PARTS.pick();
    // SAFETY: the table picked a kernel whose target this machine has; `READ_STREAMS * part
    // <= bytes.len()` and `part` is a multiple of 64, as the kernels require.
    let parts = unsafe { kernel(bytes, part) };
    parts ^ portable::xor_words(&bytes[portable::READ_STREAMS * part..])
}

/// `v[i] = exp(v[i] - shift)` (Cephes' `expf`, see `exp.rs`); returns the sum of the results.
#[inline]
pub fn exp_shifted(v: &mut [f32], shift: f32) -> f32 {
    let (_, kernel) = table::EXP_SHIFTED.pick();
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(v, shift) }
}

/// `v[i] = 1 / (1 + exp(-v[i]))`.
#[inline]
pub fn sigmoid_in_place(v: &mut [f32]) {
    let (_, kernel) = table::SIGMOID.pick();
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(v) }
}

/// `v[i] = tanh(v[i])`.
#[inline]
pub fn tanh_in_place(v: &mut [f32]) {
    let (_, kernel) = table::TANH.pick();
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(v) }
}

/// Whether every value is finite: the check of each incoming token.
#[inline]
pub fn all_finite(v: &[f32]) -> bool {
    let (_, kernel) = table::ALL_FINITE.pick();
    // SAFETY: the table picked a kernel whose target this machine has.
    unsafe { kernel(v) }
}

#[cfg(any(feature = "bench", test))]
/// How many f16 bit patterns the kernels widen to other f32 bits than `half`'s software
/// conversion: all 65,536 through [`f16_le_to_f32`], and every finite one in each lane of a
/// [`gemv`] row (four accumulator lanes and the tail) against a one-hot `x`. 0 on a correct
/// build; the firmware's benchmark runs it on the target, where the FPU converts.
pub fn f16_widening_mismatches() -> u32 {
    use half::f16;
    let mut bad = 0;
    let mut bytes = [0u8; 512];
    let mut out = [0f32; 256];
    for high in 0..=255u16 {
        let bits = |i: usize| (high << 8) | i as u16;
        for (i, b) in bytes.chunks_exact_mut(2).enumerate() {
            b.copy_from_slice(&bits(i).to_le_bytes());
        }
        f16_le_to_f32(&bytes, &mut out);
        for (i, v) in out.iter().enumerate() {
            let h = f16::from_bits(bits(i));
            bad += u32::from(v.to_bits() != h.to_f32().to_bits());
            if !h.is_finite() {
                continue;
            }
            for lane in 0..5 {
                let mut w = [f16::ZERO; 5];
                let mut x = [0f32; 5];
                w[lane] = h;
                x[lane] = 1.0;
                let mut y = [0f32];
                gemv(&Matrix::new(&w, 1, 5), &x, &[], &mut y);
                // + 0.0: the row's sum adds the other lanes' +0 (turning -0 into +0).
                bad += u32::from(y[0].to_bits() != (h.to_f32() + 0.0).to_bits());
            }
        }
    }
    bad
}
