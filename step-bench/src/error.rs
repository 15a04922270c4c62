//! Why a benchmark could not run: the blob it built, the step, or the PyTorch side.

use std::path::PathBuf;

use blob_files::BlobFileError;
use policy_core::{BlobError, StepError};

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    BlobFile(#[from] BlobFileError),
    /// policy-core refused the random blob being written (a bug of the benchmark's own).
    #[error("blob: {0}")]
    Blob(BlobError),
    /// policy-core refused a step.
    #[error("step: {0}")]
    Step(StepError),
    /// `bench --torch PYTHON`: the Python could not be started.
    #[error("running {}: {source}", .python.display())]
    TorchSpawn {
        python: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `bench --torch PYTHON`: that Python cannot import torch.
    #[error(
        "{} cannot import torch: create the Python environment with scripts/setup_venv.sh \
         and pass --torch .venv/bin/python",
        .python.display()
    )]
    TorchMissing { python: PathBuf },
    #[error("bench_step.py for {config} failed: {stderr}")]
    TorchFailed { config: String, stderr: String },
    #[error("bench_step.py output: {0}")]
    TorchOutput(#[source] serde_json::Error),
    #[error("bench_step.py printed no median_step_ms: {line}")]
    TorchNoMedian { line: String },
}

impl From<BlobError> for BenchError {
    fn from(error: BlobError) -> Self {
        BenchError::Blob(error)
    }
}

impl From<StepError> for BenchError {
    fn from(error: StepError) -> Self {
        BenchError::Step(error)
    }
}
