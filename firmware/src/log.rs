//! The poll log, on the second UART (QEMU writes it to a file): what `policy-tools hil`
//! needs to replay this controller on the host exactly, and the cost of each step.
//!
//! Records, little-endian, a tag byte first:
//! - `B` `ms u32`: the first control round.
//! - `R` `ms u32, consumed u32`: the round at `ms` consumed that many link bytes (rounds that
//!   consumed none are not logged; there is one round per millisecond).
//! - `S` `frame u32, ns u64, stack u32`: a step was taken, the poll took `ns` (SysTick
//!   time; one instruction per ns under `-icount shift=0`), the stack's high-water mark.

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

pub fn round(ms: u32, consumed: u32) {
    LOG.write_all(b"R");
    LOG.write_all(&ms.to_le_bytes());
    LOG.write_all(&consumed.to_le_bytes());
}

pub fn step(frame: u32, ns: u64, stack: u32) {
    LOG.write_all(b"S");
    LOG.write_all(&frame.to_le_bytes());
    LOG.write_all(&ns.to_le_bytes());
    LOG.write_all(&stack.to_le_bytes());
}
