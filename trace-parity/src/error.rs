//! The errors of parity checking, apart from the checks so that every module depends on
//! this one and none on the crate root: a file that cannot be read, a trace that is not the
//! model's (naming the tensor and the step), a step policy-core refused.

use std::fmt;
use std::path::PathBuf;

use host_files::FileError;
use policy_core::StepError;
use safetensors::Dtype;

/// Why a trace could not be read or replayed; each names the file or the step.
#[derive(Debug, thiserror::Error)]
pub enum ParityError {
    #[error(transparent)]
    File(#[from] FileError),
    #[error("trace: {}: {source}", .path.display())]
    Trace {
        path: PathBuf,
        #[source]
        source: TraceError,
    },
    /// policy-core refused a step (`step` is the trace step, where there is one). policy-core's
    /// errors are held as values, not as `source()`: that `no_std` crate does not implement
    /// `Error` for them.
    #[error("step: {}{error}", AtStep(.step))]
    Step {
        step: Option<usize>,
        error: StepError,
    },
}

impl From<StepError> for ParityError {
    fn from(error: StepError) -> Self {
        ParityError::Step { step: None, error }
    }
}

/// `step N: `, or nothing.
pub struct AtStep<'a>(pub &'a Option<usize>);

impl fmt::Display for AtStep<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(t) => write!(f, "step {t}: "),
            None => Ok(()),
        }
    }
}

/// Why a trace was rejected; each names the tensor (and step) at fault.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    #[error("not a readable safetensors file: {0}")]
    Unreadable(#[source] safetensors::SafeTensorError),
    #[error("missing tensor `{0}`")]
    Missing(&'static str),
    #[error("tensor `{name}` is {got:?}, expected {expected:?}")]
    WrongDtype {
        name: &'static str,
        got: Dtype,
        expected: Dtype,
    },
    #[error("tensor `{name}` has shape {got:?}, expected {expected:?}")]
    WrongShape {
        name: &'static str,
        got: Vec<usize>,
        expected: Vec<usize>,
    },
    #[error("tensor `{name}` has NaN or Inf at element {index}")]
    NonFinite { name: &'static str, index: usize },
    #[error("tensor `features` has NaN or Inf at step {step}, token {token}")]
    NonFiniteFeature { step: usize, token: usize },
    #[error("`prev_action` at step {step} is {value}, outside 0..={max}")]
    ActionOutOfRange { step: usize, value: i64, max: usize },
    #[error("tensor `logits` has no steps")]
    NoSteps,
    #[error("the first step must start an episode (`episode_start[0]` = 1)")]
    FirstStepNotStart,
}
