//! Outputs written atomically (temp file in the same folder, then rename), so a failed
//! command leaves no partial file behind; and the checks that refuse an output before a
//! command does its work.

use std::path::{Path, PathBuf};

use crate::FileError;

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
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    let tmp = temp_file_for(path)?;
    std::fs::write(&tmp, bytes).map_err(|e| FileError::output(path, e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        FileError::output(path, e)
    })
}

/// The temp file beside `path`, once `path` is known to be a file in a folder that exists.
fn temp_file_for(path: &Path) -> Result<PathBuf, FileError> {
    if path.is_dir() {
        return Err(FileError::output(
            path,
            std::io::ErrorKind::IsADirectory.into(),
        ));
    }
    if let Some(e) = missing_folder(path) {
        return Err(FileError::output(path, e));
    }
    Ok(temp_path(path))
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
pub fn check_writable(path: &Path) -> Result<(), FileError> {
    let tmp = temp_file_for(path)?;
    std::fs::write(&tmp, []).map_err(|e| FileError::output(path, e))?;
    let _ = std::fs::remove_file(&tmp);
    Ok(())
}

/// Refuses an `output` that is one of the command's `inputs` (each named by what it is).
pub fn refuse_input_as_output(
    output: &Path,
    inputs: &[(&'static str, &Path)],
) -> Result<(), FileError> {
    let Ok(out) = output.canonicalize() else {
        return Ok(());
    };
    for &(what, input) in inputs {
        if input.canonicalize().is_ok_and(|i| i == out) {
            return Err(FileError::OutputIsInput {
                output: output.to_path_buf(),
                what,
                input: input.to_path_buf(),
            });
        }
    }
    Ok(())
}
