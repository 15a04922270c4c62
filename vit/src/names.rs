//! The tensor names of the published layouts, as tables the family modules fill in: what a
//! layout calls each part of the encoder and of a block.

/// Where a layout keeps each part of the encoder: tensor names, or prefixes of a `.weight` /
/// `.bias` pair.
pub(crate) struct LayoutNames {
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

/// The names of one block's tensors, after its `{prefix}{i}.`.
pub(crate) struct BlockNames {
    pub norm1: &'static str,
    pub qkv: Qkv,
    pub proj: &'static str,
    pub ls1: &'static str,
    pub norm2: &'static str,
    pub fc1: &'static str,
    pub fc2: &'static str,
    pub ls2: &'static str,
}

/// How a block stores its attention input projection.
pub(crate) enum Qkv {
    Fused(&'static str),
    Split {
        q: &'static str,
        k: &'static str,
        v: &'static str,
    },
}
