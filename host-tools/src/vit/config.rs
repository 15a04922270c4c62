//! Encoder configurations: the families, their published sizes, and what differs between them.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::error::{Result, VitError};

/// ImageNet statistics (DINOv2, DUNE, VC-1, DINOv3).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
/// OpenAI CLIP statistics: RADIO's default input conditioner.
pub const CLIP_MEAN: [f32; 3] = [0.481_454_66, 0.457_827_5, 0.408_210_73];
pub const CLIP_STD: [f32; 3] = [0.268_629_54, 0.261_302_6, 0.275_777_1];

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    /// DINOv2 (with or without registers), facebookresearch/dinov2 layout.
    Dinov2,
    /// DUNE: the DINOv2 encoder layout with 4 registers, trained at 336.
    Dune,
    /// VC-1: an MAE ViT in the timm layout.
    Vc1,
    /// DINOv3: RoPE instead of absolute positions, storage tokens.
    Dinov3,
    /// AM-RADIO v2.5: linear patch embedding, CPE positions, summary tokens + registers.
    Radio,
}

impl Family {
    pub fn name(self) -> &'static str {
        match self {
            Family::Dinov2 => "dinov2",
            Family::Dune => "dune",
            Family::Vc1 => "vc1",
            Family::Dinov3 => "dinov3",
            Family::Radio => "radio",
        }
    }
}

/// How a learned absolute position grid is resampled to the input's patch grid.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PosInterp {
    /// `F.interpolate(mode="bicubic")`. With `offset > 0`, DINOv2's historical
    /// `scale_factor=((h0 + offset) / M, (w0 + offset) / M)` call, whose kernel then uses
    /// `1 / scale_factor` (not `M / h0`) to map coordinates; with `offset == 0`, `size=(h0, w0)`.
    Bicubic { antialias: bool, offset: f64 },
    /// RADIO's cropped position embedding (eval mode): bilinear resize of the whole grid to a
    /// square of the larger input dimension, then the top-left `h0 x w0` window.
    Cpe { align_corners: bool },
    /// No absolute positions (DINOv3 uses RoPE).
    None,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VitConfig {
    pub family: Family,
    pub embed_dim: usize,
    pub depth: usize,
    pub num_heads: usize,
    pub patch_size: usize,
    pub layer_norm_eps: f64,
    /// Leading summary tokens: 1 CLS for most; RADIO has one per teacher.
    pub num_cls_tokens: usize,
    /// Registers (DINOv2-reg, DUNE, RADIO) or storage tokens (DINOv3).
    pub num_registers: usize,
    /// Whether each block carries LayerScale (`ls1`, `ls2`).
    pub layer_scale: bool,
    pub pos_interp: PosInterp,
    /// DINOv3 RoPE base (periods `base ** (4 i / head_dim)`); `None` for absolute positions.
    #[serde(default)]
    pub rope_base: Option<f64>,
    /// Input size (height, width) the encoder is fed.
    pub input_size: [usize; 2],
    pub mean: [f32; 3],
    pub std: [f32; 3],
}

impl VitConfig {
    pub fn head_dim(&self) -> usize {
        self.embed_dim / self.num_heads
    }

    pub fn grid(&self) -> (usize, usize) {
        (
            self.input_size[0] / self.patch_size,
            self.input_size[1] / self.patch_size,
        )
    }

    pub fn validate(&self) -> Result<()> {
        if self.num_heads == 0 || !self.embed_dim.is_multiple_of(self.num_heads) {
            return Err(VitError::Config(format!(
                "num_heads {} must divide embed_dim {}",
                self.num_heads, self.embed_dim
            )));
        }
        if self.rope_base.is_some() && !self.head_dim().is_multiple_of(4) {
            return Err(VitError::Config(format!(
                "RoPE needs head_dim divisible by 4, got {}",
                self.head_dim()
            )));
        }
        if self.patch_size == 0
            || self.input_size[0] < self.patch_size
            || self.input_size[1] < self.patch_size
        {
            return Err(VitError::Config(format!(
                "input_size {:?} smaller than patch_size {}",
                self.input_size, self.patch_size
            )));
        }
        if self.num_cls_tokens == 0 {
            return Err(VitError::Config("num_cls_tokens must be at least 1".into()));
        }
        Ok(())
    }

    /// Prefix tokens (CLS/summary + registers) that precede the patches inside the model.
    pub fn num_prefix_tokens(&self) -> usize {
        self.num_cls_tokens + self.num_registers
    }

    /// The preset `encoder`, or the JSON `VitConfig` in `override_file` when one is given.
    pub fn load(encoder: &str, override_file: Option<&Path>) -> Result<VitConfig> {
        let Some(path) = override_file else {
            return VitConfig::preset(encoder);
        };
        let text = std::fs::read_to_string(path).map_err(|e| VitError::Io {
            path: path.into(),
            message: e.to_string(),
        })?;
        let cfg: VitConfig = serde_json::from_str(&text)
            .map_err(|e| VitError::Config(format!("{}: {e}", path.display())))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The published encoders of the paper, by name (see [`PRESETS`]).
    pub fn preset(name: &str) -> Result<VitConfig> {
        let (fam, size) = PRESETS
            .iter()
            .find(|(n, _, _)| *n == name)
            .map(|(_, f, s)| (*f, *s))
            .ok_or_else(|| {
                let names: Vec<&str> = PRESETS.iter().map(|(n, _, _)| *n).collect();
                VitError::Config(format!(
                    "unknown encoder `{name}`; known: {}",
                    names.join(", ")
                ))
            })?;
        let (embed_dim, num_heads) = match size {
            Size::Small => (384, 6),
            Size::Base => (768, 12),
        };
        let base = VitConfig {
            family: Family::Dinov2,
            embed_dim,
            depth: 12,
            num_heads,
            patch_size: 14,
            layer_norm_eps: 1e-6,
            num_cls_tokens: 1,
            num_registers: 0,
            layer_scale: true,
            pos_interp: PosInterp::Bicubic {
                antialias: false,
                offset: 0.1,
            },
            rope_base: None,
            input_size: [224, 224],
            mean: IMAGENET_MEAN,
            std: IMAGENET_STD,
        };
        let cfg = match fam {
            Preset::Dinov2 => base,
            // torch.hub's `*_reg` models are built with antialias on and no offset.
            Preset::Dinov2Reg => VitConfig {
                num_registers: 4,
                pos_interp: PosInterp::Bicubic {
                    antialias: true,
                    offset: 0.0,
                },
                ..base
            },
            // DUNE's encoder keeps dinov2's defaults (antialias off, offset 0.1).
            Preset::Dune => VitConfig {
                family: Family::Dune,
                num_registers: 4,
                input_size: [336, 336],
                ..base
            },
            Preset::Vc1 => VitConfig {
                family: Family::Vc1,
                patch_size: 16,
                layer_scale: false,
                pos_interp: PosInterp::Bicubic {
                    antialias: true,
                    offset: 0.0,
                },
                ..base
            },
            Preset::Dinov3 => VitConfig {
                family: Family::Dinov3,
                patch_size: 16,
                layer_norm_eps: 1e-5,
                num_registers: 4,
                pos_interp: PosInterp::None,
                rope_base: Some(100.0),
                ..base
            },
            Preset::Radio => VitConfig {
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
                ..base
            },
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

#[derive(Clone, Copy)]
enum Size {
    Small,
    Base,
}

#[derive(Clone, Copy)]
enum Preset {
    Dinov2,
    Dinov2Reg,
    Dune,
    Vc1,
    Dinov3,
    Radio,
}

/// Encoder names accepted by `--encoder`. VC-1 and RADIO v2.5 were published without a ViT-S.
const PRESETS: &[(&str, Preset, Size)] = &[
    ("dinov2-vits14", Preset::Dinov2, Size::Small),
    ("dinov2-vitb14", Preset::Dinov2, Size::Base),
    ("dinov2-vits14-reg", Preset::Dinov2Reg, Size::Small),
    ("dinov2-vitb14-reg", Preset::Dinov2Reg, Size::Base),
    ("dune-vits14", Preset::Dune, Size::Small),
    ("dune-vitb14", Preset::Dune, Size::Base),
    ("vc1-vitb16", Preset::Vc1, Size::Base),
    ("dinov3-vits16", Preset::Dinov3, Size::Small),
    ("dinov3-vitb16", Preset::Dinov3, Size::Base),
    ("radio-v2.5-b16", Preset::Radio, Size::Base),
];

pub fn preset_names() -> Vec<&'static str> {
    PRESETS.iter().map(|(n, _, _)| *n).collect()
}
