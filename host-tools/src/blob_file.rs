//! Blob and report files on disk: written atomically (temp file in the same folder, then
//! rename), so a failed command leaves no partial file behind; read into 4-byte aligned memory,
//! which `Model::from_bytes` needs.

use std::path::Path;

use policy_core::Model;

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
pub fn read_blob(path: &Path) -> Result<Vec<u32>, ToolError> {
    let bytes = std::fs::read(path).map_err(|e| ToolError::io(path, e))?;
    Ok(aligned_words(&bytes))
}

/// Copies blob bytes into a 4-byte aligned buffer (what `Model::from_bytes` needs): the words,
/// zero-padded, then the byte length as the last word.
pub fn aligned_words(bytes: &[u8]) -> Vec<u32> {
    let mut words = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
    words.push(bytes.len() as u32);
    words
}

/// The blob bytes of what `read_blob` returned.
pub fn blob_bytes(words: &[u32]) -> &[u8] {
    let (len, body) = words
        .split_last()
        .map(|(l, b)| (*l as usize, b))
        .unwrap_or((0, &[]));
    &bytemuck::cast_slice::<u32, u8>(body)[..len]
}

/// Reads the model out of what `read_blob` returned; `path` names the blob in errors.
pub fn load_model<'a>(words: &'a [u32], path: &Path) -> Result<Model<'a>, ToolError> {
    Model::from_bytes(blob_bytes(words)).map_err(|error| ToolError::Blob {
        path: Some(path.to_path_buf()),
        error,
    })
}
