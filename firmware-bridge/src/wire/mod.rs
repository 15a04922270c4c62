//! The bytes on the link, kept apart from any protocol state (as smoltcp's `wire/`):
//! [`Packet`] is a zero-copy view of one unframed packet (sequence number, body, CRC), and
//! [`Downlink`] / [`Uplink`] are the validated messages, whose `parse` and `emit` never panic.
//! `parse` takes only the canonical encoding, the one `emit` writes, so a message has exactly
//! one byte string (see `canonical.rs` for why that matters on the authenticated link).
//!
//! One packet, before COBS framing:
//!
//! ```text
//! +-----------+----------------------------+-----------+
//! | seq u32le | postcard(Downlink|Uplink)  | crc32 le  |   crc over seq + message
//! +-----------+----------------------------+-----------+
//! ```

mod canonical;
mod codes;
mod message;
mod packet;

pub use codes::{DropReason, Mode, StepErrorKind};
pub use message::{
    blob_error_code, blob_error_name, AnchoredGoal, BottleneckFrame, Command, Downlink, FaultCode,
    FeatureChunk, FrameDrop, Goal, Heartbeat, Hello, LidarSummary, LinkCounters, Odometry, Scan,
    Status, Uplink, LIDAR_NO_RETURN, SIGNATURE_REFUSED,
};
pub use packet::{Packet, SEQ_LEN};

use core::fmt;

/// Version of this message schema; a [`Hello`] with any other value is refused.
/// 2: `FaultCode::FrameDropped` carries a `refusal` byte (the policy-core error's kind), and
/// the uplink's code bytes are validated on decode.
/// 3: `Hello` and `FaultCode::ModelMismatch` name the model by its SHA-256
/// ([`crate::identity::ModelId`]) instead of its CRC-32; `LinkCounters` counts `bad_tags`.
/// 4: `Downlink::Scan` (appended variant 7), a lidar agent's observation, and
/// `DropReason::WrongInput`; `Downlink::AnchoredGoal` (appended variant 8) starts an episode
/// whose odometry is absolute; `Goal` keeps its meaning (odometry relative to the episode start).
pub const SCHEMA_VERSION: u16 = 4;

/// Sectors of a [`LidarSummary`], evenly spaced over the full turn.
pub const LIDAR_SECTORS: usize = 16;

/// Largest feature payload of one [`FeatureChunk`]: four 768-wide f16 tokens.
pub const MAX_CHUNK_BYTES: usize = 6144;

/// Largest [`BottleneckFrame`] payload (f32 little-endian): 2048 values, e.g. PAP K=8 x P=256.
pub const MAX_BOTTLENECK_BYTES: usize = 8192;

/// f32 values of the largest bottleneck.
pub const MAX_BOTTLENECK_VALUES: usize = MAX_BOTTLENECK_BYTES / 4;

/// Beams of one [`Scan`], at most: one packet, no reassembly (a 2048-beam scan is 4 KiB of
/// u16, half the bottleneck payload that sizes [`MAX_PACKET`], so it fits with room to spare).
/// A lidar agent's B comes from its blob (72 in the default `make_config`: 144 bytes, about
/// 13 ms at 115200 baud, well inside a 3 Hz step).
pub const MAX_SCAN_BEAMS: usize = 2048;

/// Largest [`Scan`] payload: [`MAX_SCAN_BEAMS`] u16.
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

/// Why bytes are not a valid packet or message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WireError {
    /// Fewer bytes than a sequence number and a CRC.
    TooShort { len: usize },
    /// The CRC does not match the packet's contents.
    BadChecksum,
    /// postcard could not decode the message (unknown variant, truncated field, ...).
    Malformed,
    /// Bytes left over after the message.
    TrailingBytes { count: usize },
    /// A field is outside what the schema allows.
    BadField { field: &'static str },
    /// A float field is NaN or infinite.
    NonFinite { field: &'static str },
    /// A payload is larger than its compile-time limit.
    PayloadTooLarge {
        field: &'static str,
        len: usize,
        max: usize,
    },
    /// The output buffer cannot hold the packet.
    BufferTooSmall,
    /// A one-byte code names nothing this schema defines.
    UnknownCode { field: &'static str, code: u8 },
    /// The body decodes, but is not the message's canonical encoding (an over-long varint in a
    /// tag, an integer or a length): it first differs from it at byte `offset` of the message.
    NonCanonical { offset: usize },
}

impl fmt::Display for WireError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WireError::TooShort { len } => {
                write!(f, "packet of {len} bytes is shorter than seq + crc")
            }
            WireError::BadChecksum => write!(f, "packet CRC-32 mismatch"),
            WireError::Malformed => write!(f, "message body does not decode"),
            WireError::TrailingBytes { count } => {
                write!(f, "{count} bytes after the end of the message")
            }
            WireError::BadField { field } => write!(f, "field `{field}` out of range"),
            WireError::NonFinite { field } => write!(f, "field `{field}` is NaN or infinite"),
            WireError::PayloadTooLarge { field, len, max } => {
                write!(f, "`{field}` holds {len} bytes, the limit is {max}")
            }
            WireError::BufferTooSmall => write!(f, "output buffer too small for the packet"),
            WireError::NonCanonical { offset } => write!(
                f,
                "message byte {offset} differs from the message's canonical encoding (an \
                 over-long varint?): a message has one byte string"
            ),
            WireError::UnknownCode { field, code } => {
                write!(
                    f,
                    "`{field}` code {code} is not defined by schema {SCHEMA_VERSION}"
                )
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for WireError {}
