//! The tools' error type. Every variant names the file, tensor, field or step at fault and
//! keeps the error it came from; the CLI maps any of them to exit status 2 ("bad input").
//!
//! policy-core's and firmware-bridge's errors (`BlobError`, `StepError`, `WireError`) are held
//! as values but not as `source()`: those `no_std` crates do not implement `Error` for them.

use std::fmt;
use std::path::{Path, PathBuf};

use firmware_bridge::link::LinkError;
use firmware_bridge::wire::WireError;
use policy_core::blob::TensorId;
use policy_core::{BlobError, StepError};

use crate::hil::HilError;
use crate::model_config::SpecError;
use crate::name_map::NameMapError;
use crate::trace::TraceError;
use crate::trainer_checkpoint::CheckpointError;

#[derive(Debug, thiserror::Error)]
pub enum ToolError {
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
    /// `-o` names an existing file that is not a blob.
    #[error(
        "the output {} exists and is not a firmware blob: refusing to overwrite it \
         (give --force to replace it)",
        .path.display()
    )]
    OutputNotBlob { path: PathBuf },
    /// The agent's config.json.
    #[error("config: {}: {source}", .path.display())]
    Config {
        path: PathBuf,
        #[source]
        source: SpecError,
    },
    /// A checkpoint tensor is missing, extra, misshapen or unreadable (boxed: candle's errors
    /// are large, and every `Result` of the tools carries this type).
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
    #[error("trace: {}: {source}", .path.display())]
    Trace {
        path: PathBuf,
        #[source]
        source: TraceError,
    },
    /// policy-core rejected a blob it read, or one being written.
    #[error("blob: {}{error}", InFile(.path))]
    Blob {
        path: Option<PathBuf>,
        error: BlobError,
    },
    /// Folded values beyond f16's range would be Inf on the robot.
    #[error(
        "blob: {}tensor {tensor} has {count} values beyond f16's range (|x| > 65504)",
        InFile(.path)
    )]
    F16Overflow {
        path: Option<PathBuf>,
        tensor: String,
        count: usize,
    },
    /// A precision plan that cannot be written: each entry names a tensor and why.
    #[error("precision plan refused: {}", .tensors.join("; "))]
    PlanRefused { tensors: Vec<String> },
    /// `verify --config` describes another model than the blob.
    #[error("config {}: describes another model than the blob; give the blob's own config.json", .path.display())]
    ConfigNotOfBlob { path: PathBuf },
    /// Folding produced a tensor the blob layout of the config has no place for.
    #[error("blob: folded tensor {tensor} is not in the blob layout")]
    NotInBlobLayout { tensor: TensorId },
    /// policy-core refused a step (`step` is the trace step, where there is one).
    #[error("step: {}{error}", AtStep(.step))]
    Step {
        step: Option<usize>,
        error: StepError,
    },
    /// A host message could not be encoded for the link.
    #[error("link encoding: {0}")]
    Link(#[source] WireError),
    /// A key or signature file is unusable, or a fresh signature did not verify (`keygen`,
    /// `sign`, `check-signature`); the message names the file.
    #[error("signing: {0}")]
    Signing(String),
    /// The controller's end of the link refused what the host sent.
    #[error("link: {0}")]
    LinkRefused(#[source] LinkError),
    /// `hil`: QEMU, the firmware or the link to it.
    #[error("hil: {0}")]
    Hil(#[from] HilError),
    #[error("verify report as JSON: {0}")]
    ReportJson(#[source] serde_json::Error),
    /// `bench --torch PYTHON`: the Python could not be started.
    #[error("running {}: {source}", .python.display())]
    TorchSpawn {
        python: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `bench --torch PYTHON`: that Python cannot import torch.
    #[error(
        "{} cannot import torch: create the Python environment with scripts/setup_venv.sh \
         and pass --torch .venv/bin/python",
        .python.display()
    )]
    TorchMissing { python: PathBuf },
    /// `bench --only NAME` matches none of the configs.
    #[error("--only {only} matches no config; the configs are: {}", .known.join(", "))]
    NoBenchConfig {
        only: String,
        known: Vec<&'static str>,
    },
    #[error("bench_step.py for {config} failed: {stderr}")]
    TorchFailed { config: String, stderr: String },
    #[error("bench_step.py output: {0}")]
    TorchOutput(#[source] serde_json::Error),
    #[error("bench_step.py printed no median_step_ms: {line}")]
    TorchNoMedian { line: String },
}

impl ToolError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        ToolError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// The input `what` (blob, trace, config, ...) at `path` could not be read.
    pub fn input(what: &'static str, path: &Path, source: std::io::Error) -> Self {
        ToolError::Input {
            what,
            path: path.to_path_buf(),
            source,
        }
    }

    /// Names the file a checkpoint or blob error came from, where it does not say yet.
    pub fn in_file(self, file: &Path) -> Self {
        let named = |path: Option<PathBuf>| path.or_else(|| Some(file.to_path_buf()));
        match self {
            ToolError::Checkpoint { path, source } => ToolError::Checkpoint {
                path: named(path),
                source,
            },
            ToolError::CheckpointMismatch {
                path,
                summary,
                source,
            } => ToolError::CheckpointMismatch {
                path: named(path),
                summary,
                source,
            },
            ToolError::Blob { path, error } => ToolError::Blob {
                path: named(path),
                error,
            },
            ToolError::F16Overflow {
                path,
                tensor,
                count,
            } => ToolError::F16Overflow {
                path: named(path),
                tensor,
                count,
            },
            other => other,
        }
    }
}

impl From<CheckpointError> for ToolError {
    fn from(source: CheckpointError) -> Self {
        ToolError::Checkpoint {
            path: None,
            source: Box::new(source),
        }
    }
}

impl From<BlobError> for ToolError {
    fn from(error: BlobError) -> Self {
        ToolError::Blob { path: None, error }
    }
}

impl From<StepError> for ToolError {
    fn from(error: StepError) -> Self {
        ToolError::Step { step: None, error }
    }
}

impl From<WireError> for ToolError {
    fn from(e: WireError) -> Self {
        ToolError::Link(e)
    }
}

impl From<LinkError> for ToolError {
    fn from(e: LinkError) -> Self {
        ToolError::LinkRefused(e)
    }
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

/// `path: `, or nothing.
struct InFile<'a>(&'a Option<PathBuf>);

impl fmt::Display for InFile<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(p) => write!(f, "{}: ", p.display()),
            None => Ok(()),
        }
    }
}

/// `step N: `, or nothing.
struct AtStep<'a>(&'a Option<usize>);

impl fmt::Display for AtStep<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(t) => write!(f, "step {t}: "),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use std::error::Error;

    use super::*;
    use crate::model_config::ModelSpec;
    use crate::trace::{Trace, TraceDims};
    use crate::trainer_checkpoint::{Checkpoint, Mismatch};

    fn tmp_file(name: &str, bytes: &[u8]) -> PathBuf {
        let p = std::env::temp_dir().join(format!("tool-error-{}-{name}", std::process::id()));
        std::fs::write(&p, bytes).unwrap();
        p
    }

    #[test]
    fn a_bad_config_keeps_its_file_and_the_serde_error() {
        let path = tmp_file("config.json", b"{\"projector\": 3}");
        let err = ModelSpec::load(&path).unwrap_err();
        assert!(
            err.to_string()
                .starts_with(&format!("config: {}: ", path.display())),
            "{err}"
        );
        let source = err.source().and_then(|s| s.downcast_ref::<SpecError>());
        assert!(matches!(source, Some(SpecError::Json(_))), "{err:?}");
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn a_missing_file_is_an_io_error_naming_it() {
        let path = Path::new("/nonexistent/trace.safetensors");
        let dims = TraceDims {
            tokens: 1,
            embed_dim: 1,
            num_actions: 1,
            num_layers: 1,
            hidden_size: 1,
            has_value: false,
        };
        match Trace::load(path, &dims) {
            Err(ToolError::Input {
                what,
                path: p,
                source,
            }) => {
                assert_eq!(what, "trace");
                assert_eq!(p, path);
                assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
            }
            other => panic!("{other:?}"),
        }
        let garbage = tmp_file("trace.safetensors", b"not safetensors");
        let err = Trace::load(&garbage, &dims).unwrap_err();
        assert!(
            matches!(
                &err,
                ToolError::Trace {
                    source: TraceError::Unreadable(_),
                    ..
                }
            ),
            "{err:?}"
        );
        // The safetensors error is reachable through the chain.
        assert!(err.source().and_then(|s| s.source()).is_some(), "{err:?}");
        std::fs::remove_file(&garbage).ok();
    }

    #[test]
    fn checkpoint_mismatches_are_listed_and_take_the_file_name() {
        let spec = ModelSpec::from_json(
            r#"{"projector": {"kind": "lpr", "dim": 4}, "tokens": 4, "embed_dim": 8,
                "visual_dim": 8, "odom_dim": 4, "action_embed_dim": 4, "goal_dim": 4,
                "hidden_size": 8, "num_layers": 1, "actions": [[0, 0], [0.2, 1]]}"#,
        )
        .unwrap();
        let mut ckpt = Checkpoint::default();
        ckpt.tensors.insert(
            "projector.extra".into(),
            crate::trainer_checkpoint::Array::new(vec![1], vec![0.0]),
        );
        let err = ToolError::from(ckpt.check(&spec).unwrap_err()).in_file(Path::new("c.pt"));
        let ToolError::Checkpoint { path, source } = &err else {
            panic!("{err:?}");
        };
        assert_eq!(path.as_deref(), Some(Path::new("c.pt")));
        let CheckpointError::Mismatch(list) = source.as_ref() else {
            panic!("{err:?}");
        };
        assert!(list.contains(&Mismatch::Unexpected {
            name: "projector.extra".into(),
            shape: vec![1],
            trainer_name: None,
            closest: Some(("projector.fc.bias".into(), vec![8])),
        }));
        assert!(list.contains(&Mismatch::Missing {
            name: "projector.reduce.weight".into(),
            expected: vec![4, 8],
        }));
        let text = err.to_string();
        assert!(
            text.starts_with("checkpoint: c.pt: missing tensor `"),
            "{text}"
        );
        assert!(
            text.contains("; unexpected tensor `projector.extra`"),
            "{text}"
        );
    }
}
