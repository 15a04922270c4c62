//! The numeric kernels: f16 weights, f32 activations, f32 accumulation.
//!
//! Each kernel has a portable implementation (`portable`) and, on x86-64, an AVX2 + FMA + F16C
//! one (`x86`). The dispatching functions here pick the fast path when the CPU has it: detected
//! at run time with `std`, fixed by the target features on `no_std`. Matrices are row-major
//! slices; the callers (the model) guarantee the shapes, and every kernel clamps to the given
//! lengths instead of reading past them.

#[cfg(target_arch = "x86_64")]
mod detected;
pub(crate) mod exp;
#[cfg(arm_f16_convert)]
mod f16_arm;
#[cfg(target_arch = "x86_64")]
mod gemm_x86;
#[cfg(target_arch = "x86_64")]
mod gemv_x86;
#[cfg(target_arch = "x86_64")]
pub(crate) mod int8_avx512;
pub(crate) mod int8_portable;
#[cfg(target_arch = "x86_64")]
mod int8_rows;
#[cfg(target_arch = "x86_64")]
pub(crate) mod int8_x86;
#[cfg(target_arch = "x86_64")]
mod pool_x86;
pub(crate) mod portable;
#[cfg(test)]
mod tests;
mod wide;
#[cfg(target_arch = "x86_64")]
pub(crate) mod x86;

use half::f16;

pub use exp::{exp_shifted, sigmoid_in_place, tanh_in_place};
pub use wide::{gemm_f32, gemv_f32};

/// Which implementation the dispatching kernels use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    Portable,
    /// AVX2, FMA and F16C on x86-64.
    Avx2F16c,
}

/// The backend the dispatching kernels use on this machine.
pub fn backend() -> Backend {
    #[cfg(target_arch = "x86_64")]
    if x86::available() {
        return Backend::Avx2F16c;
    }
    Backend::Portable
}

/// `y[r] = bias[r] + sum_c w[r, c] x[c]` for a `rows x cols` f16 matrix. An empty `bias` means
/// zero.
#[inline]
pub fn gemv(w: &[f16], rows: usize, cols: usize, x: &[f32], bias: &[f32], y: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if x86::available() {
        return x86::gemv(w, rows, cols, x, bias, y);
    }
    portable::gemv(w, rows, cols, x, bias, y)
}

/// `sum_i a[i] b[i]` in f32.
#[inline]
pub fn dot_f32(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if x86::available() {
        return x86::dot_f32(a, b);
    }
    portable::dot_f32(a, b)
}

/// `y = s * y + a * x`: the rescaled accumulation of an online softmax, one token at a time;
/// the model uses [`pool`], tested against this.
#[cfg(test)]
#[inline]
pub fn scale_add(y: &mut [f32], s: f32, a: f32, x: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if x86::available() {
        return x86::scale_add(y, s, a, x);
    }
    portable::scale_add(y, s, a, x)
}

/// Converts little-endian f16 bytes to f32 (`dst.len()` values, `src.len() == 2 * dst.len()`).
#[inline]
pub fn f16_le_to_f32(src: &[u8], dst: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if x86::available() {
        return x86::f16_le_to_f32(src, dst);
    }
    portable::f16_le_to_f32(src, dst)
}

/// XOR of every 8-byte word of `bytes`: reads each byte once, as fast as this core can, the
/// floor a step over the same weights is measured against (see `policy-tools bench`).
#[inline]
pub fn xor_read(bytes: &[u8]) -> u64 {
    #[cfg(target_arch = "x86_64")]
    if x86::available() {
        return x86::xor_read(bytes);
    }
    portable::xor_read(bytes)
}

/// `out[i * n + j] = a_i . b_j` for the `k`-long rows of `a` and `b` (n = rows of `b`): the
/// attention scores of several queries against a block of tokens.
#[inline]
pub fn scores(a: &[f32], b: &[f32], k: usize, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if x86::available() {
        // SAFETY: the features were detected.
        return unsafe { pool_x86::scores(a, b, k, out) };
    }
    portable::scores(a, b, k, out)
}

/// For each token t in turn, `g = s[t] * g + w[t] * b_t` (a missing `s[t]` is 1) over the
/// `g.len()`-long rows of `b`: an online softmax's pooling of a block of tokens, the same
/// arithmetic as one [`scale_add`] per token.
#[inline]
pub fn pool(g: &mut [f32], s: &[f32], w: &[f32], b: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if x86::available() {
        // SAFETY: the features were detected.
        return unsafe { pool_x86::pool(g, s, w, b) };
    }
    portable::pool(g, s, w, b)
}

/// `y[v * ldy + r] = bias[r] + W_r . x_v` for the `n` vectors `x_v` laid one after the other
/// in `x` (each `cols` long): a `rows x cols` f16 matrix against several vectors at once.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn gemm(
    w: &[f16],
    rows: usize,
    cols: usize,
    x: &[f32],
    n: usize,
    bias: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if x86::available() {
        // SAFETY: the features were detected.
        return unsafe { gemm_x86::gemm(w, rows, cols, x, n, bias, y, ldy) };
    }
    portable::gemm(w, rows, cols, x, n, bias, y, ldy)
}

/// Whether every value is finite: the check of each incoming token.
#[inline]
pub fn all_finite(v: &[f32]) -> bool {
    #[cfg(target_arch = "x86_64")]
    if x86::available() {
        return x86::all_finite(v);
    }
    portable::all_finite(v)
}

/// How many f16 bit patterns the kernels widen to other f32 bits than `half`'s software
/// conversion: all 65,536 through [`f16_le_to_f32`], and every finite one in each lane of a
/// [`gemv`] row (four accumulator lanes and the tail) against a one-hot `x`. 0 on a correct
/// build; the firmware's benchmark runs it on the target, where the FPU converts.
pub fn f16_widening_mismatches() -> u32 {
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
                gemv(&w, 1, 5, &x, &[], &mut y);
                // + 0.0: the row's sum adds the other lanes' +0 (turning -0 into +0).
                bad += u32::from(y[0].to_bits() != (h.to_f32() + 0.0).to_bits());
            }
        }
    }
    bad
}

/// `y[r] = bias[r] + scales[r] * sum_c q[r, c] x[c]` for a `rows x cols` int8 matrix with
/// per-row scales (f32 activations and accumulation). An empty `bias` means zero.
#[inline]
pub fn gemv_i8(
    q: &[i8],
    scales: &[f32],
    rows: usize,
    cols: usize,
    x: &[f32],
    bias: &[f32],
    y: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    if int8_avx512::available() {
        // SAFETY: the feature was detected.
        return unsafe { int8_avx512::gemv_i8(q, scales, rows, cols, x, bias, y) };
    }
    #[cfg(target_arch = "x86_64")]
    if x86::available() {
        // SAFETY: the features were detected.
        return unsafe { int8_x86::gemv_i8(q, scales, rows, cols, x, bias, y) };
    }
    int8_portable::gemv_i8(q, scales, rows, cols, x, bias, y)
}

/// [`gemv_i8`] against `n` vectors at once: `y[v * ldy + r] = bias[r] + scales[r] q_r . x_v`.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn gemm_i8(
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
    #[cfg(target_arch = "x86_64")]
    if x86::available() {
        // SAFETY: the features were detected.
        return unsafe { int8_x86::gemm_i8(q, scales, rows, cols, x, n, bias, y, ldy) };
    }
    int8_portable::gemm_i8(q, scales, rows, cols, x, n, bias, y, ldy)
}
