//! The one-byte codes the uplink carries (`Status::mode`, `FaultCode::FrameDropped`'s `reason`
//! and `refusal`). Each is an enum with `TryFrom<u8>`: every byte either names a variant or is
//! refused with [`WireError::UnknownCode`] naming the field, so a decoder never guesses.

use core::fmt;

use policy_core::StepError;

use super::error::WireError;

/// A fieldless enum with explicit wire codes, `u8::from`, `TryFrom<u8>` and a list of all
/// variants (for exhaustive tests).
macro_rules! wire_code {
    (
        $(#[$meta:meta])*
        pub enum $name:ident in $field:literal {
            $( $(#[$vmeta:meta])* $variant:ident = $code:literal, )+
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        #[repr(u8)]
        pub enum $name {
            $( $(#[$vmeta])* $variant = $code, )+
        }

        impl $name {
            /// Every variant, in code order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The byte on the wire.
            pub const fn code(self) -> u8 {
                self as u8
            }
        }

        impl From<$name> for u8 {
            fn from(value: $name) -> u8 {
                value as u8
            }
        }

        impl TryFrom<u8> for $name {
            type Error = WireError;

            fn try_from(code: u8) -> Result<Self, WireError> {
                match code {
                    $( $code => Ok($name::$variant), )+
                    _ => Err(WireError::UnknownCode { field: $field, code }),
                }
            }
        }
    };
}

wire_code! {
    /// Where the controller's episode is (`Status::mode`).
    pub enum Mode in "status.mode" {
        /// No goal yet: the robot stands.
        AwaitingGoal = 0,
        Running = 1,
        /// The policy chose the stop action: the episode is over until a new goal.
        Stopped = 2,
    }
}

wire_code! {
    /// Why a frame was dropped (`FaultCode::FrameDropped::reason`).
    pub enum DropReason in "fault.reason" {
        /// A chunk index was skipped, or the frame's last chunks never came.
        MissingChunk = 1,
        /// A chunk index arrived twice.
        DuplicateChunk = 2,
        /// The chunk count changed within a frame.
        Inconsistent = 3,
        /// policy-core refused a chunk or the finished frame; `refusal` says why.
        Refused = 4,
        /// The frame completed but no episode is running.
        NotReady = 5,
        /// The caller gave no fresh workspace for the frame.
        NoWorkspace = 6,
        /// Not the blob's observation: features for a lidar blob, a scan for a ViT blob.
        WrongInput = 7,
        /// The observation's id is not newer than the last one held or stepped on (a
        /// duplicate, reordered or replayed observation; schema 5).
        Outdated = 8,
        /// Fewer than its data part count of a parted bottleneck's parts arrived before a
        /// newer observation's did: more lost than its parity parts can restore (schema 6).
        TooFewParts = 9,
    }
}

wire_code! {
    /// Why a due decision was not taken (`FaultCode::DecisionMissed::reason`, schema 5).
    pub enum MissReason in "fault.miss" {
        /// No complete observation newer than the last stepped one and younger than the
        /// bound arrived before the decision's window closed.
        NoFreshObservation = 1,
        /// The supervisor was forcing a stop (closed link, stale odometry, heartbeat or lidar)
        /// for the whole window: a step then would feed back an action the wheels never run.
        ForcedStop = 2,
    }
}

impl fmt::Display for MissReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            MissReason::NoFreshObservation => "no fresh observation within the window",
            MissReason::ForcedStop => "the supervisor forced a stop throughout the window",
        })
    }
}

wire_code! {
    /// Which policy-core `StepError` refused a frame (`FaultCode::FrameDropped::refusal`,
    /// where 0 means the frame was not refused by policy-core). The error's fields stay on
    /// the controller; the kind is what the host needs to tell a NaN chunk from a ragged one.
    pub enum StepErrorKind in "fault.refusal" {
        BufferTooSmall = 1,
        RaggedTokens = 2,
        TooManyTokens = 3,
        MissingTokens = 4,
        NonFiniteFeature = 5,
        NonFiniteInput = 6,
        WrongBottleneck = 7,
        NeedsWholeFrame = 8,
        BadAction = 9,
        EpisodeNotStarted = 10,
        NumericalFault = 11,
    }
}

impl From<&StepError> for StepErrorKind {
    fn from(e: &StepError) -> Self {
        // No wildcard: a new StepError must be given a code here.
        match e {
            StepError::BufferTooSmall { .. } => StepErrorKind::BufferTooSmall,
            StepError::RaggedTokens { .. } => StepErrorKind::RaggedTokens,
            StepError::TooManyTokens { .. } => StepErrorKind::TooManyTokens,
            StepError::MissingTokens { .. } => StepErrorKind::MissingTokens,
            StepError::NonFiniteFeature { .. } => StepErrorKind::NonFiniteFeature,
            StepError::NonFiniteInput { .. } => StepErrorKind::NonFiniteInput,
            StepError::WrongBottleneck { .. } => StepErrorKind::WrongBottleneck,
            StepError::NeedsWholeFrame => StepErrorKind::NeedsWholeFrame,
            StepError::BadAction { .. } => StepErrorKind::BadAction,
            StepError::EpisodeNotStarted => StepErrorKind::EpisodeNotStarted,
            StepError::NumericalFault { .. } => StepErrorKind::NumericalFault,
        }
    }
}

impl fmt::Display for DropReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DropReason::MissingChunk => "a chunk is missing",
            DropReason::DuplicateChunk => "a chunk arrived twice",
            DropReason::Inconsistent => "the chunk count changed within the frame",
            DropReason::Refused => "policy-core refused it",
            DropReason::NotReady => "no episode running",
            DropReason::NoWorkspace => "no fresh workspace",
            DropReason::WrongInput => "not the model's observation (features vs lidar scan)",
            DropReason::Outdated => "not newer than the last observation held or stepped",
            DropReason::TooFewParts => "more parts lost than its parity restores",
        })
    }
}

impl fmt::Display for StepErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            StepErrorKind::BufferTooSmall => "a buffer is too small",
            StepErrorKind::RaggedTokens => "a chunk is not whole tokens",
            StepErrorKind::TooManyTokens => "too many tokens",
            StepErrorKind::MissingTokens => "too few tokens",
            StepErrorKind::NonFiniteFeature => "a feature is NaN or Inf",
            StepErrorKind::NonFiniteInput => "an input is NaN or Inf",
            StepErrorKind::WrongBottleneck => "the bottleneck has the wrong length",
            StepErrorKind::NeedsWholeFrame => "the projector cannot stream",
            StepErrorKind::BadAction => "an action index outside the table",
            StepErrorKind::EpisodeNotStarted => "no episode started",
            StepErrorKind::NumericalFault => "the step produced NaN or Inf",
        })
    }
}

wire_code! {
    /// Where a model update is (`UpdateReport::stage`, schema 8).
    pub enum UpdateStage in "update.stage" {
        /// Receiving: `next` is the offset of the image-and-trace stream wanted next (after a
        /// begin, the resume point; after a chunk, where it ended).
        Receiving = 1,
        /// Every byte arrived and both SHA-256s are the signed ones: the image is pending its
        /// golden trace, which the controller runs at the next step boundary.
        Verified = 2,
        /// The golden trace passed on the new model (every action the trainer's, every logit
        /// within the tolerance).
        TracePassed = 3,
        /// The record switched: the new model drives from here, in a fresh episode (a Goal
        /// after a Hello naming the new model's id); `detail` is its security counter.
        Confirmed = 4,
        /// Refused: `refusal` says why, `detail` its number; the old model keeps driving.
        Refused = 5,
        /// At boot: an image that was verified but never confirmed was dropped.
        Reverted = 6,
    }
}

wire_code! {
    /// Why an update was refused (`UpdateReport::refusal`, schema 8): `update::Refusal::code`.
    pub enum UpdateRefusal in "update.refusal" {
        BadMetadata = 1,
        BadSignature = 2,
        /// `detail`: the bundle's security counter, below the installed one.
        Rollback = 3,
        /// `detail`: the bundle's bytes.
        TooLarge = 4,
        NotStarted = 5,
        /// `detail` (and `next`): the offset wanted; resend from there.
        WrongOffset = 6,
        Overrun = 7,
        /// `detail`: the offset wanted.
        Incomplete = 8,
        ImageHash = 9,
        TraceHash = 10,
        /// `detail`: the `BlobError` code (`blob_error_name`).
        BadModel = 11,
        NotMapped = 12,
        TraceMalformed = 13,
        TraceWrongShape = 14,
        TraceBuffersTooSmall = 15,
        /// `detail`: the golden trace's step.
        TraceStepRefused = 16,
        /// `detail`: the golden trace's step.
        TraceActionDiffers = 17,
        /// `detail`: the golden trace's step.
        TraceLogitOutside = 18,
        Storage = 19,
        /// An image waits for its golden trace (or a reboot drops it).
        Pending = 20,
        /// This controller takes no updates (built without `signed-blobs`, or no storage).
        Unsupported = 21,
    }
}

impl fmt::Display for UpdateStage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            UpdateStage::Receiving => "receiving",
            UpdateStage::Verified => "verified (image and trace hashes signed)",
            UpdateStage::TracePassed => "golden trace passed",
            UpdateStage::Confirmed => "confirmed",
            UpdateStage::Refused => "refused",
            UpdateStage::Reverted => "an unconfirmed image reverted at boot",
        })
    }
}

impl fmt::Display for UpdateRefusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            UpdateRefusal::BadMetadata => "the metadata is malformed or names an empty image",
            UpdateRefusal::BadSignature => "the metadata's signature does not verify",
            UpdateRefusal::Rollback => "security counter below the installed one (rollback)",
            UpdateRefusal::TooLarge => "image and trace do not fit in a slot",
            UpdateRefusal::NotStarted => "no update begun",
            UpdateRefusal::WrongOffset => "a chunk not at the offset wanted",
            UpdateRefusal::Overrun => "a chunk past the end of the bundle",
            UpdateRefusal::Incomplete => "finish before every byte arrived",
            UpdateRefusal::ImageHash => "the image's SHA-256 is not the signed one",
            UpdateRefusal::TraceHash => "the golden trace's SHA-256 is not the signed one",
            UpdateRefusal::BadModel => "the image is not a blob policy-core loads",
            UpdateRefusal::NotMapped => "the slot is not mapped",
            UpdateRefusal::TraceMalformed => "the golden trace is malformed",
            UpdateRefusal::TraceWrongShape => "the golden trace is for another model's shape",
            UpdateRefusal::TraceBuffersTooSmall => "the buffers cannot hold the new model",
            UpdateRefusal::TraceStepRefused => "policy-core refused a golden-trace step",
            UpdateRefusal::TraceActionDiffers => "golden trace: an action differs",
            UpdateRefusal::TraceLogitOutside => "golden trace: a logit outside the tolerance",
            UpdateRefusal::Storage => "a storage operation failed",
            UpdateRefusal::Pending => "an image is pending its golden trace",
            UpdateRefusal::Unsupported => "this controller takes no updates",
        })
    }
}
