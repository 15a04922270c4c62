//! The instruction sets a kernel can be written for, and the one place that asks the CPU
//! which it has: at run time with `std` (cpuid, asked once and cached), from the build's
//! target features on `no_std`, and for the Cortex-M cores from the `cfg`s `build.rs` sets
//! (stable rustc exposes no Arm M-profile `target_feature` to `cfg`).

use core::fmt;
use core::sync::atomic::{AtomicU32, Ordering};

/// An instruction set a kernel in the table is written for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Target {
    /// Plain Rust, any target: the twin every other kernel is tested against.
    Portable,
    /// x86-64 with AVX2, FMA and F16C.
    Avx2,
    /// x86-64 with AVX-512F.
    Avx512,
    /// Armv7E-M / Armv8-M's DSP extension (`SMLAD`, `SXTB16`): the Cortex-M7, M55, M85.
    ArmDsp,
    /// Armv8.1-M's M-profile vector extension (Helium): the Cortex-M55, M85.
    ArmMve,
    /// AArch64's Advanced SIMD (baseline on every AArch64 core; its f16 -> f32 widening,
    /// `FCVTL`, too). Half-precision arithmetic (`FEAT_FP16`) has no target: the products
    /// accumulate in f32.
    Neon,
    /// AArch64 with the int8 dot-product extension (`SDOT`, `FEAT_DotProd`).
    NeonDotprod,
}

impl Target {
    /// Whether this machine runs kernels written for `self`.
    pub fn available(self) -> bool {
        match self {
            Target::Portable => true,
            _ => features() & self.bit() != 0,
        }
    }

    /// The short name reports print.
    pub fn name(self) -> &'static str {
        match self {
            Target::Portable => "portable",
            Target::Avx2 => "avx2",
            Target::Avx512 => "avx512",
            Target::ArmDsp => "arm-dsp",
            Target::ArmMve => "arm-mve",
            Target::Neon => "neon",
            Target::NeonDotprod => "neon-dotprod",
        }
    }

    const fn bit(self) -> u32 {
        1 << (self as u32)
    }
}

impl fmt::Display for Target {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Set once the detected bits are stored.
const KNOWN: u32 = 1 << 31;

/// The detected targets' bits, `KNOWN` when set (two threads racing both detect; they agree).
static FEATURES: AtomicU32 = AtomicU32::new(0);

fn features() -> u32 {
    let f = FEATURES.load(Ordering::Relaxed);
    if f & KNOWN != 0 {
        return f;
    }
    let f = detect() | KNOWN;
    FEATURES.store(f, Ordering::Relaxed);
    f
}

/// `target`'s bit if `yes`.
fn bit(target: Target, yes: bool) -> u32 {
    if yes {
        target.bit()
    } else {
        0
    }
}

#[cfg(all(target_arch = "x86_64", feature = "std"))]
fn detect() -> u32 {
    use std::is_x86_feature_detected as has;
    bit(Target::Avx2, has!("avx2") && has!("fma") && has!("f16c"))
        | bit(Target::Avx512, has!("avx512f"))
}

#[cfg(all(target_arch = "x86_64", not(feature = "std")))]
fn detect() -> u32 {
    bit(
        Target::Avx2,
        cfg!(all(
            target_feature = "avx2",
            target_feature = "fma",
            target_feature = "f16c"
        )),
    ) | bit(Target::Avx512, cfg!(target_feature = "avx512f"))
}

#[cfg(all(target_arch = "aarch64", feature = "std"))]
fn detect() -> u32 {
    use std::arch::is_aarch64_feature_detected as has;
    bit(Target::Neon, has!("neon")) | bit(Target::NeonDotprod, has!("neon") && has!("dotprod"))
}

#[cfg(all(target_arch = "aarch64", not(feature = "std")))]
fn detect() -> u32 {
    let neon = cfg!(target_feature = "neon");
    bit(Target::Neon, neon)
        | bit(
            Target::NeonDotprod,
            neon && cfg!(target_feature = "dotprod"),
        )
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
fn detect() -> u32 {
    bit(Target::ArmDsp, cfg!(arm_dsp)) | bit(Target::ArmMve, cfg!(arm_mve))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_portable_target_is_always_there_and_detection_is_stable() {
        assert!(Target::Portable.available());
        let first = features();
        assert_ne!(first & KNOWN, 0);
        assert_eq!(features(), first);
        assert_eq!(detect() | KNOWN, first);
    }
}
