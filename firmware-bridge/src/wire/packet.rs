//! Zero-copy view of one unframed packet: `seq u32le | message | crc32le`.

use super::error::WireError;
use super::limits::SEQ_LEN;
use crate::crc::{self, CRC_LEN};

/// A packet whose length and CRC were checked; its accessors cannot fail.
#[derive(Clone, Copy, Debug)]
pub struct Packet<'a> {
    /// Sequence number and message, the CRC stripped.
    body: &'a [u8],
}

impl<'a> Packet<'a> {
    /// Checks the length and the CRC.
    pub fn new_checked(bytes: &'a [u8]) -> Result<Self, WireError> {
        if bytes.len() < SEQ_LEN + CRC_LEN {
            return Err(WireError::TooShort { len: bytes.len() });
        }
        let body = crc::verify(bytes).ok_or(WireError::BadChecksum)?;
        Ok(Packet { body })
    }

    pub fn seq(&self) -> u32 {
        let mut b = [0u8; SEQ_LEN];
        if let Some(head) = self.body.get(..SEQ_LEN) {
            b.copy_from_slice(head);
        }
        u32::from_le_bytes(b)
    }

    /// The postcard-encoded message.
    pub fn message(&self) -> &'a [u8] {
        self.body.get(SEQ_LEN..).unwrap_or(&[])
    }

    /// Splits off a trailing authentication tag: the packet without it, and the tag.
    #[cfg(feature = "auth-link")]
    pub fn split_tag(&self) -> Result<(Packet<'a>, &'a [u8]), WireError> {
        use crate::auth::TAG_LEN;
        let split = self
            .body
            .len()
            .checked_sub(TAG_LEN)
            .filter(|&n| n >= SEQ_LEN)
            .ok_or(WireError::TooShort {
                len: self.body.len() + CRC_LEN,
            })?;
        let (body, tag) = self.body.split_at(split);
        Ok((Packet { body }, tag))
    }

    /// Sequence number and message: what a tag covers.
    #[cfg(feature = "auth-link")]
    pub fn body(&self) -> &'a [u8] {
        self.body
    }

    /// Writes `seq`, the message `emit` produces, and the CRC into `out`; returns the length.
    pub fn emit(
        seq: u32,
        out: &mut [u8],
        emit: impl FnOnce(&mut [u8]) -> Result<usize, WireError>,
    ) -> Result<usize, WireError> {
        Self::emit_sealed::<0>(seq, out, emit, |_| [0; 0])
    }

    /// [`Self::emit`] with a trailer of `T` bytes computed over seq and message (the
    /// authentication tag) between the message and the CRC.
    pub fn emit_sealed<const T: usize>(
        seq: u32,
        out: &mut [u8],
        emit: impl FnOnce(&mut [u8]) -> Result<usize, WireError>,
        seal: impl FnOnce(&[u8]) -> [u8; T],
    ) -> Result<usize, WireError> {
        if out.len() < SEQ_LEN + T + CRC_LEN {
            return Err(WireError::BufferTooSmall);
        }
        let (head, rest) = out.split_at_mut(SEQ_LEN);
        head.copy_from_slice(&seq.to_le_bytes());
        let room = rest.len() - T - CRC_LEN;
        let n = emit(rest.get_mut(..room).ok_or(WireError::BufferTooSmall)?)?;
        let body_end = SEQ_LEN + n;
        let trailer = seal(out.get(..body_end).ok_or(WireError::BufferTooSmall)?);
        out.get_mut(body_end..body_end + T)
            .ok_or(WireError::BufferTooSmall)?
            .copy_from_slice(&trailer);
        let end = body_end + T;
        let crc = crc::crc32(out.get(..end).ok_or(WireError::BufferTooSmall)?);
        out.get_mut(end..end + CRC_LEN)
            .ok_or(WireError::BufferTooSmall)?
            .copy_from_slice(&crc.to_le_bytes());
        Ok(end + CRC_LEN)
    }
}
