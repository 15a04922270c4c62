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
mod error;
mod limits;
mod message;
mod packet;

pub use codes::{DropReason, MissReason, Mode, StepErrorKind, UpdateRefusal, UpdateStage};
pub use error::WireError;
pub use limits::{
    LIDAR_SECTORS, MAX_BOTTLENECK_BYTES, MAX_BOTTLENECK_VALUES, MAX_CHUNKS, MAX_CHUNK_BYTES,
    MAX_FRAME, MAX_PACKET, MAX_PARTED_BYTES, MAX_PARTED_VALUES, MAX_SCAN_BEAMS, MAX_SCAN_BYTES,
    MAX_UPDATE_CHUNK_BYTES, PARTS_CAPACITY, SCHEMA_VERSION, SEQ_LEN, TAG_ROOM, UPDATE_METADATA_LEN,
    UPDATE_SIGNATURE_LEN,
};
pub use message::{
    blob_error_code, blob_error_name, AnchoredGoal, BottleneckFrame, BottleneckPart, Challenge,
    Command, Downlink, FaultCode, FeatureChunk, FrameDrop, Goal, Heartbeat, Hello, LidarSummary,
    LinkCounters, Odometry, Scan, Status, Stop, UpdateBegin, UpdateChunk, UpdateReport, Uplink,
    LIDAR_NO_RETURN, SIGNATURE_REFUSED,
};
pub use packet::Packet;
