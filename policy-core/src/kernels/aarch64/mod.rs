//! The AArch64 kernels (Advanced SIMD, "NEON", baseline on every AArch64 core), after the x86
//! ones: f16 weights widened to f32 and multiplied-added into independent f32 accumulators,
//! one reduction at the end; int8 weights against `x` quantised to 15-bit integers
//! (`int16_activations.rs`), summed exactly, with `SDOT` where the core has the dot-product
//! extension and widening multiply-adds (`SMLAL`) where it has not. One file per operation
//! and weight type; the table (`super::table`) calls them only where `super::Target` found
//! the instruction set.
//!
//! - **f16 widening through `asm!`.** `FCVTL` / `FCVTL2` (four halves of a vector to four
//!   f32, exact) are baseline Advanced SIMD, but their intrinsics (`vcvt_f32_f16`,
//!   `vcvt_high_f32_f16`) take `float16x4_t`, which stabilised after the workspace's
//!   `rust-version` (1.89; `stdarch_neon_f16`). Stable `asm!` reaches the instructions
//!   with the vectors in `vreg` operands: [`widen`], the pair of them, so the
//!   compiler still schedules around them. FEAT_FP16 (f16 *arithmetic*) is not used:
//!   the products accumulate in f32 lanes, never in f16.
//! - **`SDOT` through `asm!`** too: `vdotq_s32` is unstable (`stdarch_neon_dotprod`); the
//!   instruction is assembled under `#[target_feature(enable = "dotprod")]`, which the table
//!   enables only where `Target::NeonDotprod` is detected.
//! - **Detection.** With `std`, `is_aarch64_feature_detected!` at run time (`target.rs`);
//!   a `no_std` build gets what its target features say at compile time: NEON on
//!   `aarch64-unknown-none` (not on `-softfloat`, which then runs the portable kernels),
//!   `SDOT` only when built with `-C target-feature=+dotprod` or a `target-cpu` that has
//!   it (`cortex-a76`, `cortex-a78ae`, `neoverse-n1`, ...).

pub(crate) mod f16_gemm;
pub(crate) mod f16_gemv;
pub(crate) mod f32_products;
pub(crate) mod int8;
pub(crate) mod vector;

use core::arch::aarch64::*;
use core::arch::asm;

/// The eight halves of `h` widened to f32, exactly: the low four (`FCVTL`), the high four
/// (`FCVTL2`).
///
/// # Safety
/// NEON is available.
#[inline]
#[target_feature(enable = "neon")]
pub(crate) fn widen(h: uint16x8_t) -> [float32x4_t; 2] {
    let (lo, hi): (float32x4_t, float32x4_t);
    // SAFETY: two register-to-register instructions of baseline Advanced SIMD (enabled on
    // this function); they touch no memory, stack or flags. `lo` is an early `out` so that
    // the first does not overwrite `h` before the second reads it.
    unsafe {
        asm!(
            "fcvtl {lo:v}.4s, {h:v}.4h",
            "fcvtl2 {hi:v}.4s, {h:v}.8h",
            h = in(vreg) h,
            lo = out(vreg) lo,
            hi = lateout(vreg) hi,
            options(pure, nomem, nostack, preserves_flags),
        );
    }
    [lo, hi]
}

/// The sum of the lanes of `a + b` (the one reduction of a pair of accumulators).
///
/// # Safety
/// NEON is available.
#[inline]
#[target_feature(enable = "neon")]
pub(crate) fn reduce(a: float32x4_t, b: float32x4_t) -> f32 {
    vaddvq_f32(vaddq_f32(a, b))
}
