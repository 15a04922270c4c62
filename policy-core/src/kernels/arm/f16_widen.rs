//! f16 -> f32 on the Cortex-M's FPU: `VCVTB` / `VCVTT` widen the bottom / top half of an S
//! register, one instruction per value, where `half` runs its software conversion (~10
//! instructions and three branches) on every 32-bit Arm target. Both are exact, so the results
//! are the same bits; NaNs come out quiet with their payload, as `half` makes them (the FPU's
//! default-NaN mode, which would not, is off at reset and nothing here turns it on).
//!
//! Built only where `build.rs` sets `arm_f16_convert` (an M-profile hard-float target built
//! for a core with a double-precision FPU, as the firmware is).

use core::arch::asm;

/// The two f16 of a little-endian 32-bit word (bits 0..16 first), widened.
#[inline(always)]
pub fn widen_pair(word: u32) -> [f32; 2] {
    let lo: f32;
    let hi: f32;
    // SAFETY: the two instructions read one S register and write two others, touch no
    // memory, stack or flags; every target `arm_f16_convert` is set for has them. `lo` is
    // an early output, so it never shares the input's register before `hi` reads it.
    unsafe {
        asm!(
            "vcvtb.f32.f16 {lo}, {w}",
            "vcvtt.f32.f16 {hi}, {w}",
            w = in(sreg) f32::from_bits(word),
            lo = out(sreg) lo,
            hi = lateout(sreg) hi,
            options(pure, nomem, nostack, preserves_flags),
        );
    }
    [lo, hi]
}
