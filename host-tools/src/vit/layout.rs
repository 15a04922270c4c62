//! The published checkpoint layouts, told apart by their keys, and mapped onto one set of
//! parameters ([`VitParams`]).
//!
//! Layouts: facebookresearch (dinov2, DUNE's encoder, dinov3) and timm, which share block
//! names; HF transformers `Dinov2Model` / `Dinov2WithRegistersModel` and `DINOv3ViTModel`; and
//! RADIO's `radio_model.*` state dict. Each family's module under `vit/` holds the names of its
//! layouts. Every key is either consumed, or skipped because it is known not to feed the dense
//! features (mask tokens, DUNE's teacher projectors, VC-1's MAE decoder, RADIO's adaptors);
//! anything else is an [`VitError::UnknownKeys`] error.

use std::fmt;

use super::config::{Family, PosInterp, VitConfig};
use super::error::{Context, Result, VitError};
use super::keys::{
    flatten_patch, split_pos, strip_wrapper, take_blocks, tokens2d, BlockNames, Keys,
};
use super::params::VitParams;
use super::weights_file::TensorMap;
use super::{dinov2, dinov3, dune, radio, vc1};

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

    /// Where this layout keeps each part of the encoder.
    pub(super) fn names(self) -> &'static LayoutNames {
        match self {
            Layout::FacebookResearch
            | Layout::FacebookResearchOrTimm
            | Layout::Timm
            | Layout::TimmMae => &dinov2::FACEBOOKRESEARCH,
            Layout::TransformersDinov2 => &dinov2::TRANSFORMERS,
            Layout::Transformers5Dinov2 => &dinov2::TRANSFORMERS_5,
            Layout::TransformersDinov3 => &dinov3::TRANSFORMERS,
            Layout::Transformers5Dinov3 => &dinov3::TRANSFORMERS_5,
            Layout::Radio => &radio::NAMES,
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

    fn is_transformers(self) -> bool {
        matches!(
            self,
            Layout::TransformersDinov2
                | Layout::Transformers5Dinov2
                | Layout::TransformersDinov3
                | Layout::Transformers5Dinov3
        )
    }

    /// The layout of a non-RADIO state dict, its wrapper prefix removed.
    fn detect(keys: &Keys, family: Family) -> Layout {
        let patch_weight = |l: Layout| format!("{}.weight", l.names().patch);
        if keys.contains(&patch_weight(Layout::TransformersDinov2)) {
            if keys.contains(dinov2::TRANSFORMERS_5_PROBE) {
                Layout::Transformers5Dinov2
            } else {
                Layout::TransformersDinov2
            }
        } else if keys.contains(&patch_weight(Layout::TransformersDinov3)) {
            if keys.contains(dinov3::TRANSFORMERS_5_PROBE) {
                Layout::Transformers5Dinov3
            } else {
                Layout::TransformersDinov3
            }
        } else if registers_key(keys, family) == dinov2::TIMM_REGISTERS {
            Layout::Timm
        } else if family == Family::Vc1 {
            Layout::TimmMae
        } else if keys.contains(dinov2::MASK_TOKEN) {
            // Without registers timm keeps dinov2's names; only the mask token tells them apart.
            Layout::FacebookResearch
        } else {
            Layout::FacebookResearchOrTimm
        }
    }
}

impl fmt::Display for Layout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Where a layout keeps each part of the encoder: tensor names, or prefixes of a `.weight` /
/// `.bias` pair.
pub(super) struct LayoutNames {
    pub patch: &'static str,
    pub cls: &'static str,
    /// Registers, where the layout has one name for them (timm-style layouts have several).
    pub registers: &'static str,
    pub pos: &'static str,
    pub norm: &'static str,
    /// The masked-image-modelling token, kept in some releases and never used for features.
    pub mask_token: Option<&'static str>,
    /// Block `i` is under `{blocks}{i}.`.
    pub blocks: &'static str,
    pub block: BlockNames,
}

/// The registers of a facebookresearch / timm state dict: whichever name it uses, else the
/// family's.
fn registers_key(keys: &Keys, family: Family) -> &'static str {
    [
        dinov2::FACEBOOKRESEARCH.registers,
        dinov2::TIMM_REGISTERS,
        dinov3::STORAGE_TOKENS,
    ]
    .into_iter()
    .find(|n| keys.contains(n))
    .unwrap_or(match family {
        Family::Dinov3 => dinov3::STORAGE_TOKENS,
        _ => dinov2::FACEBOOKRESEARCH.registers,
    })
}

/// Maps a checkpoint in any supported layout onto the encoder's parameters.
pub fn map_checkpoint(map: TensorMap, cfg: &VitConfig) -> Result<VitParams> {
    if cfg.family == Family::Radio {
        return radio::map_checkpoint(map, cfg);
    }
    let probes = [
        Layout::FacebookResearch,
        Layout::TransformersDinov2,
        Layout::TransformersDinov3,
    ]
    .map(|l| format!("{}.weight", l.names().patch));
    let probes = probes.each_ref().map(String::as_str);
    let mut keys = Keys::new(strip_wrapper(map, &probes));
    keys.skip_where(dune::is_teacher_key);
    let layout = Layout::detect(&keys, cfg.family);
    let names = layout.names();
    keys.skip_where(|k| {
        Some(k) == names.mask_token
            || (!layout.is_transformers()
                && cfg.family == Family::Vc1
                && vc1::is_mae_decoder_key(k))
    });
    let registers_name = if layout.is_transformers() {
        names.registers
    } else {
        registers_key(&keys, cfg.family)
    };

    let e = cfg.embed_dim;
    let patch_w = keys.need(&format!("{}.weight", names.patch));
    let patch_b = keys.take(&format!("{}.bias", names.patch));
    let cls = keys.need(names.cls);
    let registers = if cfg.num_registers > 0 {
        keys.need(registers_name)
    } else {
        None
    };
    let pos = if cfg.rope_base.is_none() {
        keys.need(names.pos)
    } else {
        None
    };
    let rope_periods = keys.take(dinov3::ROPE_PERIODS);
    let norm = keys.pair(names.norm);
    let blocks = take_blocks(&mut keys, cfg, names.blocks, &names.block)?;
    let skipped = keys.finish(layout)?;
    // `finish` returned Ok: nothing required is missing.
    let (Some(patch_w), Some(cls), Some(norm), Some(blocks)) = (patch_w, cls, norm, blocks) else {
        return Err(VitError::MissingKeys {
            layout: layout.to_string(),
            keys: vec!["(incomplete block)".into()],
        });
    };
    let (cls_pos, pos) = match pos {
        Some(p) => {
            let (c, g) = split_pos(names.pos, p, e)?;
            (c, Some(g))
        }
        None => (None, None),
    };
    let rope_periods = rope_periods
        .map(|p| p.flatten_all().and_then(|p| p.to_vec1::<f32>()))
        .transpose()
        .ctx(dinov3::ROPE_PERIODS)?;
    Ok(VitParams {
        layout,
        patch_w: flatten_patch(&format!("{}.weight", names.patch), patch_w, cfg)?,
        patch_b,
        cls: tokens2d(names.cls, cls, e)?,
        cls_pos,
        registers: registers
            .map(|r| tokens2d(registers_name, r, e))
            .transpose()?,
        pos,
        blocks,
        norm,
        rope_periods,
        conditioner: None,
        feature_normalizer: None,
        skipped,
    })
}
