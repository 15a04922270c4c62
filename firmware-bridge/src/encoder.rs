//! Packet encoding for both ends: sequence number, message, CRC, then COBS and the delimiter.
//! Plain `no_std` code with fixed buffers: the controller encodes its uplink with it, and
//! host-tools (or a test) encodes the downlink with the same functions the controller's
//! decoder is tested against.

use crate::framing;
use crate::identity::ModelId;
use crate::wire::{Downlink, FeatureChunk, Hello, Packet, Uplink, WireError, MAX_PACKET};

/// A message that can be emitted into a packet.
pub trait Emit {
    fn emit_into(&self, out: &mut [u8]) -> Result<usize, WireError>;

    /// The session a Hello opens (what its tag is computed in).
    fn opens_session(&self) -> Option<u32> {
        None
    }
}

impl Emit for Downlink<'_> {
    fn emit_into(&self, out: &mut [u8]) -> Result<usize, WireError> {
        self.emit(out)
    }

    fn opens_session(&self) -> Option<u32> {
        match self {
            Downlink::Hello(h) => Some(h.session),
            _ => None,
        }
    }
}

impl Emit for Uplink {
    fn emit_into(&self, out: &mut [u8]) -> Result<usize, WireError> {
        self.emit(out)
    }
}

/// Bytes a framed packet of `packet` unframed bytes needs, delimiter included.
pub const fn framed_len(packet: usize) -> usize {
    framing::max_encoded_len(packet) + 1
}

/// Output buffer size that holds any framed downlink packet.
pub const MAX_FRAMED: usize = framed_len(MAX_PACKET);

/// Numbers and frames packets; `N` bounds the unframed packet.
pub struct Encoder<const N: usize> {
    seq: u32,
    packet: [u8; N],
    /// The pre-shared key, the session the packets are tagged in, and the controller's boot
    /// counter the tags bind (tag v2), once its challenge was read.
    #[cfg(feature = "auth-link")]
    auth: Option<(crate::auth::LinkKey, u32, Option<u32>)>,
}

/// The host end: room for the largest downlink packet.
pub type HostEncoder = Encoder<MAX_PACKET>;

impl<const N: usize> Default for Encoder<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> Encoder<N> {
    pub const fn new() -> Self {
        Encoder {
            seq: 0,
            packet: [0; N],
            #[cfg(feature = "auth-link")]
            auth: None,
        }
    }

    /// Tags every packet from now on with `key` (the controller must have the same key); the
    /// next Hello sets the session the tags are bound to.
    #[cfg(feature = "auth-link")]
    pub fn set_link_key(&mut self, key: crate::auth::LinkKey) {
        self.auth = Some((key, 0, None));
    }

    /// Binds every tag from now on to the controller's boot counter (its
    /// [`crate::wire::Challenge`]): tag v2. Call it before the Hello of a new session.
    #[cfg(feature = "auth-link")]
    pub fn set_link_boot(&mut self, boot: u32) {
        if let Some(auth) = self.auth.as_mut() {
            auth.2 = Some(boot);
        }
    }

    /// The seq the next packet gets.
    pub fn next_seq(&self) -> u32 {
        self.seq
    }

    /// Frames `msg` into `out` (COBS, delimiter last) with the next seq; returns its length.
    pub fn encode(&mut self, msg: &impl Emit, out: &mut [u8]) -> Result<usize, WireError> {
        let n = self.seal(msg)?;
        let packet = self.packet.get(..n).ok_or(WireError::BufferTooSmall)?;
        let framed = framing::encode(packet, out).map_err(|_| WireError::BufferTooSmall)?;
        self.seq = self.seq.wrapping_add(1);
        Ok(framed)
    }
}

impl<const N: usize> Encoder<N> {
    #[cfg(not(feature = "auth-link"))]
    fn seal(&mut self, msg: &impl Emit) -> Result<usize, WireError> {
        Packet::emit(self.seq, &mut self.packet, |body| msg.emit_into(body))
    }

    #[cfg(feature = "auth-link")]
    fn seal(&mut self, msg: &impl Emit) -> Result<usize, WireError> {
        let Some((key, session, boot)) = self.auth.as_mut() else {
            return Packet::emit(self.seq, &mut self.packet, |body| msg.emit_into(body));
        };
        if let Some(s) = msg.opens_session() {
            *session = s;
        }
        let (session, boot) = (*session, *boot);
        Packet::emit_sealed(
            self.seq,
            &mut self.packet,
            |body| msg.emit_into(body),
            |body| key.tag_at(boot, session, body),
        )
    }
}

impl HostEncoder {
    /// The opening packet of a host session, for the model `model_id`.
    pub fn hello(
        &mut self,
        session: u32,
        model_id: ModelId,
        out: &mut [u8],
    ) -> Result<usize, WireError> {
        self.encode(&Downlink::Hello(Hello::new(session, model_id)), out)
    }

    /// Frames one feature frame (`features`: P x E f16 little-endian, token-major) as chunks of
    /// `tokens_per_chunk` tokens of `embed_dim` values, handing each framed packet to `sink`.
    pub fn feature_frame(
        &mut self,
        frame: u32,
        features: &[u8],
        embed_dim: usize,
        tokens_per_chunk: usize,
        out: &mut [u8],
        mut sink: impl FnMut(&[u8]),
    ) -> Result<(), WireError> {
        let chunk_bytes = embed_dim
            .checked_mul(2)
            .and_then(|b| b.checked_mul(tokens_per_chunk))
            .filter(|&b| b > 0)
            .ok_or(WireError::BadField {
                field: "tokens_per_chunk",
            })?;
        let count = features.len().div_ceil(chunk_bytes);
        let count = u16::try_from(count).map_err(|_| WireError::BadField {
            field: "chunk.count",
        })?;
        for (index, data) in (0..count).zip(features.chunks(chunk_bytes)) {
            let chunk = FeatureChunk {
                frame,
                index,
                count,
                data,
            };
            let n = self.encode(&Downlink::FeatureChunk(chunk), out)?;
            sink(out.get(..n).unwrap_or(&[]));
        }
        Ok(())
    }
}

/// Unframes and parses one uplink packet (what the host reads back), given the bytes between
/// two delimiters after COBS decoding.
pub fn parse_uplink(packet: &[u8]) -> Result<(u32, Uplink), WireError> {
    let p = Packet::new_checked(packet)?;
    Ok((p.seq(), Uplink::parse(p.message())?))
}
