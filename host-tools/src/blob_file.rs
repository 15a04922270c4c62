//! Blob and report files on disk: written atomically (temp file in the same folder, then
//! rename), so a failed command leaves no partial file behind; read into 4-byte aligned memory,
//! which `Model::from_bytes` needs; identified by the SHA-256 of their bytes.

use std::io::Read;
use std::path::{Path, PathBuf};

use policy_core::{AlignedBuf, Model};

use crate::error::ToolError;

/// The temp file `write_atomic` writes before renaming it to `path`.
fn temp_path(path: &Path) -> PathBuf {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    dir.join(format!(".{name}.tmp{}", std::process::id()))
}

/// Writes `bytes` to `path` atomically (temp file in the same folder, then rename). Errors
/// name `path`, the file the user asked for, not the temp file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ToolError> {
    let output = |source| ToolError::Output {
        path: path.to_path_buf(),
        source,
    };
    if path.is_dir() {
        return Err(output(std::io::ErrorKind::IsADirectory.into()));
    }
    if let Some(e) = missing_folder(path) {
        return Err(output(e));
    }
    let tmp = temp_path(path);
    std::fs::write(&tmp, bytes).map_err(output)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        output(e)
    })
}

/// The folder an output would go into, when it does not exist: named in the error rather than
/// a bare "no such file or directory" (outputs are never written into folders made on the fly,
/// so a mistyped path does not scatter files).
fn missing_folder(path: &Path) -> Option<std::io::Error> {
    let folder = path.parent().filter(|p| !p.as_os_str().is_empty())?;
    (!folder.is_dir())
        .then(|| std::io::Error::other(format!("the folder {} does not exist", folder.display())))
}

/// Fails as `write_atomic` would, before a command does its work: a report or blob that cannot
/// be written is known before the checks run, not after they printed PASS.
pub fn check_writable(path: &Path) -> Result<(), ToolError> {
    let output = |source| ToolError::Output {
        path: path.to_path_buf(),
        source,
    };
    if path.is_dir() {
        return Err(output(std::io::ErrorKind::IsADirectory.into()));
    }
    if let Some(e) = missing_folder(path) {
        return Err(output(e));
    }
    let tmp = temp_path(path);
    std::fs::write(&tmp, []).map_err(output)?;
    let _ = std::fs::remove_file(&tmp);
    Ok(())
}

/// Refuses an `output` that is one of the command's `inputs` (each named by what it is).
pub fn refuse_input_as_output(
    output: &Path,
    inputs: &[(&'static str, &Path)],
) -> Result<(), ToolError> {
    let Ok(out) = output.canonicalize() else {
        return Ok(());
    };
    for &(what, input) in inputs {
        if input.canonicalize().is_ok_and(|i| i == out) {
            return Err(ToolError::OutputIsInput {
                output: output.to_path_buf(),
                what,
                input: input.to_path_buf(),
            });
        }
    }
    Ok(())
}

/// Whether the file at `path` starts like a firmware blob (its magic bytes).
pub fn looks_like_blob(path: &Path) -> bool {
    let mut head = [0u8; 8];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok_and(|()| head == policy_core::blob::MAGIC)
}

/// Reads a blob into memory aligned for in-place reading.
pub fn read_blob(path: &Path) -> Result<AlignedBuf, ToolError> {
    let bytes = std::fs::read(path).map_err(|e| ToolError::input("blob", path, e))?;
    Ok(AlignedBuf::from_bytes(&bytes))
}

/// Reads the model out of what `read_blob` returned; `path` names the blob in errors.
pub fn load_model<'a>(blob: &'a AlignedBuf, path: &Path) -> Result<Model<'a>, ToolError> {
    Model::from_bytes(blob.as_bytes()).map_err(|error| ToolError::Blob {
        path: Some(path.to_path_buf()),
        error,
    })
}

/// A blob's identity in reports: the model id the controller checks in the Hello (the SHA-256
/// of the blob's bytes, `firmware_bridge::ModelId`), lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    format!("{:x}", firmware_bridge::ModelId::of(bytes))
}
