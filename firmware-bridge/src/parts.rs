//! Which [`BottleneckPart`]s make an observation (schema 6). Unlike feature chunks, a
//! bottleneck is values, not a stream through the projector: its parts can be held in any
//! order, and the missing ones rebuilt from the parity parts ([`crate::fec`]) once any
//! `data_parts` of them are in. One observation is assembled at a time, in one buffer of
//! [`PARTS_CAPACITY`] bytes:
//!
//! - A part of the observation being assembled is stored (a duplicate changes nothing); the
//!   `data_parts`-th distinct one completes it, rebuilding what was lost.
//! - A part of a newer observation abandons an unfinished one ([`DropReason::TooFewParts`]:
//!   more lost than its parity restores) and opens the new one.
//! - A part of an older observation, or of one already completed or dropped, is ignored: an
//!   observation completes at most once, so it can never be stepped twice or in halves.
//! - A part whose shape (part counts, length) differs from the observation's drops it
//!   ([`DropReason::Inconsistent`]).

use crate::decision::newer;
use crate::fec;
use crate::wire::{BottleneckPart, DropReason, PARTS_CAPACITY};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Group {
    frame: u32,
    data_parts: u8,
    parity_parts: u8,
    len: u16,
    /// Bit `r`: part `r` is in the buffer.
    present: u16,
    /// Completed or dropped: its remaining parts are ignored.
    finished: bool,
}

impl Group {
    fn part_len(&self) -> usize {
        BottleneckPart::part_len(usize::from(self.len), usize::from(self.data_parts))
    }

    fn same_shape(&self, p: &BottleneckPart<'_>) -> bool {
        (self.data_parts, self.parity_parts, self.len) == (p.data_parts, p.parity_parts, p.len)
    }
}

/// What one part did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PartOutcome {
    /// An observation given up: an unfinished older one (`TooFewParts`) or this one
    /// (`Inconsistent`).
    pub dropped: Option<(u32, DropReason)>,
    /// The observation this part completed: its bytes are [`Parts::bytes`] until the next
    /// part; `recovered` data parts were rebuilt from parity.
    pub completed: Option<Completed>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Completed {
    pub frame: u32,
    pub len: usize,
    pub recovered: usize,
}

/// The parts of the observation being assembled.
pub struct Parts {
    buf: [u8; PARTS_CAPACITY],
    group: Option<Group>,
}

impl Default for Parts {
    fn default() -> Self {
        Self::new()
    }
}

impl Parts {
    pub const fn new() -> Self {
        Parts {
            buf: [0; PARTS_CAPACITY],
            group: None,
        }
    }

    /// Forgets everything: a new session numbers its observations afresh.
    pub fn reset(&mut self) {
        self.group = None;
    }

    /// The observation being assembled (not yet completed or dropped).
    pub fn in_progress(&self) -> Option<u32> {
        self.group.filter(|g| !g.finished).map(|g| g.frame)
    }

    /// The completed observation's bytes (the first `len` of its data parts).
    pub fn bytes(&self, len: usize) -> &[u8] {
        self.buf.get(..len).unwrap_or(&[])
    }

    /// Takes one part (already validated by `Downlink::parse`).
    pub fn on_part(&mut self, p: &BottleneckPart<'_>) -> PartOutcome {
        let mut out = PartOutcome::default();
        match self.group {
            Some(g) if g.frame == p.frame => {
                if g.finished {
                    return out;
                }
                if !g.same_shape(p) {
                    out.dropped = Some((g.frame, DropReason::Inconsistent));
                    self.group = Some(Group {
                        finished: true,
                        ..g
                    });
                    return out;
                }
            }
            Some(g) if !newer(p.frame, g.frame) => return out,
            Some(g) => {
                if !g.finished {
                    out.dropped = Some((g.frame, DropReason::TooFewParts));
                }
                self.open(p);
            }
            None => self.open(p),
        }
        out.completed = self.store(p);
        out
    }

    fn open(&mut self, p: &BottleneckPart<'_>) {
        self.group = Some(Group {
            frame: p.frame,
            data_parts: p.data_parts,
            parity_parts: p.parity_parts,
            len: p.len,
            present: 0,
            finished: false,
        });
    }

    /// Stores `p` in its slot; completes the observation at its `data_parts`-th part.
    fn store(&mut self, p: &BottleneckPart<'_>) -> Option<Completed> {
        let mut g = self.group?;
        let (index, len) = (usize::from(p.index), g.part_len());
        let bit = 1u16.checked_shl(u32::from(p.index)).unwrap_or(0);
        if bit == 0 || g.present & bit != 0 {
            return None;
        }
        let slot = self.buf.get_mut(index * len..(index + 1) * len)?;
        if slot.len() != p.data.len() {
            return None;
        }
        slot.copy_from_slice(p.data);
        g.present |= bit;
        let (k, m) = (usize::from(g.data_parts), usize::from(g.parity_parts));
        let done = g.present.count_ones() as usize >= k;
        g.finished = done;
        self.group = Some(g);
        if !done {
            return None;
        }
        let recovered = fec::recover(k, m, len, &mut self.buf, g.present).ok()?;
        Some(Completed {
            frame: g.frame,
            len: usize::from(g.len),
            recovered,
        })
    }
}

#[cfg(test)]
mod tests {
    use std::vec::Vec;

    use super::*;

    /// The parts of `data` as a host cuts and codes them.
    fn cut(frame: u32, data: &[u8], k: u8, m: u8) -> Vec<(u8, Vec<u8>)> {
        let len = BottleneckPart::part_len(data.len(), usize::from(k));
        let n = usize::from(k + m);
        let mut buf = std::vec![0u8; n * len];
        buf[..data.len()].copy_from_slice(data);
        fec::encode(usize::from(k), usize::from(m), len, &mut buf).unwrap();
        let _ = frame;
        (0..n)
            .map(|r| (r as u8, buf[r * len..(r + 1) * len].to_vec()))
            .collect()
    }

    fn part<'a>(
        frame: u32,
        index: u8,
        k: u8,
        m: u8,
        len: usize,
        d: &'a [u8],
    ) -> BottleneckPart<'a> {
        BottleneckPart {
            frame,
            index,
            data_parts: k,
            parity_parts: m,
            len: len as u16,
            data: d,
        }
    }

    #[test]
    fn parity_stands_in_for_lost_parts_in_any_order() {
        let data: Vec<u8> = (0..8352u32).map(|v| (v * 7 + 3) as u8).collect();
        let parts = cut(5, &data, 4, 2);
        let mut p = Parts::new();
        // Parity first, data part 1 and 3 lost.
        let mut last = PartOutcome::default();
        for &r in &[5u8, 0, 4, 2] {
            let (_, d) = &parts[usize::from(r)];
            last = p.on_part(&part(5, r, 4, 2, data.len(), d));
        }
        let done = last.completed.expect("four of six parts complete it");
        assert_eq!((done.frame, done.len, done.recovered), (5, 8352, 2));
        assert_eq!(p.bytes(done.len), &data[..]);
        // The rest of its parts change nothing.
        let (_, d) = &parts[1];
        assert_eq!(
            p.on_part(&part(5, 1, 4, 2, data.len(), d)),
            PartOutcome::default()
        );
    }

    #[test]
    fn a_newer_observation_drops_an_unfinished_one_and_older_parts_are_ignored() {
        let data = [1u8; 64];
        let parts = cut(0, &data, 2, 1);
        let mut p = Parts::new();
        let at = |f, r: u8| part(f, r, 2, 1, 64, &parts[usize::from(r)].1);
        assert_eq!(p.on_part(&at(9, 0)), PartOutcome::default());
        let out = p.on_part(&at(10, 2));
        assert_eq!(out.dropped, Some((9, DropReason::TooFewParts)));
        assert_eq!(p.in_progress(), Some(10));
        // Part 1 of 9 comes late: ignored.
        assert_eq!(p.on_part(&at(9, 1)), PartOutcome::default());
        // A changed shape drops the observation; its later parts are ignored.
        let other = part(10, 1, 2, 0, 64, &parts[1].1);
        assert_eq!(
            p.on_part(&other).dropped,
            Some((10, DropReason::Inconsistent))
        );
        assert_eq!(p.on_part(&at(10, 1)), PartOutcome::default());
        assert_eq!(p.in_progress(), None);
    }
}
