//! Blob and report files on disk: written atomically (temp file in the same folder, then
//! rename), so a failed command leaves no partial file behind; read into 4-byte aligned memory,
//! which `Model::from_bytes` needs.

use std::path::Path;

use policy_core::{AlignedBuf, Model};

use crate::error::ToolError;

/// Writes `bytes` to `path` atomically (temp file in the same folder, then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ToolError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes).map_err(|e| ToolError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        ToolError::io(path, e)
    })
}

/// Reads a blob into memory aligned for in-place reading.
pub fn read_blob(path: &Path) -> Result<AlignedBuf, ToolError> {
    let bytes = std::fs::read(path).map_err(|e| ToolError::io(path, e))?;
    Ok(AlignedBuf::from_bytes(&bytes))
}

/// Reads the model out of what `read_blob` returned; `path` names the blob in errors.
pub fn load_model<'a>(blob: &'a AlignedBuf, path: &Path) -> Result<Model<'a>, ToolError> {
    Model::from_bytes(blob.as_bytes()).map_err(|error| ToolError::Blob {
        path: Some(path.to_path_buf()),
        error,
    })
}
