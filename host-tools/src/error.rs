//! The tools' error type. Every variant names the file, tensor or field at fault; the CLI maps
//! any of them to exit status 2 ("bad input").

use std::fmt;
use std::path::Path;

#[derive(Debug)]
pub enum ToolError {
    Io {
        path: String,
        message: String,
    },
    Config(String),
    /// A checkpoint tensor is missing, extra, misshapen or unreadable.
    Checkpoint(String),
    Trace(String),
    Blob(String),
    Step(String),
    Usage(String),
}

impl ToolError {
    pub fn io(path: &Path, e: impl fmt::Display) -> Self {
        ToolError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    }

    /// Prefixes the message with the file it came from.
    pub fn context(self, path: &Path) -> Self {
        let p = path.display();
        match self {
            ToolError::Config(m) => ToolError::Config(format!("{p}: {m}")),
            ToolError::Checkpoint(m) => ToolError::Checkpoint(format!("{p}: {m}")),
            ToolError::Trace(m) => ToolError::Trace(format!("{p}: {m}")),
            ToolError::Blob(m) => ToolError::Blob(format!("{p}: {m}")),
            other => other,
        }
    }
}

impl fmt::Display for ToolError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ToolError::Io { path, message } => write!(f, "{path}: {message}"),
            ToolError::Config(m) => write!(f, "config: {m}"),
            ToolError::Checkpoint(m) => write!(f, "checkpoint: {m}"),
            ToolError::Trace(m) => write!(f, "trace: {m}"),
            ToolError::Blob(m) => write!(f, "blob: {m}"),
            ToolError::Step(m) => write!(f, "step: {m}"),
            ToolError::Usage(m) => write!(f, "{m}"),
        }
    }
}

impl std::error::Error for ToolError {}
