//! DINOv2 (facebookresearch/dinov2, with and without registers): its presets, and the names of
//! its layouts, facebookresearch (which timm shares) and transformers `Dinov2Model`.

use crate::config::{PosInterp, Preset, Size, VitConfig, IMAGENET_MEAN, IMAGENET_STD};
use crate::names::LayoutNames;
use crate::names::{BlockNames, Qkv};

/// The DINOv2 ViT of `size`, as torch.hub builds the plain models; the other families are
/// described by how they differ from it.
pub(super) fn config(size: Size) -> VitConfig {
    let (embed_dim, num_heads) = size.embed_dim_and_heads();
    VitConfig {
        family: crate::config::Family::Dinov2,
        embed_dim,
        depth: 12,
        num_heads,
        patch_size: 14,
        layer_norm_eps: 1e-6,
        num_cls_tokens: 1,
        num_registers: 0,
        layer_scale: true,
        // torch.hub's scale factor with the 0.1 offset, transformers' size, timm's antialias:
        // the same weights are published with three rules.
        pos_interp: PosInterp::FromLayout,
        rope_base: None,
        input_size: [224, 224],
        mean: IMAGENET_MEAN,
        std: IMAGENET_STD,
    }
}

fn with_registers(size: Size) -> VitConfig {
    VitConfig {
        num_registers: 4,
        ..config(size)
    }
}

pub(super) const PRESETS: &[Preset] = &[
    Preset::new("dinov2-vits14", Size::Small, config),
    Preset::new("dinov2-vitb14", Size::Base, config),
    Preset::new("dinov2-vits14-reg", Size::Small, with_registers),
    Preset::new("dinov2-vitb14-reg", Size::Base, with_registers),
];

pub(super) const MASK_TOKEN: &str = "mask_token";
/// timm's name for the registers (facebookresearch: `register_tokens`).
pub(super) const TIMM_REGISTERS: &str = "reg_token";

/// facebookresearch's block names, which timm shares.
pub(super) const FACEBOOKRESEARCH_BLOCK: BlockNames = BlockNames {
    norm1: "norm1",
    qkv: Qkv::Fused("attn.qkv"),
    proj: "attn.proj",
    ls1: "ls1.gamma",
    norm2: "norm2",
    fc1: "mlp.fc1",
    fc2: "mlp.fc2",
    ls2: "ls2.gamma",
};

/// facebookresearch/dinov2, also DUNE's encoder, facebookresearch/dinov3 and timm.
pub(super) const FACEBOOKRESEARCH: LayoutNames = LayoutNames {
    patch: "patch_embed.proj",
    cls: "cls_token",
    registers: "register_tokens",
    pos: "pos_embed",
    norm: "norm",
    mask_token: Some(MASK_TOKEN),
    blocks: "blocks.",
    block: FACEBOOKRESEARCH_BLOCK,
};

const TRANSFORMERS_BLOCK: BlockNames = BlockNames {
    norm1: "norm1",
    qkv: Qkv::Split {
        q: "attention.attention.query",
        k: "attention.attention.key",
        v: "attention.attention.value",
    },
    proj: "attention.output.dense",
    ls1: "layer_scale1.lambda1",
    norm2: "norm2",
    fc1: "mlp.fc1",
    fc2: "mlp.fc2",
    ls2: "layer_scale2.lambda1",
};

pub(super) const TRANSFORMERS: LayoutNames = LayoutNames {
    patch: "embeddings.patch_embeddings.projection",
    cls: "embeddings.cls_token",
    registers: "embeddings.register_tokens",
    pos: "embeddings.position_embeddings",
    norm: "layernorm",
    mask_token: Some("embeddings.mask_token"),
    blocks: "encoder.layer.",
    block: TRANSFORMERS_BLOCK,
};

/// transformers 5 renames the published Dinov2 attention names when it loads them.
pub(super) const TRANSFORMERS_5: LayoutNames = LayoutNames {
    block: BlockNames {
        qkv: Qkv::Split {
            q: "attention.q_proj",
            k: "attention.k_proj",
            v: "attention.v_proj",
        },
        proj: "attention.o_proj",
        ..TRANSFORMERS_BLOCK
    },
    ..TRANSFORMERS
};

/// A key only transformers 5's names have.
pub(super) const TRANSFORMERS_5_PROBE: &str = "encoder.layer.0.attention.q_proj.weight";
