//! The host end of the link inside the simulation, on firmware-bridge's own encoder (the one
//! its decoder is tested against), and a fault injector on the wire in the manner of
//! smoltcp's `FaultInjector` and the bridge's fault-injection test: each packet is dropped or
//! has one bit flipped with the configured probabilities. Hello and goal are exempt, standing
//! for the acknowledged, retried session set-up a real host does.

use firmware_bridge::encoder::MAX_FRAMED;
use firmware_bridge::wire::{Downlink, WireError, MAX_CHUNK_BYTES};
use firmware_bridge::{HostEncoder, ModelId};
use serde::Serialize;
use test_support::Rng;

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

/// Per-packet fault probabilities (`--link-faults drop=0.01,corrupt=0.001`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct LinkFaults {
    pub drop: f32,
    pub corrupt: f32,
}

impl LinkFaults {
    pub fn parse(s: &str) -> Result<Self, String> {
        let mut f = LinkFaults::default();
        for part in s.split(',').filter(|p| !p.is_empty()) {
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| format!("link fault `{part}`: expected key=probability"))?;
            let p: f32 = v
                .parse()
                .ok()
                .filter(|p: &f32| (0.0..=1.0).contains(p))
                .ok_or_else(|| format!("link fault `{k}`: `{v}` is not a probability"))?;
            match k {
                "drop" => f.drop = p,
                "corrupt" => f.corrupt = p,
                _ => return Err(format!("link fault `{k}`: known are drop, corrupt")),
            }
        }
        Ok(f)
    }
}

/// The wire between host and controller.
pub struct Wire {
    faults: LinkFaults,
    rng: Rng,
    pub bytes: Vec<u8>,
    pub dropped: u32,
    pub corrupted: u32,
}

impl Wire {
    pub fn new(faults: LinkFaults, seed: u64) -> Self {
        Wire {
            faults,
            rng: Rng::new(seed),
            bytes: Vec::new(),
            dropped: 0,
            corrupted: 0,
        }
    }

    /// Sends a packet that the session protocol would retry until delivered.
    pub fn send_reliably(&mut self, packet: &[u8]) {
        self.bytes.extend_from_slice(packet);
    }

    pub fn send(&mut self, packet: &[u8]) {
        if self.faults.drop > 0.0 && self.rng.chance(self.faults.drop) {
            self.dropped += 1;
            return;
        }
        let start = self.bytes.len();
        self.bytes.extend_from_slice(packet);
        if self.faults.corrupt > 0.0 && self.rng.chance(self.faults.corrupt) && !packet.is_empty() {
            let i = start + self.rng.below(packet.len());
            self.bytes[i] ^= 1 << self.rng.below(8);
            self.corrupted += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_spec_parses_and_refuses() {
        assert_eq!(
            LinkFaults::parse("drop=0.1,corrupt=0.01").unwrap(),
            LinkFaults {
                drop: 0.1,
                corrupt: 0.01
            }
        );
        assert!(LinkFaults::parse("drop=2").is_err());
        assert!(LinkFaults::parse("delay=0.1").is_err());
        assert_eq!(LinkFaults::parse("").unwrap(), LinkFaults::default());
    }
}
