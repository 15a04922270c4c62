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
//! does not depend on how fast the emulator ran: over the UART, QEMU's clock (host time
//! without `-icount`) only decides which bytes fall in which round, and the log says that. On
//! the lockstep link ([`lockstep`], the default) not even that: the host answers the
//! firmware's rounds in its own time, so the session is the same on any machine. A blob the
//! host refuses must be refused by the firmware too ([`refusal`]); `--bench` runs the
//! firmware's own step benchmark ([`bench`]).

mod console;
pub mod deploy;
mod emulated;
mod error;
mod lockstep;
pub mod pil;
mod poll_replay;
mod qemu;
mod refusal;
mod report;
mod run_error;
mod session;
pub mod soak;

use std::time::{Duration, Instant};

use firmware_bridge::wire::{FaultCode, Uplink};
use policy_core::{Features, Model};
use seeded::Rng;
use serde_json::{json, Value};

use trace_parity::{Trace, TraceDims};

pub use console::{footprint, is_boot_line};
pub use error::HilError;
pub use lockstep::{BAUD, ROUNDS_PER_ANSWER};
pub use qemu::{slot_image, Board, QemuConfig, Transport, SLOT_HEADER};
pub use refusal::{refusal, Refusal};
pub use report::Report;
pub use run_error::RunError;

use poll_replay::PollLog;
use qemu::Qemu;
use session::Session;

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
    /// An obstacle enters the lidar's stop zone this many ms (host time; the firmware's in
    /// lockstep) after this frame is sent, and stays: `(frame, delay_ms)`.
    pub stop_zone: Option<(usize, u32)>,
    /// Close the host's end of the line once this many frames are answered, as a cable pulled
    /// out would, and watch the firmware's poll log until its watchdog stops the wheels, or
    /// for [`UNPLUG_WATCH`] (a stream link only).
    pub unplug_after: Option<usize>,
}

/// The rate the host sets on a serial port unless told otherwise: the firmware's line, as the
/// lockstep link models it.
pub const SERIAL_BAUD: u32 = 921_600;
const _: () = assert!(SERIAL_BAUD as u64 == BAUD);

/// How long, of the host's time, QEMU runs on after an unplug at most, waiting for the poll log
/// to show the controller stopping the wheels by its watchdog (its deadlines are 200 ms of the
/// firmware's time; on a loaded machine QEMU may get little of the host's).
pub const UNPLUG_WATCH: Duration = Duration::from_secs(20);

/// A session on the target and what came of it.
pub struct HilRun {
    pub report: Report,
    /// The firmware's semihosting console (its boot report).
    pub console: String,
    /// The firmware's poll log as it wrote it (firmware/src/log.rs).
    pub poll_log: Vec<u8>,
    /// The session's length in the host's time, QEMU's start to its stop.
    pub wall: Duration,
    /// What the firmware did after the host unplugged (`unplug_after`).
    pub unplug: Option<Unplug>,
}

/// The longest a silent line leaves the wheels turning under the firmware's supervisor
/// (`SupervisorConfig::default()`, as firmware/src/main.rs builds it): every deadline out,
/// then a stop from full speed at the deceleration limits, in ms.
pub fn watchdog_stop_ms() -> u32 {
    (firmware_bridge::SupervisorConfig::default().time_to_stop_secs() * 1000.0).ceil() as u32
}

/// The controller after the line went silent, from its poll log.
#[derive(Clone, Debug)]
pub struct Unplug {
    /// Frames answered when the host unplugged.
    pub frames: usize,
    /// The pipe the host closed.
    pub name: String,
    /// The firmware's last round that consumed link bytes, in its ms.
    pub last_byte_ms: Option<u32>,
    /// The supervised output (v, w) in force when the last byte came.
    pub output_then: Option<(f32, f32)>,
    /// The largest |v| the supervised output had up to the last byte: whether the robot was
    /// driven before the line went silent. (On a host-time link a loaded host can starve QEMU
    /// into a stale input just before the unplug, so `output_then` alone may already be zero.)
    pub fastest_before: Option<f32>,
    /// From when the supervised output stayed at zero to the end of the log, and the fault
    /// bits it gave (the watchdog's stale bits), if it did.
    pub stopped: Option<(u32, u16)>,
    /// The log's last millisecond.
    pub log_until: Option<u32>,
}

impl Unplug {
    fn of(frames: usize, name: String, log: &PollLog) -> Self {
        let last_byte_ms = log
            .rounds
            .iter()
            .rev()
            .find(|(_, r)| r.consumed > 0)
            .map(|(ms, _)| *ms);
        let output_then = last_byte_ms.and_then(|t| {
            let s = log.supervised.iter().rev().find(|s| s.ms <= t)?;
            Some((s.v, s.w))
        });
        let fastest_before = last_byte_ms.map(|t| {
            log.supervised
                .iter()
                .take_while(|s| s.ms <= t)
                .fold(0.0f32, |m, s| m.max(s.v.abs()))
        });
        let zero = |s: &&poll_replay::Supervised| s.v == 0.0 && s.w == 0.0;
        let tail = log.supervised.iter().rev().take_while(zero).last();
        let stopped = tail.map(|s| (s.ms, log.supervised.last().map_or(0, |l| l.faults)));
        let log_until = [
            log.rounds.keys().next_back().copied(),
            log.supervised.last().map(|s| s.ms),
        ]
        .into_iter()
        .flatten()
        .max();
        Unplug {
            frames,
            name,
            last_byte_ms,
            output_then,
            fastest_before,
            stopped,
            log_until,
        }
    }

    /// The controller stopped the wheels by its watchdog: the output is zero to the end of the
    /// log and the stop carries a stale-input fault.
    pub fn stopped_by_watchdog(&self) -> bool {
        self.stopped
            .is_some_and(|(_, faults)| faults & firmware_bridge::Faults::STALE != 0)
    }

    /// One line: what the controller did, in its own ms.
    pub fn verdict(&self) -> String {
        let last = self
            .last_byte_ms
            .map_or("no link byte ever arrived".to_string(), |t| {
                format!("the last link byte arrived at {t} ms")
            });
        let then = self.output_then.map_or(String::new(), |(v, w)| {
            format!(" (output then v={v:.3} w={w:.3})")
        });
        match self.stopped {
            Some((ms, faults)) if self.stopped_by_watchdog() => format!(
                "{last}{then}; the controller's watchdog stopped the wheels: output zero from {ms} ms{} to the end of the log at {} ms, faults {}",
                self.last_byte_ms.map_or(String::new(), |t| format!(" ({} ms later)", ms.saturating_sub(t))),
                self.log_until.unwrap_or(ms),
                fault_names(faults)
            ),
            Some((ms, faults)) => format!(
                "{last}{then}; the output is zero from {ms} ms but no watchdog fault says why (faults {})",
                fault_names(faults)
            ),
            None => format!(
                "{last}{then}; the controller did NOT stop the wheels by the end of the log ({} ms)",
                self.log_until.unwrap_or(0)
            ),
        }
    }

    pub fn json(&self) -> Value {
        json!({
            "frames_answered": self.frames,
            "pipe": self.name,
            "last_byte_ms": self.last_byte_ms,
            "output_then": self.output_then.map(|(v, w)| json!({"v": v, "w": w})),
            "fastest_before_mps": self.fastest_before,
            "stopped_ms": self.stopped.map(|(ms, _)| ms),
            "stop_faults": self.stopped.map(|(_, f)| fault_names(f)),
            "stopped_by_watchdog": self.stopped_by_watchdog(),
            "log_until_ms": self.log_until,
            "watchdog_stop_ms": watchdog_stop_ms(),
        })
    }
}

/// The names of the supervisor's fault bits set in `bits`.
fn fault_names(bits: u16) -> String {
    use firmware_bridge::Faults as F;
    let names = [
        (F::FRAME_STALE, "frame_stale"),
        (F::ODOMETRY_STALE, "odometry_stale"),
        (F::HEARTBEAT_STALE, "heartbeat_stale"),
        (F::LIDAR_STALE, "lidar_stale"),
        (F::LINK_CLOSED, "link_closed"),
        (F::STOP_ZONE, "stop_zone"),
        (F::SLOWDOWN_ZONE, "slowdown_zone"),
    ];
    let set: Vec<&str> = names
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| *n)
        .collect();
    if set.is_empty() {
        "none".to_string()
    } else {
        set.join("+")
    }
}

/// Whether `m` answers `frame`: its command, or its drop.
fn answers(m: &Uplink, frame: u32) -> bool {
    match m {
        Uplink::Command(cmd) => cmd.frame == frame && cmd.action != u8::MAX,
        Uplink::Fault(FaultCode::FrameDropped { frame: f, .. }) => *f == frame,
        _ => false,
    }
}

/// How long the host keeps the session up after the last frame's answer, in its ms.
const LINGER_MS: u32 = 300;
/// The keepalive period while the host waits for an answer, in its ms.
const KEEPALIVE_MS: u32 = 100;
/// How long after a frame's answer the next frame goes out, in the host's ms. The controller
/// decides every 333 ms on an observation at most 250 ms old (firmware-bridge's decision
/// clock), so a frame sent at once after the answer would be too old at the next decision
/// and be passed over; sent 200 ms later it completes (the demo's chunks take ~90 ms at the
/// line's 921600 baud) before or within the next decision's 100 ms window, as a 3 Hz camera's
/// frame would.
pub const NEXT_FRAME_AFTER_MS: u32 = 200;

/// Streams `trace` to the firmware QEMU runs as `cfg` says, then replays the same bytes on
/// the host and compares step by step. QEMU is stopped on every path out.
///
/// The schedule, in the host's ms (the firmware's own in lockstep): once a status says the
/// Hello was accepted, a frame goes out [`NEXT_FRAME_AFTER_MS`] after the previous frame's
/// answer (its command or its drop; the first at once),
/// whole, with odometry, lidar and a heartbeat before it and between its chunks; a keepalive
/// every 100 ms while the host waits; a frame unanswered after `step_timeout` is given up.
pub fn run_trace(
    cfg: &QemuConfig<'_>,
    model: &Model<'_>,
    trace: &Trace,
    opts: &SessionOptions,
) -> Result<HilRun, RunError> {
    let c = *model.config();
    let frame_bytes = 2 * c.tokens * c.embed_dim;
    let started = Instant::now();
    if opts.unplug_after.is_some() && cfg.transport == Transport::Lockstep {
        return Err(HilError::UnplugNeedsLine.into());
    }
    let mut s = Session::start(cfg, opts.step_timeout)?;
    let mut open = Vec::new();
    if opts.garbage > 0 {
        let mut rng = Rng::new(0x6A7B_A6E5);
        open.extend((0..opts.garbage).map(|_| rng.next_u64() as u8));
    }
    // A delimiter first: whatever came before (a line's noise) ends here.
    open.push(0);
    open.extend(s.host.hello(1, firmware_bridge::ModelId::of_model(model))?);
    for part in open.chunks(64 * 1024) {
        s.send(part)?;
    }
    let timeout_ms = u32::try_from(opts.step_timeout.as_millis()).unwrap_or(u32::MAX);
    s.await_hello(timeout_ms)?;

    let req = model.requirements();
    let mut bn_scratch = vec![0f32; req.scratch_f32];
    let mut unanswered = Vec::new();
    let mut next = 0usize;
    // The frame waited for, since when; when the last one was answered.
    let mut waiting: Option<(usize, u32)> = None;
    let mut send_at = 0u32;
    let mut last_keepalive = 0u32;
    let mut finished: Option<u32> = None;
    // When the obstacle is due, and when it was sent.
    let mut zone_due: Option<u32> = None;
    let mut zone_entered: Option<u32> = None;
    let mut answered = 0usize;
    let mut unplugged: Option<(usize, String)> = None;
    loop {
        let new = s.tick()?;
        let now = s.ms();
        if zone_entered.is_none() && zone_due.is_some_and(|t| now >= t) {
            s.obstacle = true;
            let scan = s.scan();
            let b = s.host.lidar(scan)?;
            s.send(&b)?;
            zone_entered = Some(now);
        }
        if let Some((t, since)) = waiting {
            if new.iter().any(|m| answers(m, t as u32)) {
                waiting = None;
                answered += 1;
            } else if now.saturating_sub(since) >= timeout_ms {
                unanswered.push(t);
                waiting = None;
            }
            if waiting.is_none() {
                send_at = now.saturating_add(NEXT_FRAME_AFTER_MS);
            }
        }
        if opts.unplug_after == Some(answered) && waiting.is_none() {
            // The line goes silent mid-session; the firmware runs on alone.
            let name = s.unplug()?;
            let deadline = Instant::now() + UNPLUG_WATCH;
            while Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(100));
                let log = PollLog::parse(&s.qemu.poll_log());
                if log.is_ok_and(|l| Unplug::of(answered, String::new(), &l).stopped_by_watchdog())
                {
                    break;
                }
            }
            unplugged = Some((answered, name));
            break;
        }
        if waiting.is_none() && next < trace.steps && now >= send_at {
            let t = next;
            let at_step = |error| RunError::Step {
                step: Some(t),
                error,
            };
            // The whole frame in one write: the host being descheduled half-way through cannot
            // then hold back its last bytes while the firmware's clock runs on.
            let mut out = Vec::new();
            if trace.episode_start[t] {
                let [r, phi] = trace.goal[t];
                // The step index names the episode: each start is newer than the last.
                out.extend(s.host.goal(t as u32 + 1, r, phi)?);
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
            if let Some((_, delay)) = opts.stop_zone.filter(|z| z.0 == t) {
                zone_due = Some(now.saturating_add(delay));
            }
            waiting = Some((t, now));
            last_keepalive = now;
            next += 1;
        } else if waiting.is_some() || next < trace.steps {
            // Waiting for the answer, or for the next frame's time: the odometry of the frame
            // last sent.
            if now.saturating_sub(last_keepalive) >= KEEPALIVE_MS {
                s.keepalive(trace.odometry[next.saturating_sub(1)])?;
                last_keepalive = now;
            }
        } else if now.saturating_sub(*finished.get_or_insert(now)) >= LINGER_MS {
            break;
        }
    }
    let complete_until = s.log_complete_until();
    let log_bytes = s.qemu.stop();
    let wall = started.elapsed();
    let console = s.qemu.console();
    let mut log = PollLog::parse(&log_bytes)?;
    if complete_until.is_some() {
        log.complete_until = complete_until;
    }
    let replay = poll_replay::replay(model, &s.sent, &log)?;
    let unplug = unplugged.map(|(frames, name)| Unplug::of(frames, name, &log));
    let report = Report::new(
        cfg.board,
        cfg.icount(),
        &console,
        &log,
        &replay,
        &s.uplinks,
        unanswered,
        // Fewer than the trace's when the host unplugged.
        next,
        s.sent.len(),
        zone_entered,
    );
    Ok(HilRun {
        report,
        console,
        poll_log: log_bytes,
        wall,
        unplug,
    })
}

/// The firmware's own step benchmark at boot (firmware/src/bench.rs).
pub struct BenchRun {
    /// The `bench steps=...` summary line's numbers, if the firmware printed it, with the
    /// on-target int8 kernel check (`int8_check`), the attention kernels' check
    /// (`attention_check`) and the GRU GEMV (`gru_gemv`) lines'
    /// numbers as objects of their own.
    pub summary: Option<serde_json::Map<String, Value>>,
    /// Whether the firmware exited by itself, successfully.
    pub exited_ok: bool,
    pub console: String,
}

impl BenchRun {
    /// The firmware exited by itself after its summary, its int8 kernels gave their
    /// portable twins' results (no mismatch, no output beyond the bound), and its attention
    /// kernels stayed within their bounds and independent of the blocking.
    pub fn passed(&self) -> bool {
        let get = |line: &str| self.summary.as_ref().and_then(|s| s.get(line));
        let zero = |line: &str, k: &str| get(line).is_some_and(|c| c[k] == 0);
        self.exited_ok
            && self.summary.is_some()
            && zero("int8_check", "mismatches")
            && zero("int8_check", "beyond_bound")
            && zero("attention_check", "beyond_bound")
            && zero("attention_check", "blocking_mismatches")
    }
}

/// The `key=number` pairs of the console line starting with `prefix`.
fn numbers(console: &str, prefix: &str) -> Option<serde_json::Map<String, Value>> {
    console.lines().find(|l| l.starts_with(prefix)).map(|l| {
        l.split_whitespace()
            .filter_map(|kv| kv.split_once('='))
            .filter_map(|(k, v)| v.parse::<u64>().ok().map(|n| (k.to_string(), json!(n))))
            .collect()
    })
}

/// Runs the firmware as `cfg` says (`cfg.bench_steps` > 0) until it exits, or `timeout`.
pub fn bench(cfg: &QemuConfig<'_>, timeout: Duration) -> Result<BenchRun, RunError> {
    let (mut qemu, _end) = Qemu::start(cfg)?;
    let status = qemu.wait_exit(timeout);
    let console = qemu.console();
    let summary = numbers(&console, "bench steps=").map(|mut s| {
        for (key, prefix) in [
            ("int8_check", "bench int8_check "),
            ("attention_check", "bench attention_check "),
            ("gru_gemv", "bench gru_gemv "),
        ] {
            if let Some(n) = numbers(&console, prefix) {
                s.insert(key.to_string(), Value::Object(n));
            }
        }
        s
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
        .flat_map(|t| seeded::random_frame(c, 1000 + t as u64))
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
