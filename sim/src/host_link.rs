//! The host end of the link inside the simulation, on firmware-bridge's own encoder (the one
//! its decoder is tested against), and the wire through test-support's `FaultInjector`, the
//! one firmware-bridge's fault-injection test drives (drop, corrupt, duplicate, reorder,
//! delay, garbage per packet). Hello and goal are exempt, standing for the acknowledged,
//! retried session set-up a real host does.

use firmware_bridge::encoder::MAX_FRAMED;
use firmware_bridge::wire::{Downlink, WireError, MAX_CHUNK_BYTES};
use firmware_bridge::{HostEncoder, ModelId};
use serde::Serialize;
use test_support::{FaultInjector, FaultRates, Injected, Rng};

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

/// Per-packet fault probabilities (`--link-faults drop=0.01,corrupt=0.001`), with the
/// meanings of test-support's `FaultInjector`, the one firmware-bridge's fault-injection
/// test drives.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct LinkFaults {
    pub drop: f32,
    pub corrupt: f32,
    pub duplicate: f32,
    pub reorder: f32,
    /// Held back 30 to 430 ms.
    pub delay: f32,
    /// Stray bytes before the packet.
    pub garbage: f32,
}

impl LinkFaults {
    pub const KEYS: &'static str = "drop, corrupt, duplicate, reorder, delay, garbage";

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
            let slot = match k {
                "drop" => &mut f.drop,
                "corrupt" => &mut f.corrupt,
                "duplicate" => &mut f.duplicate,
                "reorder" => &mut f.reorder,
                "delay" => &mut f.delay,
                "garbage" => &mut f.garbage,
                _ => return Err(format!("link fault `{k}`: known are {}", Self::KEYS)),
            };
            *slot = p;
        }
        Ok(f)
    }

    fn rates(&self) -> FaultRates {
        FaultRates {
            drop: self.drop,
            corrupt: self.corrupt,
            duplicate: self.duplicate,
            reorder: self.reorder,
            delay: self.delay,
            garbage: self.garbage,
        }
    }
}

/// The wire between host and controller: what arrives this tick, through the injector.
pub struct Wire {
    injector: FaultInjector,
    now_ms: u64,
    pub bytes: Vec<u8>,
}

impl Wire {
    pub fn new(faults: LinkFaults, seed: u64) -> Self {
        Wire {
            injector: FaultInjector::new(faults.rates(), Rng::new(seed)),
            now_ms: 0,
            bytes: Vec::new(),
        }
    }

    /// Advances the wire's clock; delayed packets now due arrive.
    pub fn clock(&mut self, now_ms: u64) {
        self.now_ms = now_ms;
        self.injector.release(now_ms, &mut self.bytes);
    }

    /// Sends a packet that the session protocol would retry until delivered.
    pub fn send_reliably(&mut self, packet: &[u8]) {
        self.bytes.extend_from_slice(packet);
    }

    pub fn send(&mut self, packet: &[u8]) {
        self.injector
            .send(self.now_ms, packet.to_vec(), &mut self.bytes);
    }

    /// Faults injected so far: [drop, corrupt, duplicate, reorder, delay, garbage].
    pub fn injected(&self) -> Injected {
        self.injector.injected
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
                corrupt: 0.01,
                ..LinkFaults::default()
            }
        );
        assert_eq!(
            LinkFaults::parse("delay=0.5,reorder=0.25,duplicate=1,garbage=0")
                .unwrap()
                .delay,
            0.5
        );
        assert!(LinkFaults::parse("drop=2").is_err());
        assert!(LinkFaults::parse("jitter=0.1").is_err());
        assert_eq!(LinkFaults::parse("").unwrap(), LinkFaults::default());
    }
}
