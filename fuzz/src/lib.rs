//! # navpolicy-fuzz
//!
//! The fuzz targets of the workspace as plain functions (`targets`), one seed corpus per
//! target built from the committed fixtures (`seeds`), and a seeded, structure-aware
//! mutation loop (`mutate`) that runs them on the stable toolchain under `catch_unwind`:
//! the cargo-fuzz binaries in `fuzz_targets/` call the same functions. A target panics only
//! on a bug: policy-core and firmware-bridge must never panic, and the controller's command
//! must stay finite and within its limits.

pub mod mutate;
pub mod seeds;
pub mod targets;

/// A fuzz target: any bytes in, a panic only on a bug.
pub type Target = fn(&[u8]);

/// The targets by name, as `scripts/fuzz.sh` and `fuzz-stable` take them.
pub const TARGETS: [(&str, Target); 5] = [
    ("blob", targets::blob),
    ("link", targets::link),
    ("parts", targets::parts),
    ("checkpoint", targets::checkpoint),
    ("trace", targets::trace),
];
