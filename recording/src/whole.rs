//! Reading a recording whole, for the readers (replay, frames): the file's bytes, refused
//! unless they open and close with MCAP's magic.

use std::path::Path;

use crate::error::RecordingError;

/// The bytes of the recording at `path`. A recording is renamed into place only once its
/// footer is written: without the closing magic the file was cut (copied while written,
/// truncated), not merely short.
pub(crate) fn read_whole(path: &Path) -> Result<Vec<u8>, RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordingError::NotMcap {
            path: path.to_path_buf(),
        });
    }
    if bytes.len() < 2 * mcap::MAGIC.len() || !bytes.ends_with(mcap::MAGIC) {
        return Err(cut_short(
            path,
            format!("{} bytes, no closing MCAP magic", bytes.len()),
        ));
    }
    Ok(bytes)
}

/// The recording at `path` is cut short: `message` says where.
pub(crate) fn cut_short(path: &Path, message: String) -> RecordingError {
    RecordingError::CutShort {
        path: path.to_path_buf(),
        message,
    }
}
