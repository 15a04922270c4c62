//! Reading a published checkpoint (`.safetensors`, or a PyTorch `.pth`/`.pt` zip) into named
//! f32 tensors, whatever dtype they were saved in.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};

use crate::error::{Result, VitError};

/// Tensors by name, sorted so that error messages list keys in a stable order.
pub type TensorMap = BTreeMap<String, Tensor>;

/// `.pth` files often wrap the state dict (DUNE and MAE/VC-1: `model`; RADIO: `state_dict_ema`,
/// which its hub loader prefers, or `state_dict`).
/// The wrappers are tried first, then the top level: candle's reader complains on stderr about
/// every non-tensor value it meets, and a wrapper's sibling entries (`args`, ...) are not tensors.
const PTH_WRAPPER_KEYS: &[&str] = &["model", "state_dict_ema", "state_dict", "module", "teacher"];

pub fn load(path: &Path) -> Result<TensorMap> {
    let err = |message: String| VitError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let raw: Vec<(String, Tensor)> = match ext.as_str() {
        "safetensors" => candle_core::safetensors::load(path, &Device::Cpu)
            .map_err(|e| err(e.to_string()))?
            .into_iter()
            .collect(),
        "pth" | "pt" | "bin" => load_pth(path).map_err(err)?,
        other => {
            return Err(err(format!(
                "unknown checkpoint extension `.{other}` (expected .safetensors, .pth or .pt)"
            )))
        }
    };
    let mut out = TensorMap::new();
    for (name, t) in raw {
        let t = if t.dtype() == DType::F32 {
            t
        } else {
            t.to_dtype(DType::F32)
                .map_err(|e| err(format!("{name}: {e}")))?
        };
        out.insert(name, t);
    }
    if out.is_empty() {
        return Err(err("no tensors found".into()));
    }
    Ok(out)
}

fn load_pth(path: &Path) -> std::result::Result<Vec<(String, Tensor)>, String> {
    let mut last_err = None;
    for key in PTH_WRAPPER_KEYS
        .iter()
        .map(|k| Some(*k))
        .chain(std::iter::once(None))
    {
        match candle_core::pickle::read_all_with_key(path, key) {
            Ok(v) if !v.is_empty() => return Ok(v),
            Ok(_) => {}
            Err(e) => last_err = Some(e.to_string()),
        }
    }
    Err(last_err.unwrap_or_else(|| {
        format!("no tensors at the top level nor under any of {PTH_WRAPPER_KEYS:?}")
    }))
}
