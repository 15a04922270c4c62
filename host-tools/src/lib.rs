//! # host-tools
//!
//! The host side of navpolicy: the `policy-tools` CLI and its library — checkpoint import,
//! folding and f16 quantisation into the firmware blob, trainer-parity verification, blob
//! inspection, benchmarks, and candle ViT feature extraction.

pub mod bench;
pub mod checkpoint;
pub mod commands;
pub mod error;
pub mod extract_cmd;
pub mod fold;
pub mod hil;
pub mod inspect;
pub mod link;
pub mod maps;
pub mod maps_cmd;
pub mod model_config;
pub mod quantize;
pub mod synthetic;
pub mod trace;
pub mod verify;
pub mod vit;
