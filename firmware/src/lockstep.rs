//! The lockstep transport: the link's bytes through ARM semihosting file I/O on two FIFOs in
//! QEMU's working directory instead of UART0, so that a QEMU run is a function of what the
//! host sends and not of how fast the host runs QEMU (`policy-tools hil`, which starts QEMU
//! with `-icount shift=0,sleep=off`: emulated time is then executed instructions, and an idle
//! core skips straight to its next timer).
//!
//! At the round the host last asked for, the firmware writes an `R` record (the round's
//! millisecond and how many bytes it can take) to `navpolicy-up.fifo` and blocks in SYS_READ
//! on `navpolicy-down.fifo` for the host's answer: the bytes that arrive in each of the next
//! rounds. A blocking semihosting call stalls the core inside one instruction, so no emulated
//! time passes while the host thinks or is descheduled. Uplinks go up as `U` records when
//! they are sent.
//!
//! Up, firmware to host (little-endian):
//! - `U` `len u16`, then `len` bytes: uplink bytes, framed as on the UART.
//! - `R` `ms u32`, `room u32`: round `ms` starts and the firmware can hold `room` more bytes;
//!   it now waits for one answer.
//!
//! Down, host to firmware, one answer per `R`: `rounds u16` (1 to [`MAX_ROUNDS`]), then
//! `rounds` times `count u16`, the bytes that arrive in rounds `ms`, `ms + 1`, ..., then those
//! bytes (at most `room` in all). The next `R` comes at round `ms + rounds`, or at the first
//! round after it that runs. A malformed answer, or a FIFO that closes, ends the run (exit 1).

use core::fmt;

use cortex_m_semihosting::syscall;
use firmware_bridge::wire::MAX_FRAME;

use crate::transport::Transport;

const UP: &[u8] = b"navpolicy-up.fifo\0";
const DOWN: &[u8] = b"navpolicy-down.fifo\0";
/// SYS_OPEN modes (ISO C `fopen` strings by index).
const MODE_RB: usize = 1;
const MODE_WB: usize = 5;

/// Rounds one answer may cover.
pub const MAX_ROUNDS: usize = 64;
/// Bytes held, arrived or still to arrive: what the UART path holds (its buffer and its
/// interrupt's 4 KiB queue).
const CAPACITY: usize = 2 * MAX_FRAME + 4096;

#[derive(Clone, Copy, Debug)]
pub enum LockstepError {
    /// SYS_OPEN refused a FIFO (not in QEMU's working directory?).
    Open(&'static str),
    /// The host closed the down FIFO mid-answer.
    Closed,
    /// The up FIFO took fewer bytes than written (the host is gone).
    Write,
    /// An answer's round count is 0 or over [`MAX_ROUNDS`].
    Rounds(usize),
    /// An answer brings more bytes than the `room` the firmware asked with.
    Overfull { bytes: usize, room: usize },
}

impl fmt::Display for LockstepError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LockstepError::Open(name) => write!(f, "cannot open {name}"),
            LockstepError::Closed => write!(f, "the host closed navpolicy-down.fifo"),
            LockstepError::Write => write!(f, "the host stopped reading navpolicy-up.fifo"),
            LockstepError::Rounds(n) => {
                write!(f, "an answer for {n} rounds (1 to {MAX_ROUNDS})")
            }
            LockstepError::Overfull { bytes, room } => {
                write!(f, "an answer of {bytes} bytes with room for {room}")
            }
        }
    }
}

fn open(name: &'static [u8], mode: usize) -> Result<usize, LockstepError> {
    // SAFETY: SYS_OPEN reads `name.len() - 1` bytes of a NUL-terminated 'static string and
    // writes no memory.
    let handle = unsafe { syscall!(OPEN, name.as_ptr(), mode, name.len() - 1) };
    if handle == usize::MAX {
        let shown = core::str::from_utf8(&name[..name.len() - 1]).unwrap_or("a FIFO");
        return Err(LockstepError::Open(shown));
    }
    Ok(handle)
}

fn write_all(handle: usize, bytes: &[u8]) -> Result<(), LockstepError> {
    // SAFETY: SYS_WRITE reads `bytes.len()` bytes from a live slice and writes no memory.
    let unwritten = unsafe { syscall!(WRITE, handle, bytes.as_ptr(), bytes.len()) };
    if unwritten == 0 {
        Ok(())
    } else {
        Err(LockstepError::Write)
    }
}

/// Reads exactly `buf.len()` bytes; a FIFO returns what is there, so this loops.
fn read_exact(handle: usize, buf: &mut [u8]) -> Result<(), LockstepError> {
    let mut done = 0;
    while done < buf.len() {
        let rest = &mut buf[done..];
        // SAFETY: SYS_READ writes at most `rest.len()` bytes into `rest`, exclusively borrowed
        // for the call, and returns how many it did not write.
        let unread = unsafe { syscall!(READ, handle, rest.as_mut_ptr(), rest.len()) };
        let got = rest.len().saturating_sub(unread);
        if got == 0 {
            return Err(LockstepError::Closed);
        }
        done += got;
    }
    Ok(())
}

pub struct LockstepLink {
    up: usize,
    down: usize,
    /// The first `arrived` bytes have arrived; the rest of the first `len` arrive in later
    /// rounds of the last answer.
    buf: [u8; CAPACITY],
    len: usize,
    arrived: usize,
    /// The last answer: `due[i]` bytes arrive in round `from + i`, for `i < rounds`.
    due: [u16; MAX_ROUNDS],
    from: u32,
    rounds: u32,
    /// The first round of the answer whose bytes have not arrived yet.
    next_due: u32,
}

/// The FIFOs' semihosting handles, up then down.
pub struct Fifos(usize, usize);

/// Opens both FIFOs (each open waits for the host to open the other end).
pub fn open_fifos() -> Result<Fifos, LockstepError> {
    Ok(Fifos(open(UP, MODE_WB)?, open(DOWN, MODE_RB)?))
}

impl LockstepLink {
    /// The link over opened FIFOs (built in place: it is ~20 KB, the caller's stack frame).
    pub fn new(fifos: Fifos) -> Self {
        LockstepLink {
            up: fifos.0,
            down: fifos.1,
            buf: [0; CAPACITY],
            len: 0,
            arrived: 0,
            due: [0; MAX_ROUNDS],
            from: 0,
            rounds: 0,
            next_due: 0,
        }
    }

    fn exchange(&mut self, ms: u32) -> Result<(), LockstepError> {
        // Every byte of the last answer has arrived by now.
        self.arrived = self.len;
        let room = CAPACITY - self.len;
        let mut request = [0u8; 9];
        request[0] = b'R';
        request[1..5].copy_from_slice(&ms.to_le_bytes());
        request[5..9].copy_from_slice(&(room as u32).to_le_bytes());
        write_all(self.up, &request)?;
        let mut head = [0u8; 2];
        read_exact(self.down, &mut head)?;
        let rounds = usize::from(u16::from_le_bytes(head));
        if rounds == 0 || rounds > MAX_ROUNDS {
            return Err(LockstepError::Rounds(rounds));
        }
        let mut counts = [0u8; 2 * MAX_ROUNDS];
        read_exact(self.down, &mut counts[..2 * rounds])?;
        let mut bytes = 0;
        for (due, c) in self
            .due
            .iter_mut()
            .zip(counts[..2 * rounds].chunks_exact(2))
        {
            *due = u16::from_le_bytes([c[0], c[1]]);
            bytes += usize::from(*due);
        }
        if bytes > room {
            return Err(LockstepError::Overfull { bytes, room });
        }
        read_exact(self.down, &mut self.buf[self.len..self.len + bytes])?;
        self.len += bytes;
        self.from = ms;
        self.rounds = rounds as u32;
        self.next_due = ms;
        Ok(())
    }
}

impl Transport for LockstepLink {
    fn fill(&mut self, ms: u32) {
        if ms >= self.from.saturating_add(self.rounds) {
            if let Err(e) = self.exchange(ms) {
                crate::halt::fail_with("lockstep link", e);
            }
        }
        let end = self.from + self.rounds;
        while self.next_due <= ms && self.next_due < end {
            self.arrived += usize::from(self.due[(self.next_due - self.from) as usize]);
            self.next_due += 1;
        }
    }

    fn pending(&self) -> &[u8] {
        &self.buf[..self.arrived]
    }

    fn consume(&mut self, n: usize) {
        let n = n.min(self.arrived);
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
        self.arrived -= n;
    }

    fn write(&mut self, bytes: &[u8]) {
        for part in bytes.chunks(usize::from(u16::MAX)) {
            let mut head = [b'U', 0, 0];
            head[1..].copy_from_slice(&(part.len() as u16).to_le_bytes());
            if let Err(e) = write_all(self.up, &head).and_then(|()| write_all(self.up, part)) {
                crate::halt::fail_with("lockstep link", e);
            }
        }
    }
}
