//! DUNE: the DINOv2 encoder with 4 registers, trained at 336 px. Its checkpoints use dinov2's
//! facebookresearch names and carry the distillation's teacher projectors next to the encoder.

use crate::config::Family;
use crate::config::{Preset, Size, VitConfig};
use crate::dinov2;

/// DUNE's encoder is dinov2's code with its defaults (antialias off, offset 0.1), whatever
/// the number of registers: [`super::Layout::pos_rule`] goes by the family.
fn config(size: Size) -> VitConfig {
    VitConfig {
        family: Family::Dune,
        num_registers: 4,
        input_size: [336, 336],
        ..dinov2::config(size)
    }
}

pub(super) const PRESETS: &[Preset] = &[
    Preset::new("dune-vits14", Size::Small, config),
    Preset::new("dune-vitb14", Size::Base, config),
];

/// Keys outside the encoder that DUNE's checkpoints carry next to it.
const TEACHER_PREFIXES: &[&str] = &[
    "projectors.",
    "teacher_norms.",
    "module.projectors.",
    "module.teacher_norms.",
];

pub(super) fn is_teacher_key(key: &str) -> bool {
    TEACHER_PREFIXES.iter().any(|p| key.starts_with(p))
}
