//! The tools' error type: the library crates' errors as they are, and what the commands
//! themselves refuse. Every variant names the file, tensor, field or step at fault and keeps
//! the error it came from; the CLI maps any of them to exit status 2 ("bad input").
//!
//! policy-core's `BlobError` is held as a value, not as `source()`: that `no_std` crate does
//! not implement `Error` for it.

use std::path::PathBuf;

use blob_files::BlobFileError;
use checkpoint_import::ImportError;
use hil::{HilError, RunError};
use host_files::{FileError, InFile};
use host_transport::TransportError;
use policy_core::BlobError;
use quantize::QuantizeError;
use step_bench::BenchError;
use trace_parity::ParityError;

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
    /// `hil`: QEMU, the firmware or the link to it.
    #[error("hil: {0}")]
    Hil(#[from] HilError),
    #[error(transparent)]
    HilRun(#[from] RunError),
    /// `listen`: the serial port (no such device, a rate refused, the device gone).
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Bench(#[from] BenchError),
    #[error("verify report as JSON: {0}")]
    ReportJson(#[source] serde_json::Error),
    /// `bench --only NAME` matches none of the configs.
    #[error("--only {only} matches no config; the configs are: {}", .known.join(", "))]
    NoBenchConfig {
        only: String,
        known: Vec<&'static str>,
    },
}

impl From<BlobError> for ToolError {
    fn from(error: BlobError) -> Self {
        ToolError::Blob { path: None, error }
    }
}
