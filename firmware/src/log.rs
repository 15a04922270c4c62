//! The poll log, on the second UART (QEMU writes it to a file): what `policy-tools hil`
//! needs to replay this controller on the host exactly, and the cost of each step.
//!
//! Records, little-endian, a tag byte first:
//! - `B` `ms u32`: the first control round.
//! - `P` `ms u32, consumed u32, polls u32`: the round at `ms` made progress in `polls` polls
//!   (each consumed bytes, stepped, or spent the workspace; the round's last poll, which did
//!   none of these, is not counted) and consumed `consumed` link bytes in all. Rounds without
//!   progress are not logged; there is one round per millisecond.
//! - `S` `ms u32, frame u32, ns u64, stack u32, n u8, logits [f32; n]`: the round at `ms`
//!   stepped `frame`; that poll took `ns` (SysTick time: one emulated instruction per ns under
//!   QEMU's `-icount shift=0`); the stack's high-water mark so far; the step's logits.
//! - `C` `ms u32, v f32, w f32, faults u16`: the supervised wheel command and the supervisor's
//!   fault bits at the end of the round at `ms`, whenever they differ (bitwise) from the
//!   last `C` (the first round always logs one).
//!
//! - `J` `ms u32`: the step begun at an earlier round (the first poll where a decision was due
//!   and no step was out) was handed back at the start of the round at `ms`, applied or not
//!   (`Controller::finish`; an `S` follows in the same round when it applied). The replay
//!   runs that step and finishes it at the same round.
//! - `L` `ms u32, now u32`: the round at `ms` started late, at SysTick millisecond `now` (a
//!   round before it overran its millisecond). Not replayed: a check that the supervisor kept
//!   its period.
//!
//! Within a round the records come in the order `L`, `J`, `S`, `P`, `C`.

use crate::board;
use crate::uart::Uart;

// SAFETY: `board::LOG_UART` is UART1 of this board (board.rs).
const LOG: Uart = unsafe { Uart::at(board::LOG_UART) };

pub fn enable() {
    LOG.enable(board::CORE_HZ, false);
}

pub fn boot(ms: u32) {
    LOG.write_all(b"B");
    LOG.write_all(&ms.to_le_bytes());
}

pub fn round(ms: u32, consumed: u32, polls: u32) {
    LOG.write_all(b"P");
    LOG.write_all(&ms.to_le_bytes());
    LOG.write_all(&consumed.to_le_bytes());
    LOG.write_all(&polls.to_le_bytes());
}

pub fn supervised(ms: u32, v: f32, w: f32, faults: u16) {
    LOG.write_all(b"C");
    LOG.write_all(&ms.to_le_bytes());
    LOG.write_all(&v.to_le_bytes());
    LOG.write_all(&w.to_le_bytes());
    LOG.write_all(&faults.to_le_bytes());
}

pub fn step(ms: u32, frame: u32, ns: u64, stack: u32, logits: &[f32]) {
    LOG.write_all(b"S");
    LOG.write_all(&ms.to_le_bytes());
    LOG.write_all(&frame.to_le_bytes());
    LOG.write_all(&ns.to_le_bytes());
    LOG.write_all(&stack.to_le_bytes());
    let logits = &logits[..logits.len().min(usize::from(u8::MAX))];
    LOG.write_all(&[logits.len() as u8]);
    for v in logits {
        LOG.write_all(&v.to_le_bytes());
    }
}

pub fn handed_back(ms: u32) {
    LOG.write_all(b"J");
    LOG.write_all(&ms.to_le_bytes());
}

pub fn late(ms: u32, now: u32) {
    LOG.write_all(b"L");
    LOG.write_all(&ms.to_le_bytes());
    LOG.write_all(&now.to_le_bytes());
}
