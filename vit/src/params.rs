//! What the encoder is built from: one checkpoint's tensors, whatever its layout, under one set
//! of names (see [`super::layout`] for the layouts read).

use candle_core::Tensor;

use crate::layout::Layout;
use crate::pos_embed::PosGrid;

pub struct BlockParams {
    pub norm1: (Tensor, Tensor),
    /// Fused `(3E, E)` q; k; v projection and its bias.
    pub qkv: (Tensor, Tensor),
    pub proj: (Tensor, Tensor),
    pub ls1: Option<Tensor>,
    pub norm2: (Tensor, Tensor),
    pub fc1: (Tensor, Tensor),
    pub fc2: (Tensor, Tensor),
    pub ls2: Option<Tensor>,
}

pub struct VitParams {
    pub layout: Layout,
    /// `(E, 3 * p * p)`, flattened as (channel, row, col) like a conv kernel.
    pub patch_w: Tensor,
    pub patch_b: Option<Tensor>,
    /// `(num_cls, E)`.
    pub cls: Tensor,
    /// Position of the CLS token when the checkpoint keeps it apart (dinov2, timm without
    /// `no_embed_class`, HF); timm's `no_embed_class` layout has it folded into `cls`.
    pub cls_pos: Option<Tensor>,
    /// `(num_registers, E)`.
    pub registers: Option<Tensor>,
    pub pos: Option<PosGrid>,
    pub blocks: Vec<BlockParams>,
    pub norm: (Tensor, Tensor),
    /// dinov3's stored `rope_embed.periods`.
    pub rope_periods: Option<Vec<f32>>,
    /// RADIO's input conditioner (mean, std), from the checkpoint.
    pub conditioner: Option<([f32; 3], [f32; 3])>,
    /// RADIO's feature normaliser `(mean (E), tx (E, E))`: patch features become
    /// `(f - mean) tx^T`.
    pub feature_normalizer: Option<(Tensor, Tensor)>,
    /// Keys skipped on purpose (reported, not used).
    pub skipped: Vec<String>,
}
