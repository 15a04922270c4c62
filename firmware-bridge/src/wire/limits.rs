//! The schema's version and its compile-time sizes: what every buffer on both ends of the
//! link is sized by.

/// Bytes of the sequence number that starts every packet.
pub const SEQ_LEN: usize = 4;

/// Version of this message schema; a [`Hello`](super::Hello) with any other value is refused.
/// 2: `FaultCode::FrameDropped` carries a `refusal` byte (the policy-core error's kind), and
/// the uplink's code bytes are validated on decode.
/// 3: `Hello` and `FaultCode::ModelMismatch` name the model by its SHA-256
/// ([`crate::identity::ModelId`]) instead of its CRC-32; `LinkCounters` counts `bad_tags`.
/// 4: `Downlink::Scan` (appended variant 7), a lidar agent's observation, and
/// `DropReason::WrongInput`; `Downlink::AnchoredGoal` (appended variant 8) starts an episode
/// whose odometry is absolute; `Goal` keeps its meaning (odometry relative to the episode start).
/// 5: the controller owns the decision clock and episodes are idempotent: `Odometry` carries
/// the host's `seq`, `Goal`/`AnchoredGoal` an `episode` id, `Command` the odometry `seq` its
/// decision used, `Status` the open `session` and the current `episode`, `LinkCounters`
/// `decisions_missed` and `observations_superseded`; `FaultCode::DecisionMissed` (appended)
/// and `DropReason::Outdated`.
/// 6: `Downlink::BottleneckPart` (appended variant 9): a bottleneck larger than one packet, or
/// sent with Reed-Solomon parity, in parts (`crate::parts`); `DropReason::TooFewParts`;
/// `LinkCounters::observations_recovered`. A schema-5 controller would count every part as
/// malformed and never step; the bump makes the Hello say so instead.
/// 7: `Downlink::Stop` (appended variant 10): the host stops the episode at once. A schema-6
/// controller would count it as malformed and drive on until its watchdog; the bump makes
/// the Hello say so instead.
/// 8: model updates over the link (issue 26): `Downlink::UpdateBegin`, `UpdateChunk`,
/// `UpdateFinish` (appended variants 11-13) and `Uplink::Update` (an `UpdateReport`: stage,
/// next offset, refusal code). A schema-7 controller would count every update packet as
/// malformed; the bump makes the Hello say so instead.
pub const SCHEMA_VERSION: u16 = 8;

/// Bytes of an update's signed metadata (`update::Metadata`).
pub const UPDATE_METADATA_LEN: usize = 76;

/// Bytes of the Ed25519 signature over it.
pub const UPDATE_SIGNATURE_LEN: usize = 64;

/// Largest [`UpdateChunk`](super::UpdateChunk) payload: 4 KiB, half the bottleneck payload
/// that sizes [`MAX_PACKET`], so a chunk fits one packet with its tag, and the controller's
/// inbox for it stays small. About 0.36 s at 115200 baud; a 34 MB image is 8,300 chunks.
pub const MAX_UPDATE_CHUNK_BYTES: usize = 4096;

/// Sectors of a [`LidarSummary`](super::LidarSummary), evenly spaced over the full turn.
pub const LIDAR_SECTORS: usize = 16;

/// Largest feature payload of one [`FeatureChunk`](super::FeatureChunk): four 768-wide f16 tokens.
pub const MAX_CHUNK_BYTES: usize = 6144;

/// Largest [`BottleneckFrame`](super::BottleneckFrame) payload (f32 little-endian): 2048 values, e.g. PAP K=8 x P=256.
pub const MAX_BOTTLENECK_BYTES: usize = 8192;

/// f32 values of the largest bottleneck.
pub const MAX_BOTTLENECK_VALUES: usize = MAX_BOTTLENECK_BYTES / 4;

/// Largest bottleneck carried in [`BottleneckPart`](super::BottleneckPart)s (f32 LE): 4096
/// values. Holds CAP K=4 over ViT-B/14 (3,072 values) and K=8 maps or components over 261
/// tokens (ViT/14 with registers: 2,088 values, the 8,352 bytes one packet cannot carry).
pub const MAX_PARTED_BYTES: usize = 16384;

/// f32 values of the largest parted bottleneck.
pub const MAX_PARTED_VALUES: usize = MAX_PARTED_BYTES / 4;

/// Bytes the controller holds for the parts of one observation, data and parity together:
/// `(data_parts + parity_parts) * part length` must fit. The largest bottleneck with half its
/// size again in parity (k = 8, m = 4 over 16 KiB), or 8,352 bytes at k = 2, m = 2 or more.
pub const PARTS_CAPACITY: usize = MAX_PARTED_BYTES + MAX_PARTED_BYTES / 2;

/// Beams of one [`Scan`](super::Scan), at most: one packet, no reassembly (a 2048-beam scan is 4 KiB of
/// u16, half the bottleneck payload that sizes [`MAX_PACKET`], so it fits with room to spare).
/// A lidar agent's B comes from its blob (72 in the default `make_config`: 144 bytes, about
/// 13 ms at 115200 baud, well inside a 3 Hz step).
pub const MAX_SCAN_BEAMS: usize = 2048;

/// Largest [`Scan`](super::Scan) payload: [`MAX_SCAN_BEAMS`] u16.
pub const MAX_SCAN_BYTES: usize = 2 * MAX_SCAN_BEAMS;

/// Chunks of one feature frame, at most.
pub const MAX_CHUNKS: u16 = 1024;

/// Postcard overhead of the largest message beyond its payload (variant tag, varints, length).
const MESSAGE_OVERHEAD: usize = 24;

/// Bytes of the authentication tag on a downlink packet (feature `auth-link`), 0 without.
#[cfg(feature = "auth-link")]
pub const TAG_ROOM: usize = crate::auth::TAG_LEN;
/// Bytes of the authentication tag on a downlink packet (feature `auth-link`), 0 without.
#[cfg(not(feature = "auth-link"))]
pub const TAG_ROOM: usize = 0;

/// Largest unframed packet: sequence number, message, tag (if any), CRC.
pub const MAX_PACKET: usize =
    SEQ_LEN + MESSAGE_OVERHEAD + MAX_BOTTLENECK_BYTES + TAG_ROOM + crate::crc::CRC_LEN;

/// Largest framed packet on the wire, delimiter excluded: what a receive buffer must hold.
pub const MAX_FRAME: usize = crate::framing::max_encoded_len(MAX_PACKET);
