//! The tools' error type: the library crates' errors as they are, and what the commands
//! themselves refuse. Every variant names the file, tensor, field or step at fault and keeps
//! the error it came from; the CLI maps any of them to exit status 2 ("bad input").
//!
//! policy-core's and firmware-bridge's errors (`BlobError`, `StepError`, `WireError`) are held
//! as values but not as `source()`: those `no_std` crates do not implement `Error` for them.

use std::path::{Path, PathBuf};

use blob_files::BlobFileError;
use checkpoint_import::ImportError;
use firmware_bridge::link::LinkError;
use firmware_bridge::wire::WireError;
use host_files::{FileError, InFile};
use policy_core::{BlobError, StepError};
use quantize::QuantizeError;
use step_bench::BenchError;
use trace_parity::{AtStep, ParityError};

use hil::{HilError, RunError};

#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    #[error(transparent)]
    File(#[from] FileError),
    #[error(transparent)]
    BlobFile(#[from] BlobFileError),
    #[error(transparent)]
    Import(#[from] ImportError),
    #[error(transparent)]
    Parity(#[from] ParityError),
    #[error(transparent)]
    Quantize(#[from] QuantizeError),
    /// `-o` names an existing file that is not a blob.
    #[error(
        "the output {} exists and is not a firmware blob: refusing to overwrite it \
         (give --force to replace it)",
        .path.display()
    )]
    OutputNotBlob { path: PathBuf },
    /// policy-core rejected a blob it read, or one being written.
    #[error("blob: {}{error}", InFile(.path))]
    Blob {
        path: Option<PathBuf>,
        error: BlobError,
    },
    /// `verify --config` describes another model than the blob.
    #[error("config {}: describes another model than the blob; give the blob's own config.json", .path.display())]
    ConfigNotOfBlob { path: PathBuf },
    /// policy-core refused a step (`step` is the trace step, where there is one).
    #[error("step: {}{error}", AtStep(.step))]
    Step {
        step: Option<usize>,
        error: StepError,
    },
    /// A host message could not be encoded for the link.
    #[error("link encoding: {0}")]
    Link(#[source] WireError),
    /// The controller's end of the link refused what the host sent.
    #[error("link: {0}")]
    LinkRefused(#[source] LinkError),
    /// `hil`: QEMU, the firmware or the link to it.
    #[error("hil: {0}")]
    Hil(#[from] HilError),
    #[error(transparent)]
    HilRun(#[from] RunError),
    #[error(transparent)]
    Bench(#[from] BenchError),
    #[error("verify report as JSON: {0}")]
    ReportJson(#[source] serde_json::Error),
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
    /// `bench --only NAME` matches none of the configs.
    #[error("--only {only} matches no config; the configs are: {}", .known.join(", "))]
    NoBenchConfig {
        only: String,
        known: Vec<&'static str>,
    },
    #[error("bench_step.py for {config} failed: {stderr}")]
    TorchFailed { config: String, stderr: String },
    #[error("bench_step.py output: {0}")]
    TorchOutput(#[source] serde_json::Error),
    #[error("bench_step.py printed no median_step_ms: {line}")]
    TorchNoMedian { line: String },
}

impl ToolError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        FileError::io(path, source).into()
    }
}

impl From<BlobError> for ToolError {
    fn from(error: BlobError) -> Self {
        ToolError::Blob { path: None, error }
    }
}

impl From<StepError> for ToolError {
    fn from(error: StepError) -> Self {
        ToolError::Step { step: None, error }
    }
}

impl From<WireError> for ToolError {
    fn from(e: WireError) -> Self {
        ToolError::Link(e)
    }
}

impl From<LinkError> for ToolError {
    fn from(e: LinkError) -> Self {
        ToolError::LinkRefused(e)
    }
}
