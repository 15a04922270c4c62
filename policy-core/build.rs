//! Tells the kernels whether to widen f16 on the FPU (`VCVTB` / `VCVTT`, see
//! `src/kernels/arm/f16_widen.rs`): on an M-profile hard-float target built for a core whose FPU
//! rustc lets inline assembly use (its `sreg` class needs the double-precision `vfp2`
//! feature, which `target-cpu=cortex-m7`, `cortex-m55` and `cortex-m85` imply). The
//! instructions themselves are on every M-profile FPU (FPv4-SP on, e.g., the M4 too), but
//! stable rustc exposes no Arm `target_feature` to `cfg`, so the target and the build's
//! `target-cpu` decide. Everything else keeps `half`'s software conversion.
//!
//! For the same reason it tells the kernel table (`src/kernels/target.rs`) which Cortex-M
//! instruction sets the build has: `arm_dsp`, the DSP extension (every Armv7E-M core, and
//! the M55 / M85), and `arm_mve`, Helium (the M55 / M85 as `target-cpu` names them).

use std::env;

const CORES: [&str; 3] = ["cortex-m7", "cortex-m55", "cortex-m85"];
/// The cores `target-cpu` gives the M-profile vector extension (and the DSP extension).
const MVE_CORES: [&str; 2] = ["cortex-m55", "cortex-m85"];

fn main() {
    println!("cargo::rustc-check-cfg=cfg(arm_f16_convert)");
    println!("cargo::rustc-check-cfg=cfg(arm_dsp)");
    println!("cargo::rustc-check-cfg=cfg(arm_mve)");
    println!("cargo::rerun-if-env-changed=CARGO_ENCODED_RUSTFLAGS");
    let target = env::var("TARGET").unwrap_or_default();
    let m_profile = ["thumbv7em-", "thumbv8m.main-", "thumbv8.1m.main-"]
        .iter()
        .any(|p| target.starts_with(p))
        && target.ends_with("eabihf");
    let flags = env::var("CARGO_ENCODED_RUSTFLAGS").unwrap_or_default();
    let core = flags
        .rsplit('\x1f')
        .find_map(|f| f.trim_start_matches("-C").strip_prefix("target-cpu="));
    if m_profile && core.is_some_and(|c| CORES.contains(&c)) {
        println!("cargo::rustc-cfg=arm_f16_convert");
    }
    let mve = core.is_some_and(|c| MVE_CORES.contains(&c)) && target.starts_with("thumbv8");
    if target.starts_with("thumbv7em-") || mve {
        println!("cargo::rustc-cfg=arm_dsp");
    }
    if mve {
        println!("cargo::rustc-cfg=arm_mve");
    }
}
