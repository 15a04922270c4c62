//! One error type for the ViT stack; every variant names the tensor, key, file or field at fault.

use std::fmt;
use std::path::PathBuf;

#[derive(Debug)]
pub enum VitError {
    /// A file could not be read or written.
    Io { path: PathBuf, message: String },
    /// A checkpoint file is not a readable `.safetensors` / `.pth`.
    Checkpoint { path: PathBuf, message: String },
    /// Keys in the checkpoint that the family's layout does not know.
    UnknownKeys { layout: String, keys: Vec<String> },
    /// Keys the model needs that the checkpoint does not have.
    MissingKeys { layout: String, keys: Vec<String> },
    /// A tensor whose shape disagrees with the configuration or with its siblings.
    Shape {
        name: String,
        expected: String,
        got: Vec<usize>,
    },
    /// An inconsistent or unknown configuration value.
    Config(String),
    /// An input (image, tensor, size) the encoder cannot take.
    Input(String),
    /// An error inside candle, with the operation that failed.
    Candle {
        context: String,
        source: candle_core::Error,
    },
}

impl fmt::Display for VitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            VitError::Io { path, message } => write!(f, "{}: {message}", path.display()),
            VitError::Checkpoint { path, message } => {
                write!(f, "checkpoint {}: {message}", path.display())
            }
            VitError::UnknownKeys { layout, keys } => {
                write!(
                    f,
                    "{layout} checkpoint: {} unknown key(s): {}",
                    keys.len(),
                    keys.join(", ")
                )
            }
            VitError::MissingKeys { layout, keys } => {
                write!(
                    f,
                    "{layout} checkpoint: {} missing key(s): {}",
                    keys.len(),
                    keys.join(", ")
                )
            }
            VitError::Shape {
                name,
                expected,
                got,
            } => {
                write!(f, "tensor `{name}` has shape {got:?}, expected {expected}")
            }
            VitError::Config(m) => write!(f, "config: {m}"),
            VitError::Input(m) => write!(f, "input: {m}"),
            VitError::Candle { context, source } => write!(f, "{context}: {source}"),
        }
    }
}

impl std::error::Error for VitError {}

impl From<candle_core::Error> for VitError {
    fn from(source: candle_core::Error) -> Self {
        VitError::Candle {
            context: "candle".into(),
            source,
        }
    }
}

pub type Result<T> = std::result::Result<T, VitError>;

/// Adds the name of the operation to a candle error.
pub(crate) trait Context<T> {
    fn ctx(self, context: &str) -> Result<T>;
}

impl<T> Context<T> for std::result::Result<T, candle_core::Error> {
    fn ctx(self, context: &str) -> Result<T> {
        self.map_err(|source| VitError::Candle {
            context: context.to_string(),
            source,
        })
    }
}
