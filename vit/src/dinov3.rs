//! DINOv3 (RoPE instead of absolute positions, 4 storage tokens, no key bias): its presets,
//! and the names of transformers' `DINOv3ViTModel`. facebookresearch/dinov3's own `.pth`
//! uses dinov2's names ([`super::dinov2::FACEBOOKRESEARCH`]), with `storage_tokens` and a
//! fused qkv whose stored key bias `bias_mask` cancels.

use crate::config::Family;
use crate::config::{PosInterp, Preset, Size, VitConfig};
use crate::dinov2;
use crate::names::LayoutNames;
use crate::names::{BlockNames, Qkv};

fn config(size: Size) -> VitConfig {
    VitConfig {
        family: Family::Dinov3,
        patch_size: 16,
        layer_norm_eps: 1e-5,
        num_registers: 4,
        pos_interp: PosInterp::None,
        rope_base: Some(100.0),
        ..dinov2::config(size)
    }
}

pub(super) const PRESETS: &[Preset] = &[
    Preset::new("dinov3-vits16", Size::Small, config),
    Preset::new("dinov3-vitb16", Size::Base, config),
];

/// facebookresearch/dinov3's name for its registers.
pub(super) const STORAGE_TOKENS: &str = "storage_tokens";
/// The RoPE periods facebookresearch/dinov3 stores (computed from `rope_base` otherwise).
pub(super) const ROPE_PERIODS: &str = "rope_embed.periods";

const TRANSFORMERS_BLOCK: BlockNames = BlockNames {
    norm1: "norm1",
    qkv: Qkv::Split {
        q: "attention.q_proj",
        k: "attention.k_proj",
        v: "attention.v_proj",
    },
    proj: "attention.o_proj",
    ls1: "layer_scale1.lambda1",
    norm2: "norm2",
    fc1: "mlp.up_proj",
    fc2: "mlp.down_proj",
    ls2: "layer_scale2.lambda1",
};

/// `DINOv3ViTModel` as the hub files store it.
pub(super) const TRANSFORMERS: LayoutNames = LayoutNames {
    patch: "embeddings.patch_embeddings",
    cls: "embeddings.cls_token",
    registers: "embeddings.register_tokens",
    pos: "embeddings.position_embeddings",
    norm: "norm",
    mask_token: Some("embeddings.mask_token"),
    blocks: "layer.",
    block: TRANSFORMERS_BLOCK,
};

/// transformers 5 nests the layers under `model.`; the hub files do not.
pub(super) const TRANSFORMERS_5: LayoutNames = LayoutNames {
    blocks: "model.layer.",
    ..TRANSFORMERS
};

/// A key only transformers 5's names have.
pub(super) const TRANSFORMERS_5_PROBE: &str = "model.layer.0.norm1.weight";
