//! AM-RADIO v2.5: a timm ViT under `model.` with a linear patch embedding, CPE positions,
//! summary tokens (one per teacher) + registers in one table, and an input conditioner; its
//! preset and its state dict's names (torch.hub's `.pth.tar` and the HF repo).

use crate::config::Family;
use crate::config::{PosInterp, Preset, Size, VitConfig, CLIP_MEAN, CLIP_STD};
use crate::dinov2;
use crate::error::{Context, Result, VitError};
use crate::keys::{flatten_patch, rgb, split_pos, take_blocks, tokens2d, Keys};
use crate::layout::Layout;
use crate::names::LayoutNames;
use crate::params::VitParams;
use crate::weights_file::TensorMap;

fn config(size: Size) -> VitConfig {
    VitConfig {
        family: Family::Radio,
        patch_size: 16,
        layer_scale: false,
        num_cls_tokens: 4,
        num_registers: 4,
        pos_interp: PosInterp::Cpe {
            align_corners: false,
        },
        input_size: [144, 256],
        mean: CLIP_MEAN,
        std: CLIP_STD,
        ..dinov2::config(size)
    }
}

/// RADIO v2.5 was published without a ViT-S.
pub(super) const PRESETS: &[Preset] = &[Preset::new("radio-v2.5-b16", Size::Base, config)];

pub(super) const NAMES: LayoutNames = LayoutNames {
    patch: "model.patch_generator.embedder",
    // The summary tokens, then the registers, in one table.
    cls: "model.patch_generator.cls_token.token",
    registers: "model.patch_generator.cls_token.token",
    pos: "model.patch_generator.pos_embed",
    norm: "model.norm",
    mask_token: None,
    blocks: "model.blocks.",
    block: dinov2::FACEBOOKRESEARCH_BLOCK,
};

const CONDITIONER_MEAN: &str = "input_conditioner.norm_mean";
const CONDITIONER_STD: &str = "input_conditioner.norm_std";

/// Teacher adaptors and intermediate-layer normalisers: they do not touch the final features.
const UNUSED_PREFIXES: &[&str] = &[
    "adaptors.",
    "_heads.",
    "_feature_projections.",
    "_intermediate_feature_normalizer.",
    "inter_feature_normalizer.",
];

/// RADIO's state dict (`radio_model.` prefix optional): timm blocks under `model.`, a CPE patch
/// generator, and the input conditioner.
pub(super) fn map_checkpoint(map: TensorMap, cfg: &VitConfig) -> Result<VitParams> {
    let layout = Layout::Radio;
    let names = &NAMES;
    let mut stripped = TensorMap::new();
    for (k, v) in map {
        let k = k
            .strip_prefix("radio_model.")
            .map(str::to_string)
            .unwrap_or(k);
        // torch.hub's `.pth.tar` names the backbone `base_model.`; the HF repo `model.`.
        let k = match k.strip_prefix("base_model.") {
            Some(rest) => format!("model.{rest}"),
            None => k,
        };
        stripped.insert(k, v);
    }
    let mut keys = Keys::new(stripped);
    keys.skip_where(|k| UNUSED_PREFIXES.iter().any(|p| k.starts_with(p)) || k == "summary_idxs");
    let e = cfg.embed_dim;
    let patch_w = keys.need(&format!("{}.weight", names.patch));
    let patch_b = keys.take(&format!("{}.bias", names.patch));
    let tokens = keys.need(names.cls);
    let pos = keys.need(names.pos);
    let mean = keys.take(CONDITIONER_MEAN);
    let std = keys.take(CONDITIONER_STD);
    let norm = keys.pair(names.norm);
    // RADIO's optional FeatureNormalizer, applied to the patch features only.
    let fnorm = ["_feature_normalizer.", "feature_normalizer."]
        .iter()
        .find(|p| keys.contains(&format!("{p}mean")))
        .map(|p| p.to_string());
    let feature_normalizer = match fnorm {
        Some(p) => keys
            .need(&format!("{p}mean"))
            .zip(keys.need(&format!("{p}tx"))),
        None => None,
    };
    let blocks = take_blocks(&mut keys, cfg, names.blocks, &names.block)?;
    let skipped = keys.finish(layout)?;
    let (Some(patch_w), Some(tokens), Some(pos), Some(norm), Some(blocks)) =
        (patch_w, tokens, pos, norm, blocks)
    else {
        return Err(VitError::MissingKeys {
            layout: layout.to_string(),
            keys: vec!["(incomplete block)".into()],
        });
    };
    let tokens = tokens2d(names.cls, tokens, e)?;
    let n = tokens.dim(0).ctx("cls_token.token")?;
    if n != cfg.num_prefix_tokens() {
        return Err(VitError::Shape {
            name: names.cls.into(),
            expected: format!(
                "({} summary + {} registers, {e})",
                cfg.num_cls_tokens, cfg.num_registers
            ),
            got: vec![n, e],
        });
    }
    let cls = tokens
        .narrow(0, 0, cfg.num_cls_tokens)
        .ctx("summary tokens")?;
    let registers = (cfg.num_registers > 0)
        .then(|| tokens.narrow(0, cfg.num_cls_tokens, cfg.num_registers))
        .transpose()
        .ctx("register tokens")?;
    let (cls_pos, pos) = split_pos(names.pos, pos, e)?;
    if cls_pos.is_some() {
        return Err(VitError::Shape {
            name: names.pos.into(),
            expected: "a square grid (CPE)".into(),
            got: vec![pos.rows * pos.cols + 1, e],
        });
    }
    let conditioner = match (mean, std) {
        (Some(m), Some(s)) => Some((rgb(CONDITIONER_MEAN, m)?, rgb(CONDITIONER_STD, s)?)),
        _ => None,
    };
    Ok(VitParams {
        layout,
        patch_w: flatten_patch(&format!("{}.weight", names.patch), patch_w, cfg)?,
        patch_b,
        cls,
        cls_pos: None,
        registers,
        pos: Some(pos),
        blocks,
        norm,
        rope_periods: None,
        conditioner,
        feature_normalizer,
        skipped,
    })
}
