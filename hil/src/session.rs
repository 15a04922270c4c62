//! The host end of one session with the firmware under QEMU: the wire (a byte pipe, QEMU's
//! UART on a TCP socket or its pty, with a reader thread; or the lockstep FIFOs), what the host sent (kept byte for byte for the
//! replay), and what came back.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use firmware_bridge::host::{LinkHost, UplinkReader};
use firmware_bridge::wire::{
    Command, Downlink, FaultCode, FeatureChunk, LidarSummary, Status, UpdateReport, Uplink,
    LIDAR_NO_RETURN, LIDAR_SECTORS,
};

use host_transport::{Transport as Pipe, TransportError};

use crate::error::HilError;
use crate::lockstep::Lockstep;
use crate::qemu::{HostEnd, Qemu, QemuConfig};
use crate::run_error::RunError;

/// Feature chunks between two keepalives (odometry, lidar, heartbeat).
pub(crate) const KEEPALIVE_EVERY_CHUNKS: usize = 2;

/// What the firmware said on the link.
#[derive(Default)]
pub(crate) struct Uplinks {
    pub(crate) commands: Vec<Command>,
    pub(crate) statuses: Vec<Status>,
    pub(crate) faults: Vec<FaultCode>,
    /// Model-update reports (wire schema 8), in order.
    pub(crate) updates: Vec<UpdateReport>,
    pub(crate) undecodable: usize,
}

/// What the reader thread hands over: an uplink, a packet that did not decode, or the end of
/// the pipe (the device gone, the far end closed) with why.
pub(crate) enum Read {
    Packet(Uplink),
    Undecodable,
    Ended(TransportError),
}

/// Reads the link's pipe in a thread until it fails or `stop` is set (the host unplugging).
pub(crate) fn reader(mut link: Box<dyn Pipe>, tx: mpsc::Sender<Read>, stop: Arc<AtomicBool>) {
    let mut uplink = UplinkReader::new();
    let mut buf = [0u8; 4096];
    while !stop.load(Ordering::Relaxed) {
        // Short reads: the stop flag is seen within this long.
        let n = match link.read_timeout(&mut buf, Duration::from_millis(50)) {
            Ok(n) => n,
            Err(e) => {
                let _ = tx.send(Read::Ended(e));
                return;
            }
        };
        for packet in uplink.read(&buf[..n]) {
            let msg = match packet {
                Ok((_, m)) => Read::Packet(m),
                Err(_) => Read::Undecodable,
            };
            if tx.send(msg).is_err() {
                return;
            }
        }
    }
}

/// The host's end of the firmware's link, and the clock the host acts on.
pub(crate) enum Wire {
    /// A byte pipe (QEMU's UART on a socket or its pty): host time since the session
    /// started; uplinks from a reader thread. `link` is gone once the host unplugged.
    Stream {
        link: Option<Box<dyn Pipe>>,
        rx: mpsc::Receiver<Read>,
        stop: Arc<AtomicBool>,
        started: Instant,
    },
    /// The firmware's time: the host acts at the rounds it asks at.
    Lockstep {
        end: Lockstep,
        uplink: UplinkReader,
        /// The round the firmware waits at.
        ms: u32,
    },
}

/// The host end of one session: sends, and keeps every byte it sent for the replay.
pub(crate) struct Session {
    pub(crate) qemu: Qemu,
    pub(crate) wire: Wire,
    pub(crate) host: LinkHost,
    pub(crate) sent: Vec<u8>,
    pub(crate) uplinks: Uplinks,
    /// How long the host waits for the firmware's next round (lockstep) before giving up.
    pub(crate) stall_timeout: Duration,
    /// From when on the lidar sees an obstacle in the stop zone (`--stop-zone-frame`).
    pub(crate) obstacle: bool,
    /// Rounds the next lockstep answer covers (the host's next look, in the firmware's ms).
    pub(crate) rounds: u16,
}

impl Session {
    /// Starts QEMU (and, over the UART, the thread that reads its uplink).
    pub(crate) fn start(cfg: &QemuConfig<'_>, stall_timeout: Duration) -> Result<Self, RunError> {
        let (qemu, end) = Qemu::start(cfg)?;
        let wire = match end {
            HostEnd::Stream(link) => {
                let (tx, rx) = mpsc::channel();
                let reading = link.try_clone().map_err(HilError::Transport)?;
                let stop = Arc::new(AtomicBool::new(false));
                let stopping = Arc::clone(&stop);
                std::thread::spawn(move || reader(reading, tx, stopping));
                Wire::Stream {
                    link: Some(link),
                    rx,
                    stop,
                    started: Instant::now(),
                }
            }
            HostEnd::Lockstep(end) => Wire::Lockstep {
                end,
                uplink: UplinkReader::new(),
                ms: 0,
            },
        };
        Ok(Session {
            qemu,
            wire,
            host: LinkHost::new(),
            sent: Vec::new(),
            uplinks: Uplinks::default(),
            stall_timeout,
            obstacle: false,
            rounds: crate::lockstep::ROUNDS_PER_ANSWER,
        })
    }

    pub(crate) fn send(&mut self, bytes: &[u8]) -> Result<(), RunError> {
        self.sent.extend_from_slice(bytes);
        let written = match &mut self.wire {
            Wire::Stream {
                link: Some(link), ..
            } => link.write_all(bytes),
            // Unplugged: the bytes go nowhere, as they would into a pulled cable.
            Wire::Stream { link: None, .. } => Ok(()),
            Wire::Lockstep { end, .. } => {
                end.send(bytes);
                Ok(())
            }
        };
        written.map_err(|error| self.lost(error))
    }

    /// The pipe failed: why, and whether QEMU has gone too (a pty goes with its emulator;
    /// its exit status follows its closed files by a moment).
    fn lost(&mut self, error: TransportError) -> RunError {
        HilError::LinkLost {
            error,
            exited: self.qemu.wait_exit(Duration::from_millis(300)),
            console: self.qemu.console(),
        }
        .into()
    }

    /// The host's time in ms: the firmware's round in lockstep, since the start otherwise.
    pub(crate) fn ms(&self) -> u32 {
        match &self.wire {
            Wire::Stream { started, .. } => started.elapsed().as_millis() as u32,
            Wire::Lockstep { ms, .. } => *ms,
        }
    }

    /// Waits for the next moment the host acts: over the UART, an uplink or 20 ms; in
    /// lockstep, the firmware's next round (after answering the one it waits at). Returns the
    /// uplinks that came since, also kept in `uplinks`.
    pub(crate) fn tick(&mut self) -> Result<Vec<Uplink>, RunError> {
        self.tick_within(Duration::from_millis(20))
    }

    /// [`Self::tick`], waiting at most `wait` for an uplink over a byte pipe (a host pacing
    /// itself to a moment wakes there, not up to 20 ms after it); lockstep is unchanged.
    pub(crate) fn tick_within(&mut self, wait: Duration) -> Result<Vec<Uplink>, RunError> {
        if let Some(status) = self.qemu.exited() {
            // A pipe's end is the clearer message (a pty gone with its QEMU): the reader
            // thread sees it within its read timeout.
            if let Wire::Stream { rx, .. } = &self.wire {
                let deadline = Instant::now() + Duration::from_millis(200);
                while let Ok(msg) =
                    rx.recv_timeout(deadline.saturating_duration_since(Instant::now()))
                {
                    if let Read::Ended(error) = msg {
                        return Err(HilError::LinkLost {
                            error,
                            exited: Some(status),
                            console: self.qemu.console(),
                        }
                        .into());
                    }
                }
            }
            return Err(HilError::FirmwareExited {
                status,
                console: self.qemu.console(),
            }
            .into());
        }
        let mut got: Vec<Option<Uplink>> = Vec::new();
        match &mut self.wire {
            Wire::Stream { rx, .. } => {
                let first = match rx.recv_timeout(wait) {
                    Ok(m) => Some(m),
                    Err(mpsc::RecvTimeoutError::Timeout) => None,
                    Err(mpsc::RecvTimeoutError::Disconnected) => {
                        return Err(HilError::LinkClosed {
                            console: self.qemu.console(),
                        }
                        .into())
                    }
                };
                let mut ended = None;
                for msg in first.into_iter().chain(rx.try_iter()) {
                    match msg {
                        Read::Packet(m) => got.push(Some(m)),
                        Read::Undecodable => got.push(None),
                        Read::Ended(error) => ended = Some(error),
                    }
                }
                if let Some(error) = ended {
                    return Err(self.lost(error));
                }
            }
            Wire::Lockstep { end, uplink, ms } => {
                let (round, bytes) =
                    end.next_round_after(&mut self.qemu, self.stall_timeout, self.rounds)?;
                *ms = round;
                got.extend(
                    uplink
                        .read(&bytes)
                        .into_iter()
                        .map(|p| p.ok().map(|(_, m)| m)),
                );
            }
        }
        let mut new = Vec::with_capacity(got.len());
        for msg in got {
            match msg {
                Some(m) => {
                    match &m {
                        Uplink::Command(c) => self.uplinks.commands.push(*c),
                        Uplink::Status(s) => self.uplinks.statuses.push(*s),
                        Uplink::Fault(f) => self.uplinks.faults.push(*f),
                        // Only an authenticated controller keyed at boot sends one.
                        Uplink::Challenge(_) => {}
                        Uplink::Update(r) => self.uplinks.updates.push(*r),
                    }
                    new.push(m);
                }
                None => self.uplinks.undecodable += 1,
            }
        }
        Ok(new)
    }

    /// The last round the poll log holds whole, when the transport knows it: in lockstep every
    /// round before the one the firmware waits at.
    pub(crate) fn log_complete_until(&self) -> Option<u32> {
        match &self.wire {
            Wire::Stream { .. } => None,
            Wire::Lockstep { ms, .. } => ms.checked_sub(1),
        }
    }

    /// Closes the host's end of the pipe (both handles: the reader thread's too), as a cable
    /// pulled out would; QEMU keeps running. The pipe's name, for the report.
    pub(crate) fn unplug(&mut self) -> Result<String, RunError> {
        match &mut self.wire {
            Wire::Stream { link, stop, .. } => {
                stop.store(true, Ordering::Relaxed);
                let name = link
                    .take()
                    .map(|l| l.name().to_string())
                    .unwrap_or_default();
                Ok(name)
            }
            Wire::Lockstep { .. } => Err(HilError::UnplugNeedsLine.into()),
        }
    }

    /// Waits until a status says the controller accepted the Hello (its first good packet):
    /// over a UART the noise before it can take long to drain (~25 KB/s, less on a busy host),
    /// and a frame sent before then would be timed from too early. Gives up only when the
    /// controller's counters stand still for `timeout_ms`: while noise drains, its framing and
    /// CRC errors grow.
    pub(crate) fn await_hello(&mut self, timeout_ms: u32) -> Result<(), RunError> {
        let mut seen: Option<firmware_bridge::wire::LinkCounters> = None;
        let mut moved_at = self.ms();
        loop {
            let new = self.tick()?;
            let now = self.ms();
            for m in &new {
                if let Uplink::Status(st) = m {
                    if st.counters.packets_ok > 0 {
                        return Ok(());
                    }
                    if seen != Some(st.counters) {
                        seen = Some(st.counters);
                        moved_at = now;
                    }
                }
            }
            if now.saturating_sub(moved_at) >= timeout_ms {
                return Err(HilError::NoHello {
                    seconds: timeout_ms / 1000,
                    console: self.qemu.console(),
                }
                .into());
            }
        }
    }

    /// Odometry, a clear scan and a heartbeat: what keeps every watchdog fed.
    pub(crate) fn keepalive_bytes(&mut self, odom: [f32; 5]) -> Result<Vec<u8>, RunError> {
        let mut b = self.host.odometry(odom)?;
        b.extend(self.host.lidar(self.scan())?);
        b.extend(self.host.heartbeat(self.ms())?);
        Ok(b)
    }

    /// The lidar's summary: clear, or an obstacle 0.2 m straight ahead (inside the default
    /// 0.45 m stop zone) once [`Self::obstacle`] is set.
    pub(crate) fn scan(&self) -> LidarSummary {
        let mut s = LidarSummary {
            ranges_mm: [LIDAR_NO_RETURN; LIDAR_SECTORS],
        };
        if self.obstacle {
            // Sectors run from -pi: the two either side of straight ahead.
            s.ranges_mm[LIDAR_SECTORS / 2 - 1] = 200;
            s.ranges_mm[LIDAR_SECTORS / 2] = 200;
        }
        s
    }

    pub(crate) fn keepalive(&mut self, odom: [f32; 5]) -> Result<(), RunError> {
        let b = self.keepalive_bytes(odom)?;
        self.send(&b)
    }

    /// One frame as feature chunks of `tokens_per_chunk` tokens, appended to `out`. QEMU's UART
    /// delivers ~25 KB/s, the lockstep line 92 KB/s, so a large frame takes longer than the
    /// odometry deadline (200 ms): the watchdog inputs ride between the chunks, as a host on a
    /// slow link sends them, and once more right before the last chunk, whose arrival is when
    /// the firmware checks that odometry is fresh.
    pub(crate) fn chunks(
        &mut self,
        out: &mut Vec<u8>,
        frame: u32,
        features: &[u8],
        embed_dim: usize,
        tokens_per_chunk: usize,
        odom: [f32; 5],
    ) -> Result<(), RunError> {
        let chunk_bytes = 2 * embed_dim * tokens_per_chunk.max(1);
        let chunks = features.len().div_ceil(chunk_bytes);
        let count = u16::try_from(chunks).map_err(|_| HilError::TooManyChunks {
            frame,
            chunks,
            tokens_per_chunk,
        })?;
        for (index, data) in (0..count).zip(features.chunks(chunk_bytes)) {
            let last = index + 1 == count;
            if index > 0 && (usize::from(index) % KEEPALIVE_EVERY_CHUNKS == 0 || last) {
                out.extend(self.keepalive_bytes(odom)?);
            }
            let chunk = FeatureChunk {
                frame,
                index,
                count,
                data,
            };
            out.extend(self.host.send(&Downlink::FeatureChunk(chunk))?);
        }
        Ok(())
    }
}
