//! A trainer's checkpoint file as it was saved: safetensors (with its metadata), or a PyTorch
//! `.pt`/`.pth`/`.bin` holding the state dict itself or a dict with the state dict under
//! `state_dict`, `model_state_dict` or `model` next to optimizer state and config; and the
//! wrapper prefixes (`module.` of DDP, `actor_critic.` of a PPO agent) taken off its names.
//!
//! candle's pickle reader does the unpickling; it reads the whole `data.pkl` (optimizer state,
//! config dicts and all) and hands back the tensors of one dict, the top level or one key of it.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use host_files::FileError;

use crate::error::{CheckpointError, ImportError};

/// The keys under which trainers put the state dict, tried in this order when the top level of
/// a PyTorch file holds no tensors itself.
pub const STATE_DICT_KEYS: [&str; 3] = ["state_dict", "model_state_dict", "model"];

/// Prefixes that wrap every name of a module: `torch.nn.parallel.DistributedDataParallel` saves
/// `module.<name>`, a PPO agent saved whole `actor_critic.<name>`.
pub const WRAPPER_PREFIXES: [&str; 2] = ["module.", "actor_critic."];

/// Where in the file the tensors were found.
#[derive(Clone, Debug, PartialEq)]
pub enum Container {
    /// A safetensors file, with its `__metadata__` (sorted by key).
    Safetensors { metadata: BTreeMap<String, String> },
    /// A PyTorch pickle; `key` is the entry of the top-level dict that held the state dict
    /// (`None`: the top level is the state dict).
    Pickle { key: Option<String> },
}

/// The tensors of a checkpoint under the trainer's own names (wrapper prefixes removed).
#[derive(Debug)]
pub struct StateDict {
    pub container: Container,
    /// The wrapper prefixes removed, outermost first.
    pub stripped: Vec<String>,
    /// In name order.
    pub tensors: Vec<(String, Tensor)>,
}

impl StateDict {
    /// Reads `.safetensors`, or a PyTorch pickle (`.pt`, `.pth`, `.bin`) by extension.
    pub fn read(path: &Path) -> Result<Self, ImportError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        let (container, tensors) = match ext.as_str() {
            "safetensors" => read_safetensors(path)?,
            "pt" | "pth" | "bin" => read_pickle(path)?,
            other => return Err(CheckpointError::Extension(other.into()).into()),
        };
        let (stripped, mut tensors) = strip_wrappers(tensors);
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(StateDict {
            container,
            stripped,
            tensors,
        })
    }

    /// `safetensors`, `PyTorch pickle, state dict under "state_dict"`, `..., DDP prefix module.`.
    pub fn describe(&self) -> String {
        let mut s = match &self.container {
            Container::Safetensors { metadata } if metadata.is_empty() => "safetensors".into(),
            Container::Safetensors { metadata } => {
                let keys: Vec<&str> = metadata.keys().map(String::as_str).collect();
                format!("safetensors, metadata keys {keys:?}")
            }
            Container::Pickle { key: None } => "PyTorch pickle, the state dict itself".into(),
            Container::Pickle { key: Some(k) } => {
                format!("PyTorch pickle, state dict under {k:?}")
            }
        };
        for p in &self.stripped {
            s.push_str(&format!(", prefix `{p}` removed"));
        }
        s
    }
}

type Tensors = Vec<(String, Tensor)>;

fn read_safetensors(path: &Path) -> Result<(Container, Tensors), ImportError> {
    let bytes = host_files::read_input("checkpoint", path)?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| CheckpointError::Safetensors(candle_core::Error::wrap(e)))?;
    let metadata = meta
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect();
    let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
        .map_err(CheckpointError::Safetensors)?
        .into_iter()
        .collect();
    Ok((Container::Safetensors { metadata }, tensors))
}

fn read_pickle(path: &Path) -> Result<(Container, Tensors), ImportError> {
    // candle's pickle reader would report a missing file as a bad zip.
    let meta = std::fs::metadata(path).map_err(|e| FileError::input("checkpoint", path, e))?;
    if meta.is_dir() {
        let e = std::io::ErrorKind::IsADirectory.into();
        return Err(FileError::input("checkpoint", path, e).into());
    }
    let top = read_pickle_key(path, None).map_err(CheckpointError::Pickle)?;
    if !top.is_empty() {
        return Ok((Container::Pickle { key: None }, top));
    }
    for key in STATE_DICT_KEYS {
        // An absent key is an error from candle; the next key may be there.
        if let Ok(t) = read_pickle_key(path, Some(key)) {
            if !t.is_empty() {
                let key = Some(key.to_string());
                return Ok((Container::Pickle { key }, t));
            }
        }
    }
    Err(CheckpointError::NoStateDict {
        keys: &STATE_DICT_KEYS,
    }
    .into())
}

/// candle's pickle reader on one key. It indexes the pickle's tuples without checking their
/// length (`rebuild_args`), so a malformed file can make it panic; the fuzz target found one
/// within seconds. A malformed file is an error like any other here: the panic is caught and
/// reported with candle's message.
fn read_pickle_key(path: &Path, key: Option<&str>) -> candle_core::Result<Tensors> {
    std::panic::catch_unwind(|| candle_core::pickle::read_all_with_key(path, key)).unwrap_or_else(
        |panic| {
            let why = panic
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| panic.downcast_ref::<&str>().copied())
                .unwrap_or("no message");
            Err(candle_core::Error::Msg(format!(
                "malformed pickle (candle's reader gave up: {why})"
            )))
        },
    )
}

/// Removes each wrapper prefix that every name carries, repeatedly (DDP around a PPO agent is
/// `module.actor_critic.`).
fn strip_wrappers(mut tensors: Tensors) -> (Vec<String>, Tensors) {
    let mut stripped = Vec::new();
    while let Some(p) = WRAPPER_PREFIXES
        .iter()
        .find(|p| !tensors.is_empty() && tensors.iter().all(|(n, _)| n.starts_with(**p)))
    {
        for (n, _) in tensors.iter_mut() {
            n.drain(..p.len());
        }
        stripped.push(p.to_string());
    }
    (stripped, tensors)
}

/// `f32`, `f16`, `bf16`, ... as PyTorch spells them.
pub fn dtype_name(d: DType) -> &'static str {
    match d {
        DType::U8 => "uint8",
        DType::U32 => "uint32",
        DType::I64 => "int64",
        DType::BF16 => "bfloat16",
        DType::F16 => "float16",
        DType::F32 => "float32",
        DType::F64 => "float64",
        _ => "other",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t() -> Tensor {
        Tensor::zeros(1, DType::F32, &Device::Cpu).unwrap()
    }

    #[test]
    fn wrappers_are_stripped_only_when_every_name_has_them() {
        let names = |v: &[&str]| v.iter().map(|n| (n.to_string(), t())).collect::<Tensors>();
        let (s, out) = strip_wrappers(names(&["module.actor_critic.a", "module.actor_critic.b"]));
        assert_eq!(s, ["module.", "actor_critic."]);
        assert_eq!(out[0].0, "a");
        let (s, out) = strip_wrappers(names(&["module.a", "b"]));
        assert!(s.is_empty());
        assert_eq!(out[0].0, "module.a");
    }

    /// A PyTorch zip whose `data.pkl` is `pickle`.
    fn torch_zip(pickle: &[u8]) -> Vec<u8> {
        use std::io::Write;
        let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
        let stored = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        zip.start_file("archive/data.pkl", stored).unwrap();
        zip.write_all(pickle).unwrap();
        zip.finish().unwrap().into_inner()
    }

    /// `{"w": torch._utils._rebuild_tensor_v2(0, 0, 0)}`: three arguments where PyTorch writes
    /// six. candle's reader indexes the fourth without a check and panics; this is the
    /// checkpoint fuzz target's finding, which must be an error that names the file.
    #[test]
    fn a_short_tensor_rebuild_is_an_error_not_a_panic() {
        let mut p = b"\x80\x02}X\x01\x00\x00\x00w".to_vec();
        p.extend_from_slice(b"ctorch._utils\n_rebuild_tensor_v2\n");
        p.extend_from_slice(b"K\x00K\x00K\x00\x87Rs.");
        let path = std::env::temp_dir().join(format!("short-rebuild-{}.pt", std::process::id()));
        std::fs::write(&path, torch_zip(&p)).unwrap();
        let got = crate::trainer_checkpoint::Checkpoint::load(&path);
        let _ = std::fs::remove_file(&path);
        let e = got
            .expect_err("a malformed pickle must be refused")
            .to_string();
        assert!(e.contains("malformed pickle"), "{e}");
        assert!(e.contains("short-rebuild"), "the error names the file: {e}");
    }
}
