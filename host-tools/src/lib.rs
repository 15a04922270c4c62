//! # host-tools
//!
//! The host side of navpolicy: the `policy-tools` CLI and its library — checkpoint import,
//! folding and f16 quantisation into the firmware blob, trainer-parity verification, blob
//! inspection, benchmarks, and candle ViT feature extraction.

pub mod auto_plan;
pub mod bench;
pub mod blob_file;
pub mod checkpoint_file;
pub mod checkpoint_listing;
pub mod cmd;
pub mod cpu_time;
pub mod error;
pub mod extract;
pub mod fold;
pub mod hil;
pub mod input_check;
pub mod inspect;
pub mod link;
pub mod maps;
pub mod model_config;
pub mod name_map;
pub mod quantize;
pub mod replay;
pub mod sim_view;
pub mod stage_bisect;
pub mod trace;
pub mod trainer_checkpoint;
pub mod verify;
pub mod vit;
