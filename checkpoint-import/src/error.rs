//! Every error this crate reports, in one module that depends on none of the others: each
//! variant names the file, the tensor or the field at fault. Kept apart from the readers so
//! that the readers depend on it and not on each other through the crate root.

use std::fmt;
use std::path::{Path, PathBuf};

use host_files::{FileError, InFile};
use policy_core::ConfigError;

#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error(transparent)]
    File(#[from] FileError),
    /// The agent's config.json.
    #[error("config: {}: {source}", .path.display())]
    Config {
        path: PathBuf,
        #[source]
        source: SpecError,
    },
    /// A checkpoint tensor is missing, extra, misshapen or unreadable (boxed: candle's errors
    /// are large).
    #[error("checkpoint: {}{source}", InFile(.path))]
    Checkpoint {
        path: Option<PathBuf>,
        #[source]
        source: Box<CheckpointError>,
    },
    /// The checkpoint does not fit the config: `summary` says first what differs.
    #[error("checkpoint: {}{summary}\n{}", InFile(.path), Listed(.source))]
    CheckpointMismatch {
        path: Option<PathBuf>,
        summary: String,
        #[source]
        source: Box<CheckpointError>,
    },
    #[error("name map: {0}")]
    NameMap(#[from] NameMapError),
}

impl ImportError {
    /// Names the checkpoint file a checkpoint error came from, where it does not say yet.
    pub fn in_file(self, file: &Path) -> Self {
        let named = |path: Option<PathBuf>| path.or_else(|| Some(file.to_path_buf()));
        match self {
            ImportError::Checkpoint { path, source } => ImportError::Checkpoint {
                path: named(path),
                source,
            },
            ImportError::CheckpointMismatch {
                path,
                summary,
                source,
            } => ImportError::CheckpointMismatch {
                path: named(path),
                summary,
                source,
            },
            other => other,
        }
    }
}

impl From<CheckpointError> for ImportError {
    fn from(source: CheckpointError) -> Self {
        ImportError::Checkpoint {
            path: None,
            source: Box::new(source),
        }
    }
}

/// A checkpoint's mismatches one per line (other checkpoint errors as they are).
struct Listed<'a>(&'a CheckpointError);

impl fmt::Display for Listed<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            CheckpointError::Mismatch(list) => {
                for (i, m) in list.iter().enumerate() {
                    if i > 0 {
                        writeln!(f)?;
                    }
                    write!(f, "  {m}")?;
                }
                Ok(())
            }
            other => write!(f, "{other}"),
        }
    }
}

/// policy-core's config error without its own `config: ` prefix: the tool's message already
/// starts with `config: PATH: `.
struct WithoutPrefix<'a>(&'a ConfigError);

impl std::fmt::Display for WithoutPrefix<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let text = self.0.to_string();
        let text = text.strip_prefix("config: ").unwrap_or(&text);
        let text = text
            .strip_prefix("config field")
            .map_or(text.to_string(), |t| format!("field{t}"));
        f.write_str(&text)
    }
}

/// Why a config.json was rejected.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    /// Not JSON, or not of the schema (serde names the field and the line).
    #[error("{0}")]
    Json(#[from] serde_json::Error),
    #[error("unknown PAP score `{0}` (dot, cosine)")]
    UnknownScore(String),
    #[error("unknown activation `{0}`")]
    UnknownActivation(String),
    /// policy-core's check of the dimensions (names the field).
    #[error("{}", WithoutPrefix(.0))]
    Invalid(ConfigError),
    /// A binary file given as the config.
    #[error("not UTF-8 text: a JSON config was expected")]
    NotUtf8,
    #[error("projector: channels, kernels and strides have {channels}, {kernels} and {strides} entries; they must be equal and at most {max}")]
    ConvLayers {
        channels: usize,
        kernels: usize,
        strides: usize,
        max: usize,
    },
    #[error("action table has a non-finite velocity")]
    NonFiniteAction,
}

/// Why a name map was refused.
#[derive(Debug, thiserror::Error)]
pub enum NameMapError {
    #[error("{}: line {line}: not a name map: {message}", .path.display())]
    Syntax {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{}: [prefix] has an empty trainer prefix", .path.display())]
    EmptyPrefix { path: PathBuf },
}

/// Why a checkpoint was rejected; each names the tensor at fault.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("not a readable safetensors file: {0}")]
    Safetensors(#[source] candle_core::Error),
    #[error("not a readable PyTorch state dict: {0}")]
    Pickle(#[source] candle_core::Error),
    #[error(
        "unknown checkpoint extension `{0}` (expected .safetensors, or a PyTorch .pt, .pth or .bin)"
    )]
    Extension(String),
    #[error("no state dict: the file's top level holds no tensors, and none of {keys:?} does")]
    NoStateDict { keys: &'static [&'static str] },
    #[error("tensors `{first}` and `{second}` both map onto `{name}`")]
    Duplicate {
        name: String,
        first: String,
        second: String,
    },
    #[error("tensor `{name}`: {source}")]
    Unreadable {
        name: String,
        #[source]
        source: candle_core::Error,
    },
    #[error("tensor `{name}` has a non-finite value at element {index}")]
    NonFinite { name: String, index: usize },
    #[error("missing tensor `{0}`")]
    Missing(String),
    /// Every way the checkpoint differs from what the config implies.
    #[error("{}", Joined(.0))]
    Mismatch(Vec<Mismatch>),
}

/// One way a checkpoint differs from what the config implies.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Mismatch {
    #[error("missing tensor `{name}` (expected shape {expected:?})")]
    Missing { name: String, expected: Vec<usize> },
    #[error("tensor `{name}` has shape {got:?}, the config implies {expected:?}")]
    Shape {
        name: String,
        got: Vec<usize>,
        expected: Vec<usize>,
    },
    #[error("{}", Unexpected { name, shape, trainer_name, closest })]
    Unexpected {
        name: String,
        shape: Vec<usize>,
        /// The trainer's name, where a name map renamed it.
        trainer_name: Option<String>,
        /// The missing contract tensor it most resembles: same shape first, then name.
        closest: Option<(String, Vec<usize>)>,
    },
}

/// `unexpected tensor `x` (shape [..], the trainer's `y`; not used by this config; closest
/// contract name `z`, shape [..])`.
struct Unexpected<'a> {
    name: &'a str,
    shape: &'a [usize],
    trainer_name: &'a Option<String>,
    closest: &'a Option<(String, Vec<usize>)>,
}

impl std::fmt::Display for Unexpected<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "unexpected tensor `{}` (shape {:?}",
            self.name, self.shape
        )?;
        if let Some(t) = self.trainer_name {
            write!(f, ", the trainer's `{t}`")?;
        }
        f.write_str("; not used by this config")?;
        if let Some((n, s)) = self.closest {
            write!(f, "; closest contract name `{n}`, shape {s:?}")?;
        }
        f.write_str(")")
    }
}

/// The mismatches, `; `-separated.
struct Joined<'a>(&'a [Mismatch]);

impl std::fmt::Display for Joined<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, m) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str("; ")?;
            }
            write!(f, "{m}")?;
        }
        Ok(())
    }
}
