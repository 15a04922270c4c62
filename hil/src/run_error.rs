//! What a hil run fails with: the session's own faults ([`HilError`]), a step policy-core
//! refused, a file, or a message the link could not carry. `HilError` keeps its messages; here
//! they take the `hil: ` prefix the CLI shows.

use std::path::Path;

use firmware_bridge::link::LinkError;
use firmware_bridge::wire::WireError;
use host_files::FileError;
use policy_core::StepError;
use trace_parity::AtStep;

use crate::error::HilError;

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// QEMU, the firmware or the link to it.
    #[error("hil: {0}")]
    Hil(#[from] HilError),
    #[error(transparent)]
    File(#[from] FileError),
    /// policy-core refused a step (`step` is the trace step, where there is one).
    #[error("step: {}{error}", AtStep(.step))]
    Step {
        step: Option<usize>,
        error: StepError,
    },
    /// A host message could not be encoded for the link.
    #[error("link encoding: {0}")]
    Link(#[source] WireError),
    /// The controller's end of the link refused what the host sent.
    #[error("link: {0}")]
    LinkRefused(#[source] LinkError),
}

impl RunError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        FileError::io(path, source).into()
    }
}

impl From<StepError> for RunError {
    fn from(error: StepError) -> Self {
        RunError::Step { step: None, error }
    }
}

impl From<WireError> for RunError {
    fn from(e: WireError) -> Self {
        RunError::Link(e)
    }
}

impl From<LinkError> for RunError {
    fn from(e: LinkError) -> Self {
        RunError::LinkRefused(e)
    }
}
