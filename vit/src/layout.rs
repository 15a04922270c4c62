//! The published layouts of a ViT state dict, by name, and the rule each one's code uses to
//! resample the position table. Telling them apart and reading them is
//! [`crate::checkpoint_map`]'s job; the names themselves are the family modules'.

use std::fmt;

use crate::config::{Family, PosInterp};

/// A published layout of a ViT state dict.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// facebookresearch/dinov2 (also DUNE's encoder and facebookresearch/dinov3): its
    /// `mask_token` tells it from timm.
    FacebookResearch,
    /// facebookresearch or timm without registers: the two agree on every name then.
    FacebookResearchOrTimm,
    /// timm with registers: `reg_token`, the CLS position folded into `cls_token`.
    Timm,
    /// timm's MAE ViT (VC-1), the pre-training decoder alongside.
    TimmMae,
    /// transformers `Dinov2Model` / `Dinov2WithRegistersModel` as published on the hub.
    TransformersDinov2,
    /// The same, as transformers 5 renames its attention when it loads them.
    Transformers5Dinov2,
    /// transformers `DINOv3ViTModel` as published on the hub.
    TransformersDinov3,
    /// The same, as transformers 5 nests it under `model.`.
    Transformers5Dinov3,
    /// RADIO's `radio_model.*` state dict (torch.hub or the HF repo).
    Radio,
}

impl Layout {
    /// The name error messages and `VitEncoder::layout` give it.
    pub fn name(self) -> &'static str {
        match self {
            Layout::FacebookResearch => "facebookresearch",
            Layout::FacebookResearchOrTimm => "facebookresearch / timm",
            Layout::Timm => "timm",
            Layout::TimmMae => "timm (MAE)",
            Layout::TransformersDinov2 => "transformers Dinov2",
            Layout::Transformers5Dinov2 => "transformers 5 Dinov2",
            Layout::TransformersDinov3 => "transformers DINOv3ViT",
            Layout::Transformers5Dinov3 => "transformers 5 DINOv3ViT",
            Layout::Radio => "RADIO",
        }
    }

    /// How the code that publishes checkpoints in this layout resamples their position table
    /// to another grid, and that code's name. The same DINOv2 weights come with three rules:
    /// torch.hub's `interpolate_pos_encoding` (a scale factor with `interpolate_offset` 0.1,
    /// no antialias; its `_reg` models: to the size, antialias on), timm's
    /// `resample_abs_pos_embed` (to the size, antialias on) and transformers' `Dinov2Model`
    /// (to the size, no antialias; `Dinov2WithRegistersModel`: antialias on). VC-1's
    /// `load_mae_encoder` resizes once with timm's `resize_pos_embed` (no antialias); DUNE runs
    /// dinov2's code with the plain models' defaults, registers or not.
    pub fn pos_rule(self, family: Family, num_registers: usize) -> (PosInterp, &'static str) {
        let size = |antialias| PosInterp::Bicubic {
            antialias,
            offset: 0.0,
        };
        let hub_offset = PosInterp::Bicubic {
            antialias: false,
            offset: 0.1,
        };
        match (family, self) {
            (Family::Radio, _) => (
                PosInterp::Cpe {
                    align_corners: false,
                },
                "RADIO ViTPatchGenerator (CPE, eval)",
            ),
            (Family::Dinov3, _) => (PosInterp::None, "DINOv3 (RoPE)"),
            (Family::Vc1, _) => (size(false), "VC-1 load_mae_encoder (timm resize_pos_embed)"),
            (Family::Dune, _) => (hub_offset, "DUNE (dinov2 interpolate_pos_encoding)"),
            (Family::Dinov2, Layout::TransformersDinov2 | Layout::Transformers5Dinov2) => {
                if num_registers > 0 {
                    (size(true), "transformers Dinov2WithRegistersModel")
                } else {
                    (size(false), "transformers Dinov2Model")
                }
            }
            (Family::Dinov2, Layout::Timm) => (size(true), "timm resample_abs_pos_embed"),
            // facebookresearch's own checkpoints carry `mask_token` (timm drops it): without
            // it and without registers, the checkpoint is timm's.
            (Family::Dinov2, Layout::FacebookResearchOrTimm) if num_registers == 0 => {
                (size(true), "timm resample_abs_pos_embed")
            }
            (Family::Dinov2, _) if num_registers > 0 => (
                size(true),
                "torch.hub dinov2 _reg (interpolate_antialias, no offset)",
            ),
            (Family::Dinov2, _) => (hub_offset, "torch.hub dinov2 interpolate_pos_encoding"),
        }
    }

    pub(crate) fn is_transformers(self) -> bool {
        matches!(
            self,
            Layout::TransformersDinov2
                | Layout::Transformers5Dinov2
                | Layout::TransformersDinov3
                | Layout::Transformers5Dinov3
        )
    }
}

impl fmt::Display for Layout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}
