//! VC-1: an MAE ViT-B/16 in timm's layout (no LayerScale). Its checkpoints keep the MAE
//! pre-training decoder next to the encoder.

use crate::config::Family;
use crate::config::{Preset, Size, VitConfig};
use crate::dinov2;

fn config(size: Size) -> VitConfig {
    VitConfig {
        family: Family::Vc1,
        patch_size: 16,
        layer_scale: false,
        ..dinov2::config(size)
    }
}

/// VC-1 was published without a ViT-S.
pub(super) const PRESETS: &[Preset] = &[Preset::new("vc1-vitb16", Size::Base, config)];

/// The MAE decoder's keys (`decoder_embed`, `decoder_blocks.*`, ...).
pub(super) fn is_mae_decoder_key(key: &str) -> bool {
    key.starts_with("decoder")
}
