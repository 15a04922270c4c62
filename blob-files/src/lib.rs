//! # blob-files
//!
//! The firmware blob as a file on the host: read into aligned memory and loaded
//! ([`read`]), described ([`inspect`]), and signed with Ed25519 as the firmware's boot check
//! expects ([`signing`]).

pub mod inspect;
pub mod read;
pub mod signing;

use std::path::{Path, PathBuf};

use host_files::{FileError, InFile};
use policy_core::BlobError;

pub use inspect::tensor_name;
pub use read::{load_model, looks_like_blob, read_blob, sha256_hex};

#[derive(Debug, thiserror::Error)]
pub enum BlobFileError {
    #[error(transparent)]
    File(#[from] FileError),
    /// policy-core rejected a blob it read.
    #[error("blob: {}{error}", InFile(.path))]
    Blob {
        path: Option<PathBuf>,
        error: BlobError,
    },
    /// A key or signature file is unusable, or a fresh signature did not verify (`keygen`,
    /// `sign`, `check-signature`); the message names the file.
    #[error("signing: {0}")]
    Signing(String),
}

impl BlobFileError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        FileError::io(path, source).into()
    }
}
