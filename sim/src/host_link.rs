//! The host end of the link inside the simulation, on firmware-bridge's own encoder (the one
//! its decoder is tested against); the wire it sends through is link-model's.

use firmware_bridge::encoder::MAX_FRAMED;
use firmware_bridge::wire::{Downlink, WireError, MAX_CHUNK_BYTES};
use firmware_bridge::{HostEncoder, ModelId};

pub struct HostLink {
    encoder: HostEncoder,
    buf: Vec<u8>,
}

impl Default for HostLink {
    fn default() -> Self {
        Self::new()
    }
}

impl HostLink {
    pub fn new() -> Self {
        HostLink {
            encoder: HostEncoder::new(),
            buf: vec![0; MAX_FRAMED],
        }
    }

    pub fn hello(&mut self, session: u32, model: ModelId) -> Result<Vec<u8>, WireError> {
        let n = self.encoder.hello(session, model, &mut self.buf)?;
        Ok(self.buf[..n].to_vec())
    }

    pub fn send(&mut self, msg: &Downlink<'_>) -> Result<Vec<u8>, WireError> {
        let n = self.encoder.encode(msg, &mut self.buf)?;
        Ok(self.buf[..n].to_vec())
    }

    /// One frame of features (P x E f16 little-endian) as framed chunk packets, each as big
    /// as a chunk may be.
    pub fn features(
        &mut self,
        frame: u32,
        features: &[u8],
        embed_dim: usize,
    ) -> Result<Vec<Vec<u8>>, WireError> {
        let tokens = (MAX_CHUNK_BYTES / (2 * embed_dim.max(1))).max(1);
        let mut out = Vec::new();
        let mut buf = std::mem::take(&mut self.buf);
        let r = self
            .encoder
            .feature_frame(frame, features, embed_dim, tokens, &mut buf, |p| {
                out.push(p.to_vec())
            });
        self.buf = buf;
        r.map(|()| out)
    }
}
