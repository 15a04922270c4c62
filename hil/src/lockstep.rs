//! The host end of the lockstep link (the format is in firmware/src/lockstep.rs): the firmware
//! asks at a round, the host answers with the bytes its serial-line model delivers in each of
//! the next [`ROUNDS_PER_ANSWER`] rounds, and no emulated time passes in between. With QEMU
//! under `-icount shift=0,sleep=off` the session is then a function of the trace alone: the
//! host runs in the firmware's time, however fast or slow the host machine is.
//!
//! The link model: a serial line at [`BAUD`] (10 bits a byte; the line is idle, not banking
//! time, when the host has nothing queued); bytes the host queues at a round arrive from the
//! next round on, in order; the firmware's buffer is never overrun (the `room` it asks with
//! holds bytes back, as QEMU holds back a UART's). The host acts once per answer, so it sees an
//! uplink at most [`ROUNDS_PER_ANSWER`] ms after the firmware sent it: a host loop at 100 Hz.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::error::HilError;
use crate::qemu::Qemu;

pub const UP_FIFO: &str = "navpolicy-up.fifo";
pub const DOWN_FIFO: &str = "navpolicy-down.fifo";
/// The line's rate, a common UART rate of USB serial adapters and MCUs alike.
pub const BAUD: u64 = 921_600;
/// Rounds (ms) one answer covers: how often the host acts.
pub const ROUNDS_PER_ANSWER: u16 = 10;

/// What the firmware wrote to the up FIFO.
enum Record {
    Uplink(Vec<u8>),
    Round { ms: u32, room: u32 },
}

/// Makes the two FIFOs in `dir` (QEMU's working directory).
pub fn make_fifos(dir: &Path) -> Result<(), HilError> {
    for name in [UP_FIFO, DOWN_FIFO] {
        let path = dir.join(name);
        nix::unistd::mkfifo(&path, nix::sys::stat::Mode::S_IRWXU).map_err(|e| HilError::Fifo {
            path,
            source: e.into(),
        })?;
    }
    Ok(())
}

/// Opens a FIFO for reading and writing: that never waits for the other end (Linux, fifo(7)),
/// and holding both ends means a read never sees end-of-file while QEMU opens its end.
fn open_fifo(path: PathBuf) -> Result<File, HilError> {
    OpenOptions::new()
        .read(true)
        .write(true)
        .open(&path)
        .map_err(|source| HilError::Fifo { path, source })
}

/// Reads the up FIFO's records until the host's own stop byte or an error.
fn read_records(mut up: File, tx: mpsc::Sender<Result<Record, HilError>>) {
    let mut read = |n: usize| -> Result<Vec<u8>, HilError> {
        let mut b = vec![0u8; n];
        up.read_exact(&mut b).map_err(HilError::LockstepRead)?;
        Ok(b)
    };
    loop {
        let record = read(1).and_then(|tag| match tag[0] {
            b'U' => {
                let len = read(2)?;
                read(usize::from(u16::from_le_bytes([len[0], len[1]]))).map(Record::Uplink)
            }
            b'R' => {
                let b = read(8)?;
                let word = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
                Ok(Record::Round {
                    ms: word(0),
                    room: word(4),
                })
            }
            STOP => Err(HilError::LockstepStopped),
            tag => Err(HilError::LockstepRecord { tag }),
        });
        let stop = record.is_err();
        if tx.send(record).is_err() || stop {
            return;
        }
    }
}

/// The host's own byte into the up FIFO that ends its reader thread.
const STOP: u8 = b'X';

/// A serial line at [`BAUD`] from the host to the firmware.
#[derive(Default)]
pub(crate) struct Line {
    queue: VecDeque<u8>,
    /// The bytes at the end of `queue` queued at the round being answered: they arrive from
    /// the next round on.
    fresh: usize,
    /// The line's time is accounted up to the end of this millisecond.
    until_ms: Option<u32>,
}

/// Bytes the line carries in milliseconds `0..ms`.
fn line_capacity(ms: u32) -> u64 {
    u64::from(ms) * BAUD / 10_000
}

impl Line {
    pub(crate) fn send(&mut self, bytes: &[u8]) {
        self.queue.extend(bytes);
        self.fresh += bytes.len();
    }

    /// The bytes arriving in each of the rounds `from..from + rounds`, at most `room` in all.
    pub(crate) fn answer(&mut self, from: u32, rounds: u16, room: u32) -> (Vec<u16>, Vec<u8>) {
        let mut room = room as usize;
        let mut counts = Vec::with_capacity(usize::from(rounds));
        let mut bytes = Vec::new();
        for r in 0..u32::from(rounds) {
            let ms = from + r;
            // Round `ms` gets what the line carried since the last round accounted for (the
            // firmware may skip rounds between answers): the millisecond before it, or more.
            let since = self.until_ms.unwrap_or(ms.saturating_sub(1)).min(ms);
            let credit = line_capacity(ms) - line_capacity(since);
            self.until_ms = Some(ms);
            let ready = if r == 0 {
                self.queue.len() - self.fresh
            } else {
                self.queue.len()
            };
            let n = (credit as usize)
                .min(ready)
                .min(room)
                .min(usize::from(u16::MAX));
            bytes.extend(self.queue.drain(..n));
            room -= n;
            counts.push(n as u16);
            if r == 0 {
                self.fresh = 0;
            }
        }
        (counts, bytes)
    }
}

/// The host's ends of the two FIFOs and the line between them.
pub struct Lockstep {
    records: mpsc::Receiver<Result<Record, HilError>>,
    up: File,
    down: File,
    line: Line,
    /// The round the firmware waits at, and its room, until answered.
    waiting: Option<(u32, u32)>,
}

impl Drop for Lockstep {
    fn drop(&mut self) {
        // Ends the reader thread, which holds the other handle of the up FIFO.
        let _ = self.up.write_all(&[STOP]);
    }
}

impl Lockstep {
    /// Opens the FIFOs `make_fifos` made in `dir` (before QEMU starts, so its opens return).
    pub fn open(dir: &Path) -> Result<Self, HilError> {
        let up = open_fifo(dir.join(UP_FIFO))?;
        let down = open_fifo(dir.join(DOWN_FIFO))?;
        let reader = up.try_clone().map_err(HilError::LockstepRead)?;
        let (tx, records) = mpsc::channel();
        std::thread::spawn(move || read_records(reader, tx));
        Ok(Lockstep {
            records,
            up,
            down,
            line: Line::default(),
            waiting: None,
        })
    }

    /// Queues bytes on the line, from the round being answered.
    pub fn send(&mut self, bytes: &[u8]) {
        self.line.send(bytes);
    }

    /// Answers the round the firmware waits at with the bytes of the next `rounds` rounds (1 to
    /// the firmware's 64: `hil` answers [`ROUNDS_PER_ANSWER`], `drive` up to its plant's next
    /// tick), then waits (at most `timeout` of the host's time) for its next one: that round's
    /// millisecond and the uplink bytes sent before it.
    pub fn next_round_after(
        &mut self,
        qemu: &mut Qemu,
        timeout: Duration,
        rounds: u16,
    ) -> Result<(u32, Vec<u8>), HilError> {
        if let Some((ms, room)) = self.waiting.take() {
            let (counts, bytes) = self.line.answer(ms, rounds.clamp(1, 64), room);
            let mut answer = Vec::with_capacity(2 + 2 * counts.len() + bytes.len());
            answer.extend((counts.len() as u16).to_le_bytes());
            answer.extend(counts.iter().flat_map(|c| c.to_le_bytes()));
            answer.extend(bytes);
            self.down
                .write_all(&answer)
                .map_err(HilError::LockstepWrite)?;
        }
        let mut uplinks = Vec::new();
        let deadline = Instant::now() + timeout;
        loop {
            match self.records.recv_timeout(Duration::from_millis(10)) {
                Ok(Ok(Record::Uplink(b))) => uplinks.extend(b),
                Ok(Ok(Record::Round { ms, room })) => {
                    self.waiting = Some((ms, room));
                    return Ok((ms, uplinks));
                }
                Ok(Err(e)) => return Err(e),
                Err(mpsc::RecvTimeoutError::Disconnected) => return Err(HilError::LockstepStopped),
                Err(mpsc::RecvTimeoutError::Timeout) => {}
            }
            if let Some(status) = qemu.exited() {
                return Err(HilError::FirmwareExited {
                    status,
                    console: qemu.console(),
                });
            }
            if Instant::now() > deadline {
                return Err(HilError::LockstepSilent {
                    seconds: timeout.as_secs(),
                    console: qemu.console(),
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_carries_its_rate_and_what_was_queued_arrives_from_the_next_round() {
        let mut line = Line::default();
        line.send(&[7u8; 5000]);
        let (counts, bytes) = line.answer(100, 10, u32::MAX);
        // Nothing in the round it was queued at; then 92 or 93 bytes a millisecond (92.16).
        assert_eq!(counts[0], 0);
        assert!(
            counts[1..].iter().all(|&c| c == 92 || c == 93),
            "{counts:?}"
        );
        let carried: usize = counts.iter().map(|&c| usize::from(c)).sum();
        assert_eq!(carried as u64, line_capacity(109) - line_capacity(100));
        assert_eq!(bytes.len(), carried);
        // The rest follows, in order, without a gap in the line's time.
        let (more, _) = line.answer(110, 10, u32::MAX);
        let total: u64 = more.iter().map(|&c| u64::from(c)).sum();
        assert_eq!(total, line_capacity(119) - line_capacity(109));
    }

    #[test]
    fn an_idle_line_banks_no_time_and_the_room_holds_bytes_back() {
        let mut line = Line::default();
        let (idle, _) = line.answer(0, 10, u32::MAX);
        assert!(idle.iter().all(|&c| c == 0));
        line.send(&[1u8; 500]);
        let (counts, bytes) = line.answer(10, 10, 100);
        assert_eq!(bytes.len(), 100);
        assert_eq!(counts.iter().map(|&c| usize::from(c)).sum::<usize>(), 100);
        // Held back, not lost: the next answer carries on where the room stopped it.
        let (_, rest) = line.answer(20, 10, u32::MAX);
        assert!(!rest.is_empty());
        assert_eq!(100 + rest.len() + line.queue.len(), 500);
    }

    #[test]
    fn rounds_the_firmware_skipped_count_as_line_time() {
        // The firmware's refusal loop asks every 100 ms: the line ran in between.
        let mut line = Line::default();
        let _ = line.answer(0, 10, u32::MAX);
        line.send(&[3u8; 20_000]);
        let _ = line.answer(10, 10, u32::MAX);
        let (counts, _) = line.answer(100, 10, u32::MAX);
        assert_eq!(u64::from(counts[0]), line_capacity(100) - line_capacity(19));
    }
}
