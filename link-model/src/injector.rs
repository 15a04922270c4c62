//! Link faults in the manner of smoltcp's `FaultInjector`: each packet on its way to the wire
//! is dropped, corrupted (one bit), delayed, preceded by stray garbage bytes, swapped with the
//! next one, or duplicated, at set rates. firmware-bridge's fault-injection test and the
//! simulation's wire both drive it, so both mean the same thing by a rate.
//!
//! The dice are thrown in a fixed order per packet (drop, corrupt, delay, garbage,
//! duplicate, reorder); the bridge test's outcomes and the sim's committed evaluation were
//! recorded against that order.

use seeded::Rng;

use crate::FaultRates;

/// What was injected: [drop, corrupt, duplicate, reorder, delay, garbage].
pub type Injected = [u32; 6];

pub struct FaultInjector {
    pub rates: FaultRates,
    rng: Rng,
    /// Packets held back: (release time in ms, bytes).
    delayed: Vec<(u64, Vec<u8>)>,
    /// A packet waiting to go out after the next one.
    swapped: Option<Vec<u8>>,
    pub injected: Injected,
}

impl FaultInjector {
    pub fn new(rates: FaultRates, rng: Rng) -> Self {
        FaultInjector {
            rates,
            rng,
            delayed: Vec::new(),
            swapped: None,
            injected: [0; 6],
        }
    }

    /// Sends `packet` at `now` (ms) onto `wire`, faults applied. A delayed packet is held
    /// 30 to 430 ms and goes out on a later [`release`](Self::release).
    pub fn send(&mut self, now: u64, mut packet: Vec<u8>, wire: &mut Vec<u8>) {
        let r = self.rates;
        if self.rng.chance(r.drop) {
            self.injected[0] += 1;
            return;
        }
        if self.rng.chance(r.corrupt) && !packet.is_empty() {
            self.injected[1] += 1;
            let at = self.rng.below(packet.len());
            packet[at] ^= 1 << self.rng.below(8);
        }
        if self.rng.chance(r.delay) {
            self.injected[4] += 1;
            let hold = 30 + self.rng.below(400) as u64;
            self.delayed.push((now + hold, packet));
            return;
        }
        if self.rng.chance(r.garbage) {
            self.injected[5] += 1;
            for _ in 0..1 + self.rng.below(40) {
                wire.push(self.rng.next_u64() as u8);
            }
        }
        let duplicate = self.rng.chance(r.duplicate);
        if let Some(earlier) = self.swapped.take() {
            wire.extend(&packet);
            wire.extend(earlier);
        } else if self.rng.chance(r.reorder) {
            self.injected[3] += 1;
            self.swapped = Some(packet.clone());
            return;
        } else {
            wire.extend(&packet);
        }
        if duplicate {
            self.injected[2] += 1;
            wire.extend(packet);
        }
    }

    /// Puts the delayed packets that are due at `now` (ms) onto `wire`.
    pub fn release(&mut self, now: u64, wire: &mut Vec<u8>) {
        let (due, later): (Vec<_>, Vec<_>) = self.delayed.drain(..).partition(|(t, _)| *t <= now);
        self.delayed = later;
        for (_, p) in due {
            wire.extend(p);
        }
    }

    /// An outage: nothing in flight arrives.
    pub fn cut(&mut self) {
        self.delayed.clear();
        self.swapped = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_faults_passes_every_packet_through_in_order() {
        let mut f = FaultInjector::new(FaultRates::default(), Rng::new(1));
        let mut wire = Vec::new();
        for i in 0..100u8 {
            f.send(u64::from(i), vec![i, i], &mut wire);
        }
        let expected: Vec<u8> = (0..100u8).flat_map(|i| [i, i]).collect();
        assert_eq!(wire, expected);
        assert_eq!(f.injected, [0; 6]);
    }

    #[test]
    fn every_kind_of_fault_happens_at_its_rate() {
        let rates = FaultRates {
            drop: 0.1,
            corrupt: 0.1,
            duplicate: 0.1,
            reorder: 0.1,
            delay: 0.1,
            garbage: 0.1,
        };
        let mut f = FaultInjector::new(rates, Rng::new(2));
        let mut wire = Vec::new();
        for i in 0..10_000u64 {
            f.send(i, vec![0; 8], &mut wire);
            f.release(i, &mut wire);
        }
        for (k, &n) in f.injected.iter().enumerate() {
            // Each die is thrown on the packets the earlier ones let through.
            assert!((300..1100).contains(&n), "fault {k}: {n} of 10000");
        }
        f.send(0, Vec::new(), &mut wire); // an empty packet cannot be corrupted, nor panic
    }
}
