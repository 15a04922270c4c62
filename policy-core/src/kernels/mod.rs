//! The numeric kernels: f16 weights, f32 activations, f32 accumulation.
//!
//! Each kernel has a portable implementation (`portable`) and, on x86-64, an AVX2 + FMA + F16C
//! one (`x86`). The dispatching functions here pick the fast path when the CPU has it: detected
//! at run time with `std`, fixed by the target features on `no_std`. Matrices are row-major
//! slices; the callers (the model) guarantee the shapes, and every kernel clamps to the given
//! lengths instead of reading past them.

pub mod portable;
#[cfg(target_arch = "x86_64")]
pub mod x86;

use half::f16;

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

/// `y = s * y + a * x`: the rescaled accumulation of an online softmax.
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
