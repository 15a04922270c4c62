//! The published checkpoint layouts, told apart by their keys, and mapped onto one set of
//! parameters ([`VitParams`]).
//!
//! Layouts: facebookresearch (dinov2, DUNE's encoder, dinov3) and timm, which share block
//! names; HF transformers `Dinov2Model` / `Dinov2WithRegistersModel` and `DINOv3ViTModel`; and
//! RADIO's `radio_model.*` state dict. Each family's module holds the names of its layouts.
//! Every key is either consumed, or skipped because it is known not to feed the dense
//! features (mask tokens, DUNE's teacher projectors, VC-1's MAE decoder, RADIO's adaptors);
//! anything else is an [`VitError::UnknownKeys`] error.

use crate::config::{Family, VitConfig};
use crate::error::{Context, Result, VitError};
use crate::keys::{flatten_patch, split_pos, strip_wrapper, take_blocks, tokens2d, Keys};
use crate::layout::Layout;
use crate::names::LayoutNames;
use crate::params::VitParams;
use crate::weights_file::TensorMap;
use crate::{dinov2, dinov3, dune, radio, vc1};

/// Where this layout keeps each part of the encoder.
pub(crate) fn layout_names(layout: Layout) -> &'static LayoutNames {
    match layout {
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

/// The layout of a non-RADIO state dict, its wrapper prefix removed.
fn detect(keys: &Keys, family: Family) -> Layout {
    let patch_weight = |l: Layout| format!("{}.weight", layout_names(l).patch);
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
    .map(|l| format!("{}.weight", layout_names(l).patch));
    let probes = probes.each_ref().map(String::as_str);
    let mut keys = Keys::new(strip_wrapper(map, &probes));
    keys.skip_where(dune::is_teacher_key);
    let layout = detect(&keys, cfg.family);
    let names = layout_names(layout);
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
