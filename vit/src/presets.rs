//! The published encoders by name: each family's module lists its own presets, and this is
//! the one place that gathers them (so the config types know no family).

use std::path::Path;

use crate::config::{Preset, VitConfig};
use crate::error::{Result, VitError};
use crate::{dinov2, dinov3, dune, radio, vc1};

/// The preset `encoder`, or the JSON `VitConfig` in `override_file` when one is given.
pub fn load(encoder: &str, override_file: Option<&Path>) -> Result<VitConfig> {
    let Some(path) = override_file else {
        return preset(encoder);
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

/// The published encoders of the paper, by name (each family's module lists its own).
pub fn preset(name: &str) -> Result<VitConfig> {
    let preset = presets().find(|p| p.name == name).ok_or_else(|| {
        VitError::Config(format!(
            "unknown encoder `{name}`; known: {}",
            preset_names().join(", ")
        ))
    })?;
    let cfg = (preset.config)(preset.size);
    cfg.validate()?;
    Ok(cfg)
}

fn presets() -> impl Iterator<Item = &'static Preset> {
    [
        dinov2::PRESETS,
        dune::PRESETS,
        vc1::PRESETS,
        dinov3::PRESETS,
        radio::PRESETS,
    ]
    .into_iter()
    .flatten()
}

/// Encoder names accepted by `--encoder`.
pub fn preset_names() -> Vec<&'static str> {
    presets().map(|p| p.name).collect()
}
