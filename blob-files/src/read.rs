//! Blob files read into 4-byte aligned memory, which `Model::from_bytes` needs, and identified
//! by the SHA-256 of their bytes.

use std::io::Read;
use std::path::Path;

use policy_core::{AlignedBuf, Model};

use crate::BlobFileError;

/// Whether the file at `path` starts like a firmware blob (its magic bytes).
pub fn looks_like_blob(path: &Path) -> bool {
    let mut head = [0u8; 8];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok_and(|()| head == policy_core::blob::MAGIC)
}

/// Reads a blob into memory aligned for in-place reading.
pub fn read_blob(path: &Path) -> Result<AlignedBuf, BlobFileError> {
    let bytes = host_files::read_input("blob", path)?;
    Ok(AlignedBuf::from_bytes(&bytes))
}

/// Reads the model out of what `read_blob` returned; `path` names the blob in errors.
pub fn load_model<'a>(blob: &'a AlignedBuf, path: &Path) -> Result<Model<'a>, BlobFileError> {
    Model::from_bytes(blob.as_bytes()).map_err(|error| BlobFileError::Blob {
        path: Some(path.to_path_buf()),
        error,
    })
}

/// A blob's identity in reports: the model id the controller checks in the Hello (the SHA-256
/// of the blob's bytes, `firmware_bridge::ModelId`), lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    format!("{:x}", firmware_bridge::ModelId::of(bytes))
}
