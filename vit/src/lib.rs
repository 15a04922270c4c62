//! # vit
//!
//! Frozen ViT feature extraction with candle, matched to the families' PyTorch code, and the
//! features files `policy-tools extract` writes ([`extract`]).
//!
//! Families (see [`presets`] for the names): DINOv2 /14 with and without 4
//! registers, DUNE /14 (DINOv2 layout, 4 registers, 336 px), VC-1 (MAE ViT-B/16, timm layout),
//! DINOv3 /16 (RoPE, 4 storage tokens) and AM-RADIO v2.5 /16 (linear patch embedding, CPE
//! positions, summary tokens + registers, input conditioner). Each family's module
//! (`dinov2`, `dune`, `vc1`, `dinov3`, `radio`) owns its presets and the tensor names of its
//! checkpoint layouts ([`names`] holds their types); `checkpoint_map` tells the layouts
//! ([`layout`]) apart and maps any of them onto [`params::VitParams`], with the shared key
//! handling in `keys`.
//!
//! What matches PyTorch and how: LayerNorm eps per family and two-pass statistics
//! ([`block::LayerNorm`]); erf GELU; `F.interpolate` bicubic with and without antialias and
//! DINOv2's `interpolate_offset` ([`interpolate`], [`pos_embed`]); token order
//! `[CLS/summary, registers, patches]` inside the model; non-square inputs.
//!
//! Output order ([`encoder::DenseTokens`]): patch tokens row-major, then registers; the
//! CLS/summary tokens separately.
//!
//! Speed: the matmuls are candle's (the `gemm` crate, with its AVX-512 kernels switched on, see
//! vit's Cargo.toml); the steps around them run as fused kernels in [`ops`] (LayerNorm,
//! GELU, softmax, bias and residual in place). A ViT-B/14 forward at 224 x 224 is about
//! PyTorch eager's CPU time on one core (0.92x on Zen 1, 1.01x on an AVX-512 Xeon;
//! `vit/reference/bench_vit.py`).
//!
//! Not covered: SwiGLU MLPs (DINOv2 ViT-g, DINOv3 ViT-S+/H+), DINOv3's untied CLS/patch norms
//! (7B), RADIO's spectral-reparametrised training checkpoints, transformers' `RadioModel`
//! (C-RADIOv4) naming.

pub mod bench;
pub mod block;
mod checkpoint_map;
pub mod config;
pub mod cpu_time;
mod dinov2;
mod dinov3;
mod dune;
pub mod encoder;
pub mod error;
pub mod extract;
pub mod interpolate;
mod keys;
pub mod layout;
mod names;
pub mod ops;
pub mod params;
pub mod pos_embed;
pub mod preprocess;
pub mod presets;
mod radio;
pub mod rope;
mod vc1;
pub mod weights_file;

pub use checkpoint_map::map_checkpoint;
pub use config::{Family, PosInterp, VitConfig};
pub use encoder::{DenseTokens, VitEncoder};
pub use error::VitError;
pub use layout::Layout;
pub use preprocess::Preprocess;
pub use presets::{load, preset, preset_names};
