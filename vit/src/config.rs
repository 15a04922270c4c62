//! Encoder configurations: the families, their published sizes, and what differs between them.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::error::{Result, VitError};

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
    /// Whatever the code that publishes the checkpoint's layout does
    /// ([`crate::Layout::pos_rule`]); the encoder resolves it when it loads the checkpoint.
    FromLayout,
}

impl fmt::Display for PosInterp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let on_off = |b: bool| if b { "on" } else { "off" };
        match *self {
            PosInterp::Bicubic { antialias, offset } if offset > 0.0 => write!(
                f,
                "bicubic, scale factor (grid + {offset}) / table, antialias {}",
                on_off(antialias)
            ),
            PosInterp::Bicubic { antialias, .. } => {
                write!(
                    f,
                    "bicubic to the grid size, antialias {}",
                    on_off(antialias)
                )
            }
            PosInterp::Cpe { align_corners } => write!(
                f,
                "bilinear to a square of the longer side, top-left window, align_corners {}",
                on_off(align_corners)
            ),
            PosInterp::None => f.write_str("no position table"),
            PosInterp::FromLayout => f.write_str("the checkpoint layout's rule"),
        }
    }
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
}

/// The published ViT sizes the presets come in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Size {
    Small,
    Base,
}

impl Size {
    pub(crate) fn embed_dim_and_heads(self) -> (usize, usize) {
        match self {
            Size::Small => (384, 6),
            Size::Base => (768, 12),
        }
    }
}

/// A name accepted by `--encoder`, and how its family builds the config at that size.
pub(crate) struct Preset {
    pub name: &'static str,
    pub size: Size,
    pub config: fn(Size) -> VitConfig,
}

impl Preset {
    pub(crate) const fn new(name: &'static str, size: Size, config: fn(Size) -> VitConfig) -> Self {
        Preset { name, size, config }
    }
}
