//! Why bytes are not a valid packet or message.

use core::fmt;

use super::limits::SCHEMA_VERSION;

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
