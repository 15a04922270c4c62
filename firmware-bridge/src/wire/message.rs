//! The messages, host to controller ([`Downlink`]) and back ([`Uplink`]), as postcard
//! encodes them. Feature and bottleneck payloads are raw little-endian bytes borrowed from the
//! receive buffer, never serde'd one value at a time. `parse` validates every field, so
//! whatever it returns is in range and finite.

use policy_core::BlobError;
use serde::{Deserialize, Serialize};

use crate::identity::ModelId;

use super::codes::{DropReason, MissReason, Mode, StepErrorKind, UpdateRefusal, UpdateStage};
use super::error::WireError;
use super::limits::{
    LIDAR_SECTORS, MAX_BOTTLENECK_BYTES, MAX_CHUNKS, MAX_CHUNK_BYTES, MAX_PARTED_BYTES,
    MAX_SCAN_BYTES, MAX_UPDATE_CHUNK_BYTES, PARTS_CAPACITY, SCHEMA_VERSION, UPDATE_METADATA_LEN,
    UPDATE_SIGNATURE_LEN,
};

/// Opens the link; the first packet the controller accepts. Also resets sequence tracking, so
/// a restarted host is recognised.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Hello {
    pub schema: u16,
    /// Chosen anew each time the host starts (a boot counter or random): a Hello from a new
    /// session restarts sequence tracking; a repeated one from the same session is a duplicate.
    pub session: u32,
    /// SHA-256 of the blob the host extracted features for ([`ModelId::of`]).
    pub model_id: ModelId,
}

impl Hello {
    pub const fn new(session: u32, model_id: ModelId) -> Self {
        Hello {
            schema: SCHEMA_VERSION,
            session,
            model_id,
        }
    }
}

/// Whole tokens of one frame's ViT output, f16 little-endian, in token order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FeatureChunk<'a> {
    pub frame: u32,
    pub index: u16,
    pub count: u16,
    pub data: &'a [u8],
}

/// A projector bottleneck computed on the host (PAP maps, LPR values), f32 little-endian.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BottleneckFrame<'a> {
    pub frame: u32,
    pub data: &'a [u8],
}

/// One part of a bottleneck sent in several (schema 6): too large for one packet, or sent
/// with parity so that it survives lost packets. The bottleneck's `len` bytes (f32 LE) are cut
/// into `data_parts` parts of `ceil(len / data_parts)` bytes (the last zero-padded), followed
/// by `parity_parts` Reed-Solomon parity parts of the same length (`crate::fec`): any
/// `data_parts` of them give the bottleneck back bit for bit. Every part repeats the shape, so
/// whichever arrives first opens the observation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BottleneckPart<'a> {
    /// The observation id, as a `BottleneckFrame`'s.
    pub frame: u32,
    /// `0..data_parts` data, `data_parts..data_parts + parity_parts` parity.
    pub index: u8,
    pub data_parts: u8,
    pub parity_parts: u8,
    /// The bottleneck's bytes, a multiple of 4, at most [`MAX_PARTED_BYTES`].
    pub len: u16,
    pub data: &'a [u8],
}

impl BottleneckPart<'_> {
    /// Bytes of every part of a `len`-byte bottleneck cut into `data_parts`.
    pub const fn part_len(len: usize, data_parts: usize) -> usize {
        if data_parts == 0 {
            0
        } else {
            len.div_ceil(data_parts)
        }
    }

    fn check(&self) -> Result<(), WireError> {
        let (k, m) = (usize::from(self.data_parts), usize::from(self.parity_parts));
        if k == 0 || m > crate::fec::MAX_PARITY || k + m > crate::fec::MAX_PARTS {
            return Err(WireError::BadField {
                field: "part.parts",
            });
        }
        if usize::from(self.index) >= k + m {
            return Err(WireError::BadField {
                field: "part.index",
            });
        }
        let len = usize::from(self.len);
        if len == 0 || len > MAX_PARTED_BYTES || !len.is_multiple_of(4) {
            return Err(WireError::BadField { field: "part.len" });
        }
        let part = Self::part_len(len, k);
        if (k + m) * part > PARTS_CAPACITY {
            return Err(WireError::BadField {
                field: "part.parts",
            });
        }
        if self.data.len() != part {
            return Err(WireError::BadField { field: "part.data" });
        }
        payload("part.data", self.data, MAX_BOTTLENECK_BYTES, 1)
    }
}

/// Odometry, as `policy_core::Odometry`: relative to the episode start in an episode a
/// [`Goal`] started (schemas up to 3 had only that), absolute in the robot's odometry frame in
/// one an [`AnchoredGoal`] started.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    /// Set by the host, one more per reading sent (schema 5): a [`Command`] names the reading
    /// its decision used.
    pub seq: u32,
    pub x: f32,
    pub y: f32,
    pub theta: f32,
    pub v: f32,
    pub w: f32,
}

impl From<Odometry> for policy_core::Odometry {
    fn from(o: Odometry) -> Self {
        policy_core::Odometry {
            x: o.x,
            y: o.y,
            theta: o.theta,
            v: o.v,
            w: o.w,
        }
    }
}

/// `[x, y, theta, v, w]`, the order traces store odometry in (seq 0: the host end numbers it).
impl From<[f32; 5]> for Odometry {
    fn from([x, y, theta, v, w]: [f32; 5]) -> Self {
        Odometry {
            seq: 0,
            x,
            y,
            theta,
            v,
            w,
        }
    }
}

/// A new episode's static goal, polar, relative to the current pose.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Goal {
    /// The episode this goal starts (schema 5): a goal whose id is not newer than the current
    /// episode's (a repeat, a reordered or replayed one) changes nothing, so the host can
    /// resend it until `Status::episode` reports it.
    pub episode: u32,
    pub r: f32,
    pub phi: f32,
}

/// A new episode's static goal, polar, relative to `start`, a pose in the robot's odometry
/// frame (typically the latest odometry sent): the episode's [`Odometry`] is then absolute in
/// that frame, and the controller re-anchors it at `start` itself (`Episode::start_at`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AnchoredGoal {
    /// As [`Goal::episode`].
    pub episode: u32,
    pub r: f32,
    pub phi: f32,
    pub start_x: f32,
    pub start_y: f32,
    pub start_theta: f32,
}

impl AnchoredGoal {
    pub fn goal(&self) -> policy_core::PolarGoal {
        policy_core::PolarGoal {
            r: self.r,
            phi: self.phi,
        }
    }

    pub fn start(&self) -> policy_core::Pose {
        policy_core::Pose {
            x: self.start_x,
            y: self.start_y,
            theta: self.start_theta,
        }
    }
}

/// Range in a [`LidarSummary`] sector that means "no return within range".
pub const LIDAR_NO_RETURN: u16 = u16::MAX;

/// The nearest return per sector, millimetres. Sector `i` spans the angles
/// `[-pi + i * 2pi/N, -pi + (i + 1) * 2pi/N)` in the robot frame (x forward, y left).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LidarSummary {
    pub ranges_mm: [u16; LIDAR_SECTORS],
}

/// A lidar agent's observation (weights/README.md, "The lidar scan"): the agent's B ranges,
/// u16 millimetres little-endian, beam `i` at `-pi + (i + 0.5) 2pi / B` in the robot frame, no
/// return = the lidar's max range. The controller feeds `mm / 1000` (f32) to the model, the
/// same numbers the trainer's `link_ranges` gives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Scan<'a> {
    pub frame: u32,
    pub ranges_mm: &'a [u8],
}

impl Scan<'_> {
    /// Beams in the scan.
    pub fn beams(&self) -> usize {
        self.ranges_mm.len() / 2
    }

    /// Range of each beam in metres, in order.
    pub fn ranges_m(&self) -> impl Iterator<Item = f32> + '_ {
        self.ranges_mm
            .chunks_exact(2)
            .map(|b| f32::from(u16::from_le_bytes([b[0], b[1]])) / 1000.0)
    }
}

/// The host stops the robot now (schema 7): the running episode, if `episode` is its id, ends
/// as if the policy had chosen its stop action, so the wheels ramp down from the next poll
/// instead of after the watchdog's timeout. A Stop naming a newer episode than
/// the controller's stops the current one too (the host's Goal may not have arrived); one
/// naming an older episode (a replayed or reordered packet) changes nothing. A later Goal
/// with a newer id starts an episode as usual.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stop {
    pub episode: u32,
}

/// Begins a model update (schema 8), or, sent again with the same metadata (a host whose
/// session was lost), resumes it: the signed metadata ([`UPDATE_METADATA_LEN`] bytes,
/// `update::Metadata`) and its Ed25519 signature ([`UPDATE_SIGNATURE_LEN`]). The controller
/// checks the signature and the security counter before it erases anything, and answers with
/// an [`UpdateReport`] naming the offset it wants.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct UpdateBegin<'a> {
    pub metadata: &'a [u8],
    pub signature: &'a [u8],
}

/// Bytes `offset..offset + data.len()` of the update's stream, the image then its golden
/// trace (schema 8): 1 to [`MAX_UPDATE_CHUNK_BYTES`] bytes. A chunk anywhere but the offset
/// wanted changes nothing; the report names the offset wanted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct UpdateChunk<'a> {
    pub offset: u32,
    pub data: &'a [u8],
}

/// Keeps the link alive when the host has nothing else to say.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Heartbeat {
    pub host_time_ms: u32,
}

/// Host to controller.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Downlink<'a> {
    Hello(Hello),
    #[serde(borrow)]
    FeatureChunk(FeatureChunk<'a>),
    #[serde(borrow)]
    Bottleneck(BottleneckFrame<'a>),
    Odometry(Odometry),
    Goal(Goal),
    Lidar(LidarSummary),
    Heartbeat(Heartbeat),
    /// Last, so the older variants keep their tags.
    #[serde(borrow)]
    Scan(Scan<'a>),
    /// Appended after `Scan` (schema 4), so every older message keeps its variant index and bytes.
    AnchoredGoal(AnchoredGoal),
    /// Appended (schema 6): a bottleneck in several packets, with parity.
    #[serde(borrow)]
    BottleneckPart(BottleneckPart<'a>),
    /// Appended (schema 7): the host ends the episode (Ctrl-C, an operator's stop).
    Stop(Stop),
    /// Appended (schema 8): a model update's signed metadata; begins or resumes it.
    #[serde(borrow)]
    UpdateBegin(UpdateBegin<'a>),
    /// Appended (schema 8): a chunk of the update's image-and-trace stream.
    #[serde(borrow)]
    UpdateChunk(UpdateChunk<'a>),
    /// Appended (schema 8): every chunk sent; check the hashes and verify.
    UpdateFinish,
}

/// The velocity the wheels were given, after the supervisor.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// The observation (frame, scan or bottleneck id) the last decision stepped on.
    pub frame: u32,
    /// The [`Odometry::seq`] of the reading that decision used (schema 5).
    pub odometry: u32,
    /// The policy's action for that frame ([`Command::NO_ACTION`] before any).
    pub action: u8,
    pub v: f32,
    pub w: f32,
}

impl Command {
    /// `action` while the episode has none: the wire form of policy-core's `None`
    /// (`Episode::previous_action`). No action table reaches it (at most 64 actions).
    pub const NO_ACTION: u8 = u8::MAX;

    /// The wire form of an episode's previous action.
    pub fn action_code(action: Option<usize>) -> u8 {
        action
            .and_then(|a| u8::try_from(a).ok())
            .unwrap_or(Self::NO_ACTION)
    }
}

/// Link and supervisor counters, all wrapping.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkCounters {
    pub packets_ok: u32,
    pub framing_errors: u32,
    pub crc_errors: u32,
    pub malformed: u32,
    pub stale_or_duplicate: u32,
    pub lost: u32,
    pub refused_before_hello: u32,
    /// Packets whose authentication tag did not verify (feature `auth-link`), never acted on.
    pub bad_tags: u32,
    pub frames_stepped: u32,
    pub frames_dropped: u32,
    /// Decisions due that were not taken (schema 5): no fresh observation in the window, or a
    /// forced stop throughout it (each also raises [`FaultCode::DecisionMissed`]).
    pub decisions_missed: u32,
    /// Complete observations replaced by a newer one before a decision used them: the host
    /// sends at sensor rate, the controller decides at the agent's.
    pub observations_superseded: u32,
    /// Parted bottlenecks completed only thanks to their parity parts (schema 6): a data part
    /// was lost and rebuilt.
    pub observations_recovered: u32,
}

/// Where the controller is, and which faults hold it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Status {
    /// [`Mode`] as its code.
    pub mode: u8,
    /// `supervisor::Faults` bits.
    pub faults: u16,
    /// The open session (`Hello::session`; meaningless while `faults` says the link is
    /// closed), so a host can resend its Hello until it is reported (schema 5).
    pub session: u32,
    /// The episode last started ([`Goal::episode`]; meaningless in `AwaitingGoal`).
    pub episode: u32,
    pub counters: LinkCounters,
}

/// Why the controller stopped or refused something.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum FaultCode {
    SchemaMismatch {
        got: u16,
        expected: u16,
    },
    /// The Hello named another model (SHA-256 of its blob) than the one the controller runs.
    ModelMismatch {
        got: ModelId,
        expected: ModelId,
    },
    /// A feature or bottleneck frame was dropped: [`DropReason`]'s code, and for
    /// [`DropReason::Refused`] the [`StepErrorKind`]'s code in `refusal` (0 otherwise).
    FrameDropped {
        frame: u32,
        reason: u8,
        refusal: u8,
    },
    /// Watchdog sources that just went stale (`supervisor::Faults` bits).
    SourceStale {
        source: u16,
    },
    /// The controller's model blob failed validation at boot: it never drives. `code` names
    /// the `BlobError` variant ([`blob_error_code`]), `detail` its main number (offset,
    /// length, tensor id, computed checksum; 0 if none).
    ModelInvalid {
        code: u8,
        detail: u32,
    },
    /// Decision `decision` of the running episode (0 at the goal) was not taken:
    /// [`MissReason`]'s code (schema 5, appended).
    DecisionMissed {
        decision: u32,
        reason: u8,
    },
}

/// The wire code and detail of a `BlobError` (see [`blob_error_name`]).
pub fn blob_error_code(e: &BlobError) -> (u8, u32) {
    let n = |v: usize| u32::try_from(v).unwrap_or(u32::MAX);
    match *e {
        BlobError::TooShort { got, .. } => (1, n(got)),
        BlobError::BadMagic => (2, 0),
        BlobError::UnsupportedVersion(v) => (3, u32::from(v)),
        BlobError::SizeMismatch { actual, .. } => (4, n(actual)),
        BlobError::BadHeaderSize { declared, .. } => (5, n(declared)),
        BlobError::ChecksumMismatch { computed, .. } => (6, computed),
        BlobError::Config(_) => (7, 0),
        BlobError::MisalignedBase => (8, 0),
        BlobError::BigEndianTarget => (9, 0),
        BlobError::UnknownTensor { id } => (10, u32::from(id)),
        BlobError::DuplicateTensor(t) => (11, u32::from(t.0)),
        BlobError::MissingTensor(t) => (12, u32::from(t.0)),
        BlobError::WrongDtype { tensor, .. } => (13, u32::from(tensor.0)),
        BlobError::WrongShape { tensor, .. } => (14, u32::from(tensor.0)),
        BlobError::WrongLength { tensor, .. } => (15, u32::from(tensor.0)),
        BlobError::MisalignedTensor { offset, .. } => (16, n(offset)),
        BlobError::OutOfBounds { end, .. } => (17, n(end)),
        BlobError::Overlap { tensor } => (18, u32::from(tensor.0)),
        BlobError::NonZeroReserved { offset } => (19, n(offset)),
        BlobError::NonFinite { index, .. } => (20, n(index)),
        BlobError::NonFiniteScale { tensor, .. } => (21, u32::from(tensor.0)),
        BlobError::NonZeroPadding { offset, .. } => (22, n(offset)),
        BlobError::NonZeroScalePadding { offset, .. } => (23, n(offset)),
        BlobError::Gap { offset, .. } => (24, n(offset)),
        BlobError::OutOfOrder { tensor, .. } => (25, u32::from(tensor.0)),
        BlobError::NonCanonicalSize { expected, .. } => (26, n(expected)),
        BlobError::Int8OutOfRange { index, .. } => (27, n(index)),
    }
}

/// The first [`FaultCode::ModelInvalid`] code of a refused blob signature (feature
/// `signed-blobs`, `signed_blob::signature_error_code`); the codes below it are `BlobError`s.
pub const SIGNATURE_REFUSED: u8 = 64;

/// The `BlobError` (or signature refusal) a [`FaultCode::ModelInvalid`] code stands for.
pub fn blob_error_name(code: u8) -> &'static str {
    match code {
        1 => "TooShort",
        2 => "BadMagic",
        3 => "UnsupportedVersion",
        4 => "SizeMismatch",
        5 => "BadHeaderSize",
        6 => "ChecksumMismatch",
        7 => "Config",
        8 => "MisalignedBase",
        9 => "BigEndianTarget",
        10 => "UnknownTensor",
        11 => "DuplicateTensor",
        12 => "MissingTensor",
        13 => "WrongDtype",
        14 => "WrongShape",
        15 => "WrongLength",
        16 => "MisalignedTensor",
        17 => "OutOfBounds",
        18 => "Overlap",
        19 => "NonZeroReserved",
        20 => "NonFinite",
        21 => "NonFiniteScale",
        22 => "NonZeroPadding",
        23 => "NonZeroScalePadding",
        24 => "Gap",
        25 => "OutOfOrder",
        26 => "NonCanonicalSize",
        27 => "Int8OutOfRange",
        64 => "SignatureWrongLength",
        65 => "SignatureBadPublicKey",
        66 => "SignatureInvalid",
        _ => "unknown",
    }
}

impl FaultCode {
    /// A frame dropped for a reason other than a policy-core refusal.
    pub const fn frame_dropped(frame: u32, reason: DropReason) -> Self {
        FaultCode::FrameDropped {
            frame,
            reason: reason.code(),
            refusal: 0,
        }
    }

    /// A due decision not taken.
    pub const fn decision_missed(decision: u32, reason: MissReason) -> Self {
        FaultCode::DecisionMissed {
            decision,
            reason: reason.code(),
        }
    }

    /// A frame policy-core refused.
    pub const fn frame_refused(frame: u32, kind: StepErrorKind) -> Self {
        FaultCode::FrameDropped {
            frame,
            reason: DropReason::Refused.code(),
            refusal: kind.code(),
        }
    }

    /// A `FrameDropped` with its codes decoded (an error for undefined codes).
    pub fn dropped(&self) -> Option<Result<FrameDrop, WireError>> {
        match *self {
            FaultCode::FrameDropped {
                frame,
                reason,
                refusal,
            } => Some(
                drop_codes(reason, refusal).map(|(reason, refusal)| FrameDrop {
                    frame,
                    reason,
                    refusal,
                }),
            ),
            _ => None,
        }
    }
}

/// A `FaultCode::FrameDropped`, decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameDrop {
    pub frame: u32,
    pub reason: DropReason,
    /// What policy-core refused, exactly when `reason` is [`DropReason::Refused`].
    pub refusal: Option<StepErrorKind>,
}

/// Validates a `FrameDropped`'s two codes together: `refusal` names a kind exactly when
/// `reason` is `Refused`.
fn drop_codes(reason: u8, refusal: u8) -> Result<(DropReason, Option<StepErrorKind>), WireError> {
    let reason = DropReason::try_from(reason)?;
    match (reason, refusal) {
        (DropReason::Refused, code) => Ok((reason, Some(StepErrorKind::try_from(code)?))),
        (_, 0) => Ok((reason, None)),
        (_, _) => Err(WireError::BadField {
            field: "fault.refusal",
        }),
    }
}

/// Controller to host.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Uplink {
    Command(Command),
    Status(Status),
    Fault(FaultCode),
    /// Appended (issue 26): the controller's boot counter, which an authenticated link keyed
    /// at boot ([`crate::auth`], tag v2) binds every tag to; sent while the link is closed.
    Challenge(Challenge),
    /// Appended (schema 8): where a model update is, in answer to each update message and at
    /// each stage the controller reaches on its own (the golden trace, the switch, a revert).
    Update(UpdateReport),
}

/// A model update's progress (schema 8).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct UpdateReport {
    /// [`UpdateStage`]'s code.
    pub stage: u8,
    /// The stream offset the controller wants next (0 when none is being received): where a
    /// host resumes after a lost session or a refused chunk.
    pub next: u32,
    /// [`UpdateRefusal`]'s code exactly when `stage` is [`UpdateStage::Refused`], else 0.
    pub refusal: u8,
    /// The refusal's number (offset, counter, step, blob error code), the confirmed image's
    /// security counter, or 0.
    pub detail: u32,
}

impl UpdateReport {
    pub const fn new(stage: UpdateStage, next: u32, detail: u32) -> Self {
        UpdateReport {
            stage: stage.code(),
            next,
            refusal: 0,
            detail,
        }
    }

    pub const fn refused(refusal: UpdateRefusal, next: u32, detail: u32) -> Self {
        UpdateReport {
            stage: UpdateStage::Refused.code(),
            next,
            refusal: refusal.code(),
            detail,
        }
    }

    /// The stage and, for a refusal, its reason (an error for undefined codes).
    pub fn decoded(&self) -> Result<(UpdateStage, Option<UpdateRefusal>), WireError> {
        let stage = UpdateStage::try_from(self.stage)?;
        match (stage, self.refusal) {
            (UpdateStage::Refused, code) => Ok((stage, Some(UpdateRefusal::try_from(code)?))),
            (_, 0) => Ok((stage, None)),
            (_, _) => Err(WireError::BadField {
                field: "update.refusal",
            }),
        }
    }
}

/// What an authenticated controller contributes to each session's freshness: its boot
/// counter, from the trusted record (`update::boot`), so a session recorded before a restart
/// never authenticates after it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Challenge {
    pub boot: u32,
}

fn finite(field: &'static str, values: &[f32]) -> Result<(), WireError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(WireError::NonFinite { field })
    }
}

/// A payload of whole values of `unit` bytes (f16, f32, u16 millimetres): at least one, at
/// most `max` bytes.
fn payload(field: &'static str, data: &[u8], max: usize, unit: usize) -> Result<(), WireError> {
    if data.len() > max {
        return Err(WireError::PayloadTooLarge {
            field,
            len: data.len(),
            max,
        });
    }
    if data.is_empty() || !data.len().is_multiple_of(unit) {
        return Err(WireError::BadField { field });
    }
    Ok(())
}

/// Decodes a whole body, which must be the value's one canonical encoding
/// ([`super::canonical`]).
fn decode<'a, T: Deserialize<'a> + Serialize>(bytes: &'a [u8]) -> Result<T, WireError> {
    let (value, rest) = postcard::take_from_bytes(bytes).map_err(|_| WireError::Malformed)?;
    if !rest.is_empty() {
        return Err(WireError::TrailingBytes { count: rest.len() });
    }
    if let Some(offset) = super::canonical::first_difference(&value, bytes) {
        return Err(WireError::NonCanonical { offset });
    }
    Ok(value)
}

fn encode<T: Serialize>(value: &T, out: &mut [u8]) -> Result<usize, WireError> {
    postcard::to_slice(value, out)
        .map(|s| s.len())
        .map_err(|_| WireError::BufferTooSmall)
}

/// `parse` (decode, then `check`) and `emit` (`check`, then encode) for a message type: what
/// one end emits, the other parses, and neither end emits what it would refuse.
macro_rules! checked_codec {
    ($(#[$doc:meta])* impl $(<$lt:lifetime>)? for $t:ty) => {
        impl$(<$lt>)? $t {
            $(#[$doc])*
            pub fn parse(bytes: &$($lt)? [u8]) -> Result<Self, WireError> {
                let msg: Self = decode(bytes)?;
                msg.check()?;
                Ok(msg)
            }

            /// Encodes the message; refuses one `parse` would refuse.
            pub fn emit(&self, out: &mut [u8]) -> Result<usize, WireError> {
                self.check()?;
                encode(self, out)
            }
        }
    };
}

checked_codec! {
    /// Decodes and validates a message body.
    impl<'a> for Downlink<'a>
}

checked_codec! {
    /// Decodes and validates a message body: finite velocities, defined codes.
    impl for Uplink
}

impl Downlink<'_> {
    fn check(&self) -> Result<(), WireError> {
        match self {
            Downlink::Hello(_)
            | Downlink::Lidar(_)
            | Downlink::Heartbeat(_)
            | Downlink::Stop(_)
            | Downlink::UpdateFinish => Ok(()),
            Downlink::UpdateBegin(b) => {
                if b.metadata.len() != UPDATE_METADATA_LEN {
                    return Err(WireError::BadField {
                        field: "update.metadata",
                    });
                }
                if b.signature.len() != UPDATE_SIGNATURE_LEN {
                    return Err(WireError::BadField {
                        field: "update.signature",
                    });
                }
                Ok(())
            }
            Downlink::UpdateChunk(c) => payload("update.data", c.data, MAX_UPDATE_CHUNK_BYTES, 1),
            Downlink::FeatureChunk(c) => {
                if c.count == 0 || c.count > MAX_CHUNKS {
                    return Err(WireError::BadField {
                        field: "chunk.count",
                    });
                }
                if c.index >= c.count {
                    return Err(WireError::BadField {
                        field: "chunk.index",
                    });
                }
                payload("chunk.data", c.data, MAX_CHUNK_BYTES, 2)
            }
            Downlink::Bottleneck(b) => payload("bottleneck.data", b.data, MAX_BOTTLENECK_BYTES, 4),
            Downlink::BottleneckPart(p) => p.check(),
            Downlink::Scan(s) => payload("scan.ranges_mm", s.ranges_mm, MAX_SCAN_BYTES, 2),
            Downlink::Odometry(o) => finite("odometry", &[o.x, o.y, o.theta, o.v, o.w]),
            Downlink::Goal(g) => {
                finite("goal", &[g.r, g.phi])?;
                if g.r < 0.0 {
                    return Err(WireError::BadField { field: "goal.r" });
                }
                Ok(())
            }
            Downlink::AnchoredGoal(g) => {
                finite("anchored_goal", &[g.r, g.phi])?;
                finite(
                    "anchored_goal.start",
                    &[g.start_x, g.start_y, g.start_theta],
                )?;
                if g.r < 0.0 {
                    return Err(WireError::BadField {
                        field: "anchored_goal.r",
                    });
                }
                Ok(())
            }
        }
    }
}

impl Uplink {
    fn check(&self) -> Result<(), WireError> {
        match self {
            Uplink::Command(c) => finite("command", &[c.v, c.w]),
            Uplink::Challenge(_) => Ok(()),
            Uplink::Update(r) => r.decoded().map(|_| ()),
            Uplink::Status(s) => Mode::try_from(s.mode).map(|_| ()),
            Uplink::Fault(FaultCode::DecisionMissed { reason, .. }) => {
                MissReason::try_from(*reason).map(|_| ())
            }
            Uplink::Fault(f) => match f.dropped() {
                Some(codes) => codes.map(|_| ()),
                None => Ok(()),
            },
        }
    }
}
