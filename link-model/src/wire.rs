//! The wire between the host and the controller, in simulated time: what the host sends goes
//! through a [`FaultInjector`] (per-packet dice), then, if one is given, a physical [`Line`]
//! (baud rate, bit errors, bursts); what arrives is read tick by tick.

use seeded::Rng;

use crate::{FaultInjector, FaultRates, Injected, Line, LineSpec};

/// Bytes in flight from one end to the other. Packets are sent whole (the faults act on
/// packets); the reader reads [`Self::bytes`], everything that has arrived since it last
/// cleared it.
pub struct Wire {
    injector: FaultInjector,
    line: Option<Line>,
    now_us: u64,
    pub bytes: Vec<u8>,
}

impl Wire {
    /// An instant wire faulting at `rates`, its dice drawn from `seed`.
    pub fn new(rates: FaultRates, seed: u64) -> Self {
        Self::with_line(rates, None, seed)
    }

    /// A wire faulting at `rates` over the line `line` (none: bytes take no time).
    pub fn with_line(rates: FaultRates, line: Option<LineSpec>, seed: u64) -> Self {
        Wire {
            injector: FaultInjector::new(rates, Rng::new(seed)),
            line: line.map(|spec| Line::new(spec, Rng::new(seed ^ 0x6c69_6e65))),
            now_us: 0,
            bytes: Vec::new(),
        }
    }

    /// Advances the wire's clock (ms); what is due arrives.
    pub fn clock(&mut self, now_ms: u64) {
        self.clock_us(now_ms.saturating_mul(1000));
    }

    /// Advances the wire's clock (us): delayed packets now due go out, and what the line has
    /// carried by now arrives.
    pub fn clock_us(&mut self, now_us: u64) {
        self.now_us = now_us;
        let mut released = Vec::new();
        self.injector.release(now_us / 1000, &mut released);
        self.put(released);
        if let Some(line) = self.line.as_mut() {
            line.deliver(now_us, &mut self.bytes);
        }
    }

    fn put(&mut self, bytes: Vec<u8>) {
        match self.line.as_mut() {
            Some(line) => line.transmit(self.now_us, bytes),
            None => self.bytes.extend(bytes),
        }
    }

    /// Sends one framed packet through the faults (and onto the line).
    pub fn send(&mut self, packet: &[u8]) {
        let mut out = Vec::new();
        self.injector
            .send(self.now_us / 1000, packet.to_vec(), &mut out);
        self.put(out);
        if let Some(line) = self.line.as_mut() {
            // Bytes of a line without a baud rate arrive at once.
            line.deliver(self.now_us, &mut self.bytes);
        }
    }

    /// When `bytes` bytes sent now would arrive (us), given what is queued before them.
    pub fn arrival_us(&self, bytes: usize) -> u64 {
        self.line
            .as_ref()
            .map_or(self.now_us, |l| l.arrival_us(self.now_us, bytes))
    }

    /// Faults injected so far: [drop, corrupt, duplicate, reorder, delay, garbage].
    pub fn injected(&self) -> Injected {
        self.injector.injected
    }

    /// What the line did so far: [bits flipped, packets destroyed by a burst].
    pub fn line_injected(&self) -> [u64; 2] {
        self.line.as_ref().map_or([0; 2], |l| l.injected)
    }
}
