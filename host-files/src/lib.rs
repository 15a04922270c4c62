//! # host-files
//!
//! The files navpolicy's host tools read and write, and the errors that name them: every
//! output is written atomically ([`atomic_write`]), and an input or output that cannot be used
//! is reported with its path and a reason a user acts on.

pub mod atomic_write;

use std::fmt;
use std::path::{Path, PathBuf};

pub use atomic_write::{check_writable, refuse_input_as_output, write_atomic};

/// A file that could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// A file could not be read or written.
    #[error("{}: {}", .path.display(), Reason(.source))]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An input file (`what`: blob, trace, config, checkpoint, ...) could not be read.
    #[error("{what} {}: {}", .path.display(), Reason(.source))]
    Input {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An output the user named could not be written (named as given, not the temp file).
    #[error("cannot write {}: {}", .path.display(), Reason(.source))]
    Output {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `-o` names one of the command's own inputs.
    #[error(
        "the output {} is the {what} {}: refusing to overwrite an input",
        .output.display(),
        .input.display()
    )]
    OutputIsInput {
        output: PathBuf,
        what: &'static str,
        input: PathBuf,
    },
}

impl FileError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        FileError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// The input `what` (blob, trace, config, ...) at `path` could not be read.
    pub fn input(what: &'static str, path: &Path, source: std::io::Error) -> Self {
        FileError::Input {
            what,
            path: path.to_path_buf(),
            source,
        }
    }

    /// The output at `path` could not be written.
    pub fn output(path: &Path, source: std::io::Error) -> Self {
        FileError::Output {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Reads the input `what` at `path` whole.
pub fn read_input(what: &'static str, path: &Path) -> Result<Vec<u8>, FileError> {
    std::fs::read(path).map_err(|e| FileError::input(what, path, e))
}

/// An I/O error in words a user acts on: a directory where a file is expected is called one.
struct Reason<'a>(&'a std::io::Error);

impl fmt::Display for Reason<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0.kind() {
            std::io::ErrorKind::IsADirectory => f.write_str("is a directory, expected a file"),
            std::io::ErrorKind::NotFound => f.write_str("no such file or directory"),
            _ => write!(f, "{}", self.0),
        }
    }
}

/// `path: ` before a message about a file's contents, or nothing where no file is known yet
/// (the caller names it later, as `in_file` methods do).
pub struct InFile<'a>(pub &'a Option<PathBuf>);

impl fmt::Display for InFile<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(p) => write!(f, "{}: ", p.display()),
            None => Ok(()),
        }
    }
}
