//! The wire between the host and the controller, in simulated time: what the host sends goes
//! through a [`FaultInjector`], and what arrives is read tick by tick.

use seeded::Rng;

use crate::{FaultInjector, FaultRates, Injected};

/// Bytes in flight from the host to the controller. Packets are sent whole (the faults act on
/// packets); the controller reads [`Self::bytes`], everything that has arrived since the reader
/// last cleared it.
pub struct Wire {
    injector: FaultInjector,
    now_ms: u64,
    pub bytes: Vec<u8>,
}

impl Wire {
    /// A wire faulting at `rates`, its dice drawn from `seed`.
    pub fn new(rates: FaultRates, seed: u64) -> Self {
        Wire {
            injector: FaultInjector::new(rates, Rng::new(seed)),
            now_ms: 0,
            bytes: Vec::new(),
        }
    }

    /// Advances the wire's clock; delayed packets now due arrive.
    pub fn clock(&mut self, now_ms: u64) {
        self.now_ms = now_ms;
        self.injector.release(now_ms, &mut self.bytes);
    }

    /// Sends a packet that the session protocol would retry until delivered: it arrives as
    /// sent, past the faults.
    pub fn send_reliably(&mut self, packet: &[u8]) {
        self.bytes.extend_from_slice(packet);
    }

    /// Sends one framed packet through the faults.
    pub fn send(&mut self, packet: &[u8]) {
        self.injector
            .send(self.now_ms, packet.to_vec(), &mut self.bytes);
    }

    /// Faults injected so far: [drop, corrupt, duplicate, reorder, delay, garbage].
    pub fn injected(&self) -> Injected {
        self.injector.injected
    }
}
