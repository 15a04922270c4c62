//! # host-tools
//!
//! The host side of navpolicy: the `policy-tools` CLI and its library — checkpoint import,
//! folding and f16 quantisation into the firmware blob, trainer-parity verification, blob
//! inspection, benchmarks, and candle ViT feature extraction.

pub mod cmd;
pub mod cpu_time;
pub mod error;
pub mod extract;
pub mod maps;
pub mod sim_view;
pub mod vit;
