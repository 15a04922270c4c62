//! The controller firmware under QEMU against policy-core on the host (`policy-tools hil`;
//! the CLI is `host-tools/src/cmd/hil.rs`).
//!
//! Starts QEMU with the board's firmware (and the blob in the board's large memory, unless the
//! firmware's embedded one is used), opens the link with a Hello, streams the trace frame by
//! frame (feature chunks, or the projector's bottleneck computed on the host) with odometry,
//! the goal, a clear lidar scan and heartbeats, and collects every uplink. The host then
//! replays the same bytes in the firmware's logged rounds (the same bytes per round, the same
//! polls, the same millisecond) through firmware-bridge's `Controller` over policy-core
//! ([`poll_replay`]), and the [`Report`] compares, per step, the on-target action, supervised
//! command and logits with the host's, and every change of the supervised output over the
//! whole session. The replay is the firmware's own timeline recomputed, so the comparison
//! does not depend on how fast the emulator ran: QEMU's clock (host time without `-icount`)
//! only decides which bytes fall in which round, and the log says that. A blob the host refuses must be refused by
//! the firmware too ([`refusal`]); `--bench` runs the firmware's own step benchmark ([`bench`]).

mod error;
mod poll_replay;
mod qemu;
mod refusal;
mod report;
mod run_error;

use std::io::{Read, Write};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use firmware_bridge::host::{LinkHost, UplinkReader};
use firmware_bridge::wire::{
    Command, Downlink, FaultCode, FeatureChunk, LidarSummary, Status, Uplink, LIDAR_NO_RETURN,
    LIDAR_SECTORS,
};
use policy_core::{Features, Model};
use serde_json::{json, Value};
use test_support::Rng;

use crate::RunError as ToolError;
use trace_parity::{Trace, TraceDims};

pub use error::HilError;
pub use qemu::{slot_image, Board, QemuConfig, SLOT_HEADER};
pub use refusal::{refusal, Refusal};
pub use report::Report;
pub use run_error::RunError;

use poll_replay::PollLog;
use qemu::Qemu;

/// How the host drives a session.
#[derive(Clone, Debug)]
pub struct SessionOptions {
    /// Send each frame's projector bottleneck, computed on the host, instead of its features.
    pub bottleneck: bool,
    /// Random bytes sent before the session (the link must recover).
    pub garbage: usize,
    pub tokens_per_chunk: usize,
    /// How long to wait for the firmware's answer to one frame.
    pub step_timeout: Duration,
}

/// Feature chunks between two keepalives (odometry, lidar, heartbeat).
const KEEPALIVE_EVERY_CHUNKS: usize = 2;

/// What the firmware said on the link.
#[derive(Default)]
struct Uplinks {
    commands: Vec<Command>,
    statuses: Vec<Status>,
    faults: Vec<FaultCode>,
    undecodable: usize,
}

/// Reads the link in a thread: each uplink packet, or `None` for one that did not decode.
fn reader(mut link: std::net::TcpStream, tx: mpsc::Sender<Option<Uplink>>) {
    let mut uplink = UplinkReader::new();
    let mut buf = [0u8; 4096];
    while let Ok(n) = link.read(&mut buf) {
        if n == 0 {
            break;
        }
        for packet in uplink.read(&buf[..n]) {
            if tx.send(packet.ok().map(|(_, m)| m)).is_err() {
                return;
            }
        }
    }
}

/// The host end of one session: sends, and keeps every byte it sent for the replay.
struct Session {
    qemu: Qemu,
    host: LinkHost,
    sent: Vec<u8>,
    rx: mpsc::Receiver<Option<Uplink>>,
    uplinks: Uplinks,
    started: Instant,
}

impl Session {
    /// Starts QEMU and the thread that reads its uplink.
    fn start(cfg: &QemuConfig<'_>) -> Result<Self, ToolError> {
        let qemu = Qemu::start(cfg)?;
        let (tx, rx) = mpsc::channel();
        let link = qemu.link.try_clone().map_err(HilError::Socket)?;
        std::thread::spawn(move || reader(link, tx));
        Ok(Session {
            qemu,
            host: LinkHost::new(),
            sent: Vec::new(),
            rx,
            uplinks: Uplinks::default(),
            started: Instant::now(),
        })
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), ToolError> {
        self.sent.extend_from_slice(bytes);
        self.qemu.link.write_all(bytes).map_err(|source| {
            HilError::LinkWrite {
                source,
                console: self.qemu.console(),
            }
            .into()
        })
    }

    fn ms(&self) -> u32 {
        self.started.elapsed().as_millis() as u32
    }

    /// Odometry, a clear scan and a heartbeat: what keeps every watchdog fed.
    fn keepalive_bytes(&mut self, odom: [f32; 5]) -> Result<Vec<u8>, ToolError> {
        let clear = LidarSummary {
            ranges_mm: [LIDAR_NO_RETURN; LIDAR_SECTORS],
        };
        let mut b = self.host.odometry(odom)?;
        b.extend(self.host.lidar(clear)?);
        b.extend(self.host.heartbeat(self.ms())?);
        Ok(b)
    }

    fn keepalive(&mut self, odom: [f32; 5]) -> Result<(), ToolError> {
        let b = self.keepalive_bytes(odom)?;
        self.send(&b)
    }

    /// Collects uplinks until `done` says so or `timeout` passes; returns whether `done` did.
    fn collect(
        &mut self,
        timeout: Duration,
        keepalive: Option<[f32; 5]>,
        mut done: impl FnMut(&Uplink) -> bool,
    ) -> Result<bool, ToolError> {
        let deadline = Instant::now() + timeout;
        let mut last_keepalive = Instant::now();
        while Instant::now() < deadline {
            if let Some(status) = self.qemu.exited() {
                return Err(HilError::FirmwareExited {
                    status,
                    console: self.qemu.console(),
                }
                .into());
            }
            match self.rx.recv_timeout(Duration::from_millis(20)) {
                Ok(Some(msg)) => {
                    let hit = done(&msg);
                    match msg {
                        Uplink::Command(c) => self.uplinks.commands.push(c),
                        Uplink::Status(s) => self.uplinks.statuses.push(s),
                        Uplink::Fault(f) => self.uplinks.faults.push(f),
                    }
                    if hit {
                        return Ok(true);
                    }
                }
                Ok(None) => self.uplinks.undecodable += 1,
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    return Err(HilError::LinkClosed {
                        console: self.qemu.console(),
                    }
                    .into())
                }
            }
            if let Some(odom) = keepalive {
                if last_keepalive.elapsed() >= Duration::from_millis(100) {
                    self.keepalive(odom)?;
                    last_keepalive = Instant::now();
                }
            }
        }
        Ok(false)
    }

    /// One frame as feature chunks of `tokens_per_chunk` tokens, appended to `out`. The UART
    /// delivers ~25 KB/s under QEMU, so a frame takes longer than the odometry deadline
    /// (200 ms): the watchdog inputs ride between the chunks, as a host on a slow link sends
    /// them, and once more right before the last chunk, whose arrival is when the firmware
    /// checks that odometry is fresh.
    fn chunks(
        &mut self,
        out: &mut Vec<u8>,
        frame: u32,
        features: &[u8],
        embed_dim: usize,
        tokens_per_chunk: usize,
        odom: [f32; 5],
    ) -> Result<(), ToolError> {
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

/// A session on the target and what came of it.
pub struct HilRun {
    pub report: Report,
    /// The firmware's semihosting console (its boot report).
    pub console: String,
}

/// Streams `trace` to the firmware QEMU runs as `cfg` says, then replays the same bytes on
/// the host and compares step by step. QEMU is stopped on every path out.
pub fn run_trace(
    cfg: &QemuConfig<'_>,
    model: &Model<'_>,
    trace: &Trace,
    opts: &SessionOptions,
) -> Result<HilRun, ToolError> {
    let c = *model.config();
    let frame_bytes = 2 * c.tokens * c.embed_dim;
    let mut s = Session::start(cfg)?;
    if opts.garbage > 0 {
        let mut rng = Rng::new(0x6A7B_A6E5);
        let junk: Vec<u8> = (0..opts.garbage).map(|_| rng.next_u64() as u8).collect();
        for part in junk.chunks(64 * 1024) {
            s.send(part)?;
        }
    }
    // A delimiter first: whatever came before (a line's noise) ends here.
    let mut open = vec![0u8];
    open.extend(s.host.hello(1, firmware_bridge::ModelId::of_model(model))?);
    s.send(&open)?;

    let req = model.requirements();
    let mut bn_scratch = vec![0f32; req.scratch_f32];
    let mut unanswered = Vec::new();
    for t in 0..trace.steps {
        let at_step = |error| ToolError::Step {
            step: Some(t),
            error,
        };
        // The whole frame in one write: the host being descheduled half-way through cannot
        // then hold back its last bytes while the firmware's clock runs on.
        let mut out = Vec::new();
        if trace.episode_start[t] {
            let [r, phi] = trace.goal[t];
            out.extend(s.host.goal(r, phi)?);
        }
        let odom = trace.odometry[t];
        out.extend(s.keepalive_bytes(odom)?);
        let features = &trace.features[t * frame_bytes..(t + 1) * frame_bytes];
        if opts.bottleneck {
            let mut f = model.begin_frame(&mut bn_scratch).map_err(at_step)?;
            f.push(Features::F16Le(features)).map_err(at_step)?;
            let p = f.finish().map_err(at_step)?;
            out.extend(s.host.bottleneck(t as u32, p.bottleneck())?);
        } else {
            let (embed, tokens) = (c.embed_dim, opts.tokens_per_chunk);
            s.chunks(&mut out, t as u32, features, embed, tokens, odom)?;
        }
        s.send(&out)?;
        let frame = t as u32;
        let answered = s.collect(opts.step_timeout, Some(odom), |m| match m {
            Uplink::Command(cmd) => cmd.frame == frame && cmd.action != u8::MAX,
            Uplink::Fault(FaultCode::FrameDropped { frame: f, .. }) => *f == frame,
            _ => false,
        })?;
        if !answered {
            unanswered.push(t);
        }
    }
    s.collect(Duration::from_millis(300), None, |_| false)?;
    let log_bytes = s.qemu.stop();
    let console = s.qemu.console();
    let log = PollLog::parse(&log_bytes)?;
    let replay = poll_replay::replay(model, &s.sent, &log)?;
    let report = Report::new(
        cfg.board,
        cfg.icount,
        &console,
        &log,
        &replay,
        &s.uplinks,
        trace,
        unanswered,
        s.sent.len(),
    );
    Ok(HilRun { report, console })
}

/// The firmware's own step benchmark at boot (firmware/src/bench.rs).
pub struct BenchRun {
    /// The `bench steps=...` summary line's numbers, if the firmware printed it.
    pub summary: Option<serde_json::Map<String, Value>>,
    /// Whether the firmware exited by itself, successfully.
    pub exited_ok: bool,
    pub console: String,
}

impl BenchRun {
    pub fn passed(&self) -> bool {
        self.exited_ok && self.summary.is_some()
    }
}

/// Runs the firmware as `cfg` says (`cfg.bench_steps` > 0) until it exits, or `timeout`.
pub fn bench(cfg: &QemuConfig<'_>, timeout: Duration) -> Result<BenchRun, ToolError> {
    let mut qemu = Qemu::start(cfg)?;
    let status = qemu.wait_exit(timeout);
    let console = qemu.console();
    let summary = console
        .lines()
        .find(|l| l.starts_with("bench steps="))
        .map(|l| {
            l.split_whitespace()
                .filter_map(|kv| kv.split_once('='))
                .filter_map(|(k, v)| v.parse::<u64>().ok().map(|n| (k.to_string(), json!(n))))
                .collect()
        });
    Ok(BenchRun {
        summary,
        exited_ok: status.is_some_and(|s| s.success()),
        console,
    })
}

/// `trace` cut to its first `steps` steps.
pub fn truncate(trace: &mut Trace, steps: usize, d: &TraceDims) {
    let frame_bytes = 2 * d.tokens * d.embed_dim;
    let t = steps.min(trace.steps);
    trace.steps = t;
    trace.features.truncate(t * frame_bytes);
    trace.odometry.truncate(t);
    trace.episode_start.truncate(t);
    trace.goal.truncate(t);
    trace.prev_action.truncate(t);
    trace.reset.truncate(t);
    trace.logits.truncate(t * d.num_actions);
    trace.aux_goal.truncate(t);
    if let Some(v) = trace.value.as_mut() {
        v.truncate(t);
    }
    trace.hidden.truncate(t * d.num_layers * d.hidden_size);
    if let Some(v) = trace.odom_input.as_mut() {
        v.truncate(t);
    }
    if let Some(v) = trace.goal_input.as_mut() {
        v.truncate(t);
    }
}

/// A trace of random frames for `config` (no trainer outputs: nothing to compare them with).
pub fn synthetic_trace(c: &policy_core::Config, steps: usize) -> Trace {
    let features = (0..steps)
        .flat_map(|t| test_support::random_frame(c, 1000 + t as u64))
        .flat_map(|v| half::f16::from_f32(v).to_le_bytes())
        .collect();
    Trace {
        steps,
        features,
        odometry: vec![[0.0; 5]; steps],
        episode_start: (0..steps).map(|t| t == 0).collect(),
        // Far enough that the reset rule never fires.
        goal: vec![[5.0, 0.0]; steps],
        prev_action: vec![0; steps],
        reset: vec![false; steps],
        logits: vec![0.0; steps * c.num_actions],
        aux_goal: vec![[0.0; 2]; steps],
        value: c.has_value_head.then(|| vec![0.0; steps]),
        hidden: vec![0.0; steps * c.num_layers * c.hidden_size],
        odom_input: None,
        goal_input: None,
    }
}

/// The footprint line the firmware prints at boot (`footprint key=value ...`).
pub fn footprint(console: &str) -> Value {
    let mut m = serde_json::Map::new();
    if let Some(line) = console.lines().find(|l| l.starts_with("footprint ")) {
        for kv in line.split_whitespace().skip(1) {
            if let Some((k, v)) = kv.split_once('=') {
                if let Ok(n) = v.parse::<u64>() {
                    m.insert(k.to_string(), json!(n));
                }
            }
        }
    }
    Value::Object(m)
}

/// The firmware's boot report on the semihosting console.
pub fn is_boot_line(l: &str) -> bool {
    [
        "navpolicy firmware",
        "blob",
        "footprint",
        "ready",
        "panic",
        "hard fault",
        "firmware error",
    ]
    .iter()
    .any(|p| l.starts_with(p))
}
