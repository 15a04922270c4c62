//! Why a checkpoint could not become a blob at the plan asked for.

use std::path::{Path, PathBuf};

use checkpoint_import::ImportError;
use host_files::InFile;
use policy_core::blob::TensorId;
use policy_core::BlobError;
use trace_parity::ParityError;

#[derive(Debug, thiserror::Error)]
pub enum QuantizeError {
    /// The checkpoint or its config (folding refuses a checkpoint that does not fit).
    #[error(transparent)]
    Import(#[from] ImportError),
    /// Replaying the trace a plan is measured on.
    #[error(transparent)]
    Parity(#[from] ParityError),
    /// policy-core rejected a blob being written, or one it read back.
    #[error("blob: {}{error}", InFile(.path))]
    Blob {
        path: Option<PathBuf>,
        error: BlobError,
    },
    /// Folded values beyond f16's range would be Inf on the robot.
    #[error(
        "blob: {}tensor {tensor} has {count} values beyond f16's range (|x| > 65504)",
        InFile(.path)
    )]
    F16Overflow {
        path: Option<PathBuf>,
        tensor: String,
        count: usize,
    },
    /// A precision plan that cannot be written: each entry names a tensor and why.
    #[error("precision plan refused: {}", .tensors.join("; "))]
    PlanRefused { tensors: Vec<String> },
    /// Folding produced a tensor the blob layout of the config has no place for.
    #[error("blob: folded tensor {tensor} is not in the blob layout")]
    NotInBlobLayout { tensor: TensorId },
}

impl QuantizeError {
    /// Names the checkpoint file a checkpoint or blob error came from, where it does not say
    /// yet.
    pub fn in_file(self, file: &Path) -> Self {
        let named = |path: Option<PathBuf>| path.or_else(|| Some(file.to_path_buf()));
        match self {
            QuantizeError::Import(e) => QuantizeError::Import(e.in_file(file)),
            QuantizeError::Blob { path, error } => QuantizeError::Blob {
                path: named(path),
                error,
            },
            QuantizeError::F16Overflow {
                path,
                tensor,
                count,
            } => QuantizeError::F16Overflow {
                path: named(path),
                tensor,
                count,
            },
            other => other,
        }
    }

    /// The checkpoint error inside, changed by `f` (a misfit's summary line, say).
    pub fn map_import(self, f: impl FnOnce(ImportError) -> ImportError) -> Self {
        match self {
            QuantizeError::Import(e) => QuantizeError::Import(f(e)),
            other => other,
        }
    }
}

impl From<BlobError> for QuantizeError {
    fn from(error: BlobError) -> Self {
        QuantizeError::Blob { path: None, error }
    }
}
