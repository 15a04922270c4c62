//! Errors. Each names the field, tensor or byte that is wrong, so a bad blob or a bad input is
//! diagnosed from the message alone.

use core::fmt;

use crate::blob::tensor_id::TensorId;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConfigError {
    OutOfRange {
        field: &'static str,
        value: usize,
        max: usize,
    },
    HeadsDoNotDivide {
        embed_dim: usize,
        heads: usize,
    },
    UnknownProjector(u8),
    UnknownActivation(u8),
    UnknownFlags {
        field: &'static str,
        value: u8,
    },
    BadResetRadius,
    /// The blob would exceed the 4 GiB a u32 offset can address.
    TooLarge,
    /// A lidar conv layer's `field` (channels, kernel, stride) is not what the kind allows.
    BadConvLayer {
        layer: usize,
        field: &'static str,
        value: usize,
        expected: &'static str,
    },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::OutOfRange { field, value, max } => {
                write!(f, "config field `{field}` is {value}, expected 1..={max}")
            }
            ConfigError::HeadsDoNotDivide { embed_dim, heads } => {
                write!(
                    f,
                    "config: {heads} attention heads do not divide embed_dim {embed_dim}"
                )
            }
            ConfigError::UnknownProjector(c) => {
                write!(f, "config: unknown projector kind code {c}")
            }
            ConfigError::UnknownActivation(c) => write!(f, "config: unknown activation code {c}"),
            ConfigError::UnknownFlags { field, value } => {
                write!(f, "config: unknown bits in `{field}`: {value:#04x}")
            }
            ConfigError::BadResetRadius => {
                write!(f, "config: reset_radius must be finite and >= 0")
            }
            ConfigError::TooLarge => write!(f, "config: the model would not fit a 4 GiB blob"),
            ConfigError::BadConvLayer {
                layer,
                field,
                value,
                expected,
            } => write!(
                f,
                "config: lidar conv layer {layer} `{field}` is {value}, expected {expected}"
            ),
        }
    }
}

/// Why a blob was rejected. Nothing is read from a blob before all of these checks pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlobError {
    TooShort {
        needed: usize,
        got: usize,
    },
    BadMagic,
    UnsupportedVersion(u16),
    /// The header says the blob has `declared` bytes; the slice has `actual`.
    SizeMismatch {
        declared: usize,
        actual: usize,
    },
    BadHeaderSize {
        declared: usize,
        expected: usize,
    },
    ChecksumMismatch {
        stored: u32,
        computed: u32,
    },
    Config(ConfigError),
    /// Tensor data must be readable as f16/f32 in place: the slice must start 4-byte aligned.
    MisalignedBase,
    /// Only little-endian targets read the blob in place.
    BigEndianTarget,
    UnknownTensor {
        id: u16,
    },
    DuplicateTensor(TensorId),
    MissingTensor(TensorId),
    WrongDtype {
        tensor: TensorId,
        expected: u8,
        found: u8,
    },
    WrongShape {
        tensor: TensorId,
        expected: (usize, usize),
        found: (usize, usize),
    },
    WrongLength {
        tensor: TensorId,
        expected: usize,
        found: usize,
    },
    MisalignedTensor {
        tensor: TensorId,
        offset: usize,
    },
    OutOfBounds {
        tensor: TensorId,
        end: usize,
        size: usize,
    },
    Overlap {
        tensor: TensorId,
    },
    NonZeroReserved {
        offset: usize,
    },
    /// A padding byte that is not zero (`offset` from the blob start); `after` is the tensor
    /// the padding follows, `None` for the padding after the tensor table.
    NonZeroPadding {
        offset: usize,
        after: Option<TensorId>,
    },
    /// The padding of an int8 tensor between its values and its row scales is not zero.
    NonZeroScalePadding {
        tensor: TensorId,
        offset: usize,
    },
    /// A tensor that does not start where the canonical layout puts it: right after the
    /// previous tensor (or the tensor table), rounded up to 64.
    Gap {
        tensor: TensorId,
        offset: usize,
        expected: usize,
    },
    /// Tensor-table entry `entry` lists `tensor`, which the config's order puts before
    /// `after`, the tensor of the entry before it.
    OutOfOrder {
        tensor: TensorId,
        entry: usize,
        after: TensorId,
    },
    /// The blob does not end where the canonical layout does: the last tensor's end rounded
    /// up to 64 (bytes trail it, or the final padding is cut).
    NonCanonicalSize {
        size: usize,
        expected: usize,
    },
    /// A weight that is Inf or NaN (an f16 overflow at export, or corruption).
    NonFinite {
        tensor: TensorId,
        index: usize,
    },
    /// An int8 tensor's row scale that is Inf or NaN.
    NonFiniteScale {
        tensor: TensorId,
        row: usize,
    },
    /// An int8 value of -128: codes are symmetric, -127..=127, so that `-q` is a code too and
    /// the kernels' integer sums have the bound `127 * |x|` per term.
    Int8OutOfRange {
        tensor: TensorId,
        index: usize,
    },
}

impl From<ConfigError> for BlobError {
    fn from(e: ConfigError) -> Self {
        BlobError::Config(e)
    }
}

impl fmt::Display for BlobError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BlobError::TooShort { needed, got } => {
                write!(
                    f,
                    "blob truncated: needs at least {needed} bytes, has {got}"
                )
            }
            BlobError::BadMagic => write!(f, "not a navpolicy blob (bad magic at byte 0)"),
            BlobError::UnsupportedVersion(v) => {
                write!(
                    f,
                    "blob format version {v} is not supported (this reader takes versions \
                     1 and 2): regenerate the blob from its checkpoint with \
                     `policy-tools quantize CHECKPOINT --config CONFIG -o BLOB`"
                )
            }
            BlobError::SizeMismatch { declared, actual } => {
                write!(f, "blob header declares {declared} bytes but {actual} were given (truncated or padded)")
            }
            BlobError::BadHeaderSize { declared, expected } => {
                write!(
                    f,
                    "blob header size field is {declared}, the tensor table implies {expected}"
                )
            }
            BlobError::ChecksumMismatch { stored, computed } => {
                write!(f, "blob checksum mismatch: stored {stored:#010x}, computed {computed:#010x} (corrupt)")
            }
            BlobError::Config(e) => write!(f, "blob {e}"),
            BlobError::MisalignedBase => write!(
                f,
                "blob bytes must start at a 4-byte aligned address (use AlignedBlob)"
            ),
            BlobError::BigEndianTarget => write!(
                f,
                "blobs are little-endian and read in place; this target is big-endian"
            ),
            BlobError::UnknownTensor { id } => write!(f, "blob has an unknown tensor id {id:#06x}"),
            BlobError::DuplicateTensor(t) => write!(f, "blob lists tensor {t} twice"),
            BlobError::MissingTensor(t) => {
                write!(f, "blob lacks tensor {t}, which the config requires")
            }
            BlobError::WrongDtype {
                tensor,
                expected,
                found,
            } => {
                write!(
                    f,
                    "tensor {tensor}: dtype code {found} is not allowed for it (its default \
                     is {expected}; weight matrices are 1 f16, or from format version 2 also \
                     2 f32 or 3 int8; biases, score vectors and actions are 2 f32)"
                )
            }
            BlobError::WrongShape {
                tensor,
                expected,
                found,
            } => write!(
                f,
                "tensor {tensor}: shape {}x{}, the config implies {}x{}",
                found.0, found.1, expected.0, expected.1
            ),
            BlobError::WrongLength {
                tensor,
                expected,
                found,
            } => {
                write!(
                    f,
                    "tensor {tensor}: {found} bytes, its shape implies {expected}"
                )
            }
            BlobError::MisalignedTensor { tensor, offset } => {
                write!(
                    f,
                    "tensor {tensor}: offset {offset} is not a multiple of 64"
                )
            }
            BlobError::OutOfBounds { tensor, end, size } => {
                write!(
                    f,
                    "tensor {tensor}: ends at byte {end}, past the blob's {size} bytes"
                )
            }
            BlobError::Overlap { tensor } => write!(
                f,
                "tensor {tensor} overlaps the previous tensor or the header"
            ),
            BlobError::NonZeroReserved { offset } => {
                write!(f, "blob: reserved byte at offset {offset} is not zero")
            }
            BlobError::NonZeroPadding {
                offset,
                after: Some(tensor),
            } => write!(
                f,
                "blob: padding byte at offset {offset}, after tensor {tensor}, is not zero \
                 (padding must be zero)"
            ),
            BlobError::NonZeroPadding {
                offset,
                after: None,
            } => write!(
                f,
                "blob: padding byte at offset {offset}, after the tensor table, is not zero \
                 (padding must be zero)"
            ),
            BlobError::NonZeroScalePadding { tensor, offset } => write!(
                f,
                "tensor {tensor}: padding byte at offset {offset}, between the int8 values \
                 and the row scales, is not zero (padding must be zero)"
            ),
            BlobError::Gap {
                tensor,
                offset,
                expected,
            } => write!(
                f,
                "tensor {tensor} starts at offset {offset}, expected {expected}: the previous \
                 tensor's end (or the tensor table's) rounded up to 64, with no gap"
            ),
            BlobError::OutOfOrder {
                tensor,
                entry,
                after,
            } => write!(
                f,
                "tensor-table entry {entry} (offset {}) is tensor {tensor}, which the \
                 config orders before tensor {after} of the entry before it",
                crate::blob::layout::entry_offset(*entry)
            ),
            BlobError::NonCanonicalSize { size, expected } => write!(
                f,
                "blob is {size} bytes, expected {expected}: it must end where the padding \
                 after its last tensor ends, at the next multiple of 64"
            ),
            BlobError::NonFinite { tensor, index } => {
                write!(f, "tensor {tensor}: element {index} is not finite")
            }
            BlobError::NonFiniteScale { tensor, row } => {
                write!(
                    f,
                    "tensor {tensor}: the int8 scale of row {row} is not finite"
                )
            }
            BlobError::Int8OutOfRange { tensor, index } => write!(
                f,
                "tensor {tensor}: int8 value {index} is -128, outside the symmetric code \
                 range -127..=127"
            ),
        }
    }
}

/// Why a step (or a frame) was refused. A refused step leaves the episode as it was.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepError {
    /// A caller-owned buffer is smaller than [`crate::Requirements`] says.
    BufferTooSmall {
        buffer: &'static str,
        needed: usize,
        got: usize,
    },
    /// A token (or a chunk) does not hold a whole number of E-wide tokens.
    RaggedTokens { len: usize, embed_dim: usize },
    /// More tokens than the config's P were pushed.
    TooManyTokens { tokens: usize },
    /// Fewer tokens than P arrived before the step.
    MissingTokens { got: usize, expected: usize },
    /// A feature value is NaN or Inf (the token index within the frame).
    NonFiniteFeature { token: usize },
    /// Odometry, goal or bottleneck input is NaN or Inf.
    NonFiniteInput { input: &'static str },
    /// The bottleneck vector has the wrong length.
    WrongBottleneck { expected: usize, got: usize },
    /// SAP attends every token to every other: it cannot stream.
    NeedsWholeFrame,
    /// An action index outside the table (or the "none" index where it is not allowed).
    BadAction { index: usize, num_actions: usize },
    /// The step was asked for before `Episode::start`.
    EpisodeNotStarted,
    /// The step produced NaN or Inf (weights or inputs out of any trained range).
    NumericalFault { output: &'static str },
}

impl fmt::Display for StepError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StepError::BufferTooSmall {
                buffer,
                needed,
                got,
            } => {
                write!(f, "{buffer} buffer holds {got} values, needs {needed}")
            }
            StepError::RaggedTokens { len, embed_dim } => {
                write!(
                    f,
                    "{len} feature values are not a whole number of {embed_dim}-wide tokens"
                )
            }
            StepError::TooManyTokens { tokens } => {
                write!(f, "frame already has all {tokens} tokens")
            }
            StepError::MissingTokens { got, expected } => {
                write!(f, "frame has {got} of {expected} tokens")
            }
            StepError::NonFiniteFeature { token } => {
                write!(f, "feature token {token} contains NaN or Inf")
            }
            StepError::NonFiniteInput { input } => write!(f, "{input} input contains NaN or Inf"),
            StepError::WrongBottleneck { expected, got } => {
                write!(
                    f,
                    "bottleneck has {got} values, the projector produces {expected}"
                )
            }
            StepError::NeedsWholeFrame => write!(
                f,
                "self-attention pooling needs the whole frame; it cannot stream"
            ),
            StepError::BadAction { index, num_actions } => {
                write!(f, "action index {index} outside 0..{num_actions}")
            }
            StepError::EpisodeNotStarted => write!(f, "episode not started"),
            StepError::NumericalFault { output } => {
                write!(f, "step produced NaN or Inf in {output}")
            }
        }
    }
}
