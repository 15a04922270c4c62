//! What every projector kind implements: its config record part ([`KindRecord`]), its
//! parameters and tensors ([`Kind`]), and what its weights do with a frame ([`Stream`]). The
//! kinds and the dispatch over them (`super`) both name this file; it names neither.

use core::fmt;

use crate::blob::tensors::TensorList;
use crate::blob::views::Tensors;
use crate::config::{Config, Projector, MAX_READOUTS};
use crate::error::{BlobError, ConfigError};

/// The projector's part of the config record (weights/README.md, section 5): what a kind
/// stores of its parameters. Fields a kind does not use hold their neutral value (1 head, no
/// query/key width, no flags), and its decoder refuses anything else.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct KindRecord {
    pub flags: u8,
    /// K for CAP/PAP, D for LPR, C for PCA, value_dim for SAP.
    pub readouts: usize,
    pub heads: usize,
    pub qk_dim: usize,
    /// The record's last 8 bytes: zero (reserved) for every kind but the lidar encoder.
    pub extra: [u8; 8],
}

impl KindRecord {
    /// A kind that stores only its readout count.
    pub const fn readouts(readouts: usize) -> Self {
        KindRecord {
            flags: 0,
            readouts,
            heads: 1,
            qk_dim: 0,
            extra: [0; 8],
        }
    }

    /// Refuses a head count other than one (a single-head kind).
    pub fn expect_one_head(&self) -> Result<(), ConfigError> {
        check_only("heads", self.heads, 1)
    }

    /// Refuses a query/key width (a kind without self-attention).
    pub fn expect_no_qk_dim(&self) -> Result<(), ConfigError> {
        check_only("qk_dim", self.qk_dim, 0)
    }

    /// The readout count of a single-head kind without self-attention (PAP, LPR, PCA).
    pub fn single_head_readouts(&self) -> Result<usize, ConfigError> {
        self.expect_one_head()?;
        self.expect_no_qk_dim()?;
        Ok(self.readouts)
    }
}

/// Refuses `value` outside `1..=max`, naming `field`.
pub(crate) fn check_range(
    field: &'static str,
    value: usize,
    max: usize,
) -> Result<(), ConfigError> {
    if value == 0 || value > max {
        Err(ConfigError::OutOfRange { field, value, max })
    } else {
        Ok(())
    }
}

/// Refuses a readout count (queries, dims, components) outside `1..=MAX_READOUTS`.
pub(crate) fn check_readouts(field: &'static str, value: usize) -> Result<(), ConfigError> {
    check_range(field, value, MAX_READOUTS)
}

/// Refuses `value` other than `only`, the one value `field` may hold here (reported as its
/// maximum, as the config's other range errors are).
pub(crate) fn check_only(
    field: &'static str,
    value: usize,
    only: usize,
) -> Result<(), ConfigError> {
    if value == only {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            field,
            value,
            max: only,
        })
    }
}

/// One projector kind, with its parameters as fields.
pub(crate) trait Kind: Copy + Into<Projector> {
    /// Blob code (config record byte 0).
    const CODE: u8;
    /// Short name, as in config.json.
    const NAME: &'static str;
    /// Bits of the record's projector-flags byte the kind defines.
    const FLAGS: u8 = 0;
    /// Whether tokens can be consumed one at a time.
    const STREAMS: bool = true;
    /// Whether the record's last 8 bytes hold parameters (else they must be zero).
    const USES_EXTRA: bool = false;

    /// Width of the bottleneck, the vector the final linear layer reads.
    fn bottleneck(&self, c: &Config) -> usize;
    /// f32 values of the work area the kind's weights stream into.
    fn work_len(&self, c: &Config) -> usize;
    /// Checks the parameters (the config's common fields are already in range).
    fn validate(&self, c: &Config) -> Result<(), ConfigError>;
    /// Appends the kind's tensors (before the shared `proj.out_*`), in blob order.
    fn tensors(&self, c: &Config, list: &mut TensorList);
    fn encode(&self) -> KindRecord;
    fn decode(record: &KindRecord) -> Result<Self, ConfigError>;
    /// What its weights are at run time.
    type Weights<'a>: Stream;
    /// Its weights, views of the tensors it listed.
    fn weights<'a>(&self, t: &Tensors<'a>) -> Result<Self::Weights<'a>, BlobError>;
    /// A line for people (`policy-tools inspect`).
    fn describe(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result;
}

/// Where a kind's weights put a frame: the bottleneck (the vector the final linear layer
/// reads) and the kind's work area ([`Kind::work_len`] values).
pub(crate) struct Areas<'a> {
    pub bottleneck: &'a mut [f32],
    pub work: &'a mut [f32],
}

/// What a kind's weights do with a frame.
pub(crate) trait Stream {
    /// Clears the accumulators before the first token of a frame.
    fn begin(&self, _work: &mut [f32]) {}
    /// Folds tokens `index..` (whole tokens of E finite values each) into the frame.
    fn push(&self, c: &Config, index: usize, tokens: &[f32], areas: Areas<'_>);
    /// Turns the accumulated state into the bottleneck vector.
    fn finish(&self, c: &Config, areas: Areas<'_>);
}
