//! `policy-tools hil`: the controller firmware under QEMU against policy-core on the host.
//!
//! Starts QEMU with the board's firmware (and the blob in the board's large memory, unless the
//! firmware's embedded one is used), opens the link with a Hello, streams the trace frame by
//! frame (feature chunks, or the projector's bottleneck computed on the host) with odometry,
//! the goal, a clear lidar scan and heartbeats, and collects every uplink. The host then
//! replays the same bytes at the firmware's logged times through firmware-bridge's
//! `Controller` over policy-core, and the report compares, per step, the on-target action,
//! supervised command and logits with the host's; `verify`'s trainer-parity report on the
//! same trace comes with it. Exit status as `verify`: 0 pass, 1 a check failed, 2 bad input
//! (including a blob the firmware refused, which is then reported).

mod qemu;
mod replay;

use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use clap::Args;
use firmware_bridge::wire::{
    blob_error_code, blob_error_name, Command, Downlink, FaultCode, FeatureChunk, LidarSummary,
    Status, Uplink, LIDAR_NO_RETURN, LIDAR_SECTORS,
};
use policy_core::{Features, Model};
use serde_json::{json, Value};

use crate::commands::{aligned_words, blob_bytes, write_atomic};
use crate::error::ToolError;
use crate::link::LinkHost;
use crate::synthetic::{self, Rng};
use crate::trace::{Trace, TraceDims};
use crate::verify::{self, Tolerances};

pub use qemu::Board;
use qemu::{Qemu, QemuConfig};
use replay::{HostStep, PollLog, TargetStep};

#[derive(Args, Debug)]
pub struct HilArgs {
    #[arg(long, value_enum)]
    pub board: Board,
    #[arg(required_unless_present = "paper")]
    pub blob: Option<PathBuf>,
    #[arg(required_unless_present = "paper")]
    pub trace: Option<PathBuf>,
    /// Instead of BLOB and TRACE: a paper-size config as `bench` names it (cap_k4, pap_k4,
    /// lpr_d4, ...) with random weights and random features (`--steps`, default 3); there is
    /// no trainer to compare with, only the host.
    #[arg(long, conflicts_with_all = ["blob", "trace"])]
    pub paper: Option<String>,
    /// Also write the report as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// The firmware ELF (default: firmware/target/<triple>/release/navpolicy-firmware).
    #[arg(long)]
    pub firmware: Option<PathBuf>,
    #[arg(long, default_value = "qemu-system-arm")]
    pub qemu: PathBuf,
    /// Run the blob embedded in the firmware's flash instead of placing BLOB in the board's
    /// large memory (BLOB must then be the same blob: the Hello carries its checksum).
    #[arg(long)]
    pub embedded: bool,
    /// Send each frame's projector bottleneck, computed on the host, instead of its features.
    #[arg(long)]
    pub bottleneck: bool,
    /// Only the first N steps of the trace.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Random bytes sent before the session, as a line might carry (the link must recover).
    #[arg(long, default_value_t = 0)]
    pub garbage: usize,
    /// Run QEMU with `-icount shift=0` and report each step's emulated instruction count.
    #[arg(long)]
    pub icount: bool,
    /// Instead of a session: the firmware runs this many steps over pseudo-random tokens at
    /// boot, with no link in the way, reports each one's cost and exits (use with --icount).
    #[arg(long, default_value_t = 0)]
    pub bench: u32,
    /// Tokens per feature chunk.
    #[arg(long, default_value_t = 4)]
    pub tokens_per_chunk: usize,
    /// Seconds to wait for the firmware's answer to one frame.
    #[arg(long, default_value_t = 120)]
    pub step_timeout: u64,
}

/// A failure of the run itself (QEMU, the link, the firmware, the inputs): exit 2, as
/// every `ToolError`. The one place hil builds an error from a message.
pub(crate) fn hil_error(msg: impl Into<String>) -> ToolError {
    ToolError::Usage(msg.into())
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

/// Reads the link in a thread: COBS frames, parsed as uplink packets.
fn reader(mut link: std::net::TcpStream, tx: mpsc::Sender<Option<Uplink>>) {
    let mut frame = Vec::new();
    let mut buf = [0u8; 4096];
    while let Ok(n) = link.read(&mut buf) {
        if n == 0 {
            break;
        }
        for &b in &buf[..n] {
            if b != 0 {
                frame.push(b);
                continue;
            }
            if frame.is_empty() {
                continue;
            }
            let msg = firmware_bridge::framing::decode_in_place(&mut frame)
                .ok()
                .and_then(|len| firmware_bridge::encoder::parse_uplink(&frame[..len]).ok())
                .map(|(_, m)| m);
            frame.clear();
            if tx.send(msg).is_err() {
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
    fn send(&mut self, bytes: &[u8]) -> Result<(), ToolError> {
        self.sent.extend_from_slice(bytes);
        self.qemu
            .link
            .write_all(bytes)
            .map_err(|e| hil_error(format!("link to QEMU closed: {e}\n{}", self.qemu.console())))
    }

    fn ms(&self) -> u32 {
        self.started.elapsed().as_millis() as u32
    }

    /// Odometry, a clear scan and a heartbeat: what keeps every watchdog fed.
    fn keepalive(&mut self, odom: [f32; 5]) -> Result<(), ToolError> {
        let clear = LidarSummary {
            ranges_mm: [LIDAR_NO_RETURN; LIDAR_SECTORS],
        };
        let mut b = self.host.odometry(odom)?;
        b.extend(self.host.lidar(clear)?);
        b.extend(self.host.heartbeat(self.ms())?);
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
                return Err(hil_error(format!(
                    "the firmware exited ({status}) mid-session:\n{}",
                    self.qemu.console()
                )));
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
                    return Err(hil_error(format!(
                        "the link closed mid-session:\n{}",
                        self.qemu.console()
                    )))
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
}

/// One frame as feature chunks of `tokens_per_chunk` tokens. The UART delivers ~25 KB/s under
/// QEMU, so a frame takes longer than the odometry deadline (200 ms): the watchdog inputs
/// ride between the chunks, as a host on a slow link sends them.
fn send_chunks(
    s: &mut Session,
    frame: u32,
    features: &[u8],
    embed_dim: usize,
    tokens_per_chunk: usize,
    odom: [f32; 5],
) -> Result<(), ToolError> {
    let chunk_bytes = 2 * embed_dim * tokens_per_chunk.max(1);
    let count = u16::try_from(features.len().div_ceil(chunk_bytes))
        .map_err(|_| hil_error("too many chunks per frame"))?;
    for (index, data) in (0..count).zip(features.chunks(chunk_bytes)) {
        if index > 0 && usize::from(index) % KEEPALIVE_EVERY_CHUNKS == 0 {
            s.keepalive(odom)?;
        }
        let chunk = FeatureChunk {
            frame,
            index,
            count,
            data,
        };
        let b = s.host.send(&Downlink::FeatureChunk(chunk))?;
        s.send(&b)?;
    }
    Ok(())
}

/// `trace` cut to its first `steps` steps.
fn truncate(trace: &mut Trace, steps: usize, frame_bytes: usize, d: &TraceDims) {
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
}

/// The footprint line the firmware prints at boot (`footprint key=value ...`).
fn footprint(console: &str) -> Value {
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

/// A trace of random frames for `config` (no trainer outputs: nothing to compare them with).
fn synthetic_trace(c: &policy_core::Config, steps: usize) -> Trace {
    let features = (0..steps)
        .flat_map(|t| synthetic::random_frame(c, 1000 + t as u64))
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
    }
}

pub fn run(a: &HilArgs) -> Result<bool, ToolError> {
    let (blob, label) = match (&a.paper, &a.blob) {
        (Some(name), _) => {
            let (_, config) = crate::bench::paper_configs()
                .into_iter()
                .find(|(n, _)| n == name)
                .ok_or_else(|| hil_error(format!("no paper config `{name}`")))?;
            (
                synthetic::random_blob(&config, 7),
                format!("paper-size {name} (random weights)"),
            )
        }
        (None, Some(path)) => (
            std::fs::read(path).map_err(|e| ToolError::io(path, e))?,
            path.display().to_string(),
        ),
        (None, None) => return Err(hil_error("hil needs BLOB and TRACE, or --paper")),
    };
    let words = aligned_words(&blob);
    let firmware = a
        .firmware
        .clone()
        .unwrap_or_else(|| a.board.default_firmware());
    let cfg = QemuConfig {
        qemu: &a.qemu,
        board: a.board,
        firmware: &firmware,
        slot_blob: (!a.embedded).then_some(blob.as_slice()),
        icount: a.icount,
        bench_steps: a.bench,
    };
    let model = match Model::from_bytes(blob_bytes(&words)) {
        Ok(m) => m,
        Err(e) => return refused_blob(a, &label, &cfg, &e),
    };
    if a.bench > 0 {
        return bench(a, &label, &cfg, &model);
    }
    let c = *model.config();
    let dims = TraceDims::of(&c);
    let frame_bytes = 2 * c.tokens * c.embed_dim;
    let (mut trace, trace_label) = match &a.trace {
        Some(path) => (Trace::load(path, &dims)?, path.display().to_string()),
        None => (
            synthetic_trace(&c, a.steps.unwrap_or(3)),
            "random frames".to_string(),
        ),
    };
    if let Some(n) = a.steps {
        truncate(&mut trace, n, frame_bytes, &dims);
    }

    let qemu = Qemu::start(&cfg)?;
    let (tx, rx) = mpsc::channel();
    let link = qemu
        .link
        .try_clone()
        .map_err(|e| hil_error(format!("link socket: {e}")))?;
    std::thread::spawn(move || reader(link, tx));
    let mut s = Session {
        qemu,
        host: LinkHost::new(),
        sent: Vec::new(),
        rx,
        uplinks: Uplinks::default(),
        started: Instant::now(),
    };
    if a.garbage > 0 {
        let mut rng = Rng::new(0x6A7B_A6E5);
        let junk: Vec<u8> = (0..a.garbage).map(|_| rng.next_u64() as u8).collect();
        for part in junk.chunks(64 * 1024) {
            s.send(part)?;
        }
    }
    // A delimiter first: whatever came before (a line's noise) ends here.
    let mut open = vec![0u8];
    open.extend(s.host.hello(1, model.checksum())?);
    s.send(&open)?;

    let req = model.requirements();
    let mut bn_scratch = vec![0f32; req.scratch_f32];
    let mut unanswered = Vec::new();
    for t in 0..trace.steps {
        if trace.episode_start[t] {
            let [r, phi] = trace.goal[t];
            let g = s.host.goal(r, phi)?;
            s.send(&g)?;
        }
        let odom = trace.odometry[t];
        s.keepalive(odom)?;
        let features = &trace.features[t * frame_bytes..(t + 1) * frame_bytes];
        if a.bottleneck {
            let mut f = model
                .begin_frame(&mut bn_scratch)
                .map_err(|e| hil_error(e.to_string()))?;
            f.push(Features::F16Le(features))
                .map_err(|e| hil_error(format!("step {t}: {e}")))?;
            let p = f
                .finish()
                .map_err(|e| hil_error(format!("step {t}: {e}")))?;
            let b = s.host.bottleneck(t as u32, p.bottleneck())?;
            s.send(&b)?;
        } else {
            send_chunks(
                &mut s,
                t as u32,
                features,
                c.embed_dim,
                a.tokens_per_chunk,
                odom,
            )?;
        }
        let frame = t as u32;
        let answered = s.collect(
            Duration::from_secs(a.step_timeout),
            Some(odom),
            |m| match m {
                Uplink::Command(cmd) => cmd.frame == frame && cmd.action != u8::MAX,
                Uplink::Fault(FaultCode::FrameDropped { frame: f, .. }) => *f == frame,
                _ => false,
            },
        )?;
        if !answered {
            unanswered.push(t);
        }
    }
    s.collect(Duration::from_millis(300), None, |_| false)?;
    let log_bytes = s.qemu.stop();
    let console = s.qemu.console();
    let log = PollLog::parse(&log_bytes)?;
    let host_steps = replay::replay(&model, &s.sent, &log)?;
    let trainer = match a.trace {
        Some(_) => Some(verify::run(&model, &trace, Tolerances::default())?),
        None => None,
    };
    let report = Report::new(
        a,
        &console,
        &log,
        &host_steps,
        &s.uplinks,
        &trace,
        unanswered,
        s.sent.len(),
    );
    println!("hil {label} on {} against {trace_label}", a.board.machine());
    for line in console.lines().filter(|l| is_boot_line(l)) {
        println!("firmware: {line}");
    }
    print!("{}", report.table());
    if let Some(t) = &trainer {
        println!("\n== trainer parity of policy-core on the host (verify)");
        print!("{}", t.table());
    }
    let pass = report.passed() && trainer.as_ref().is_none_or(|t| t.passed());
    println!("\nhil: {}", if pass { "PASS" } else { "FAIL" });
    if let Some(path) = &a.json {
        let mut j = report.json();
        j["trainer_parity"] = trainer.as_ref().map_or(Value::Null, |t| t.json());
        j["pass"] = json!(pass);
        write_json(path, &j)?;
    }
    Ok(pass)
}

/// `--bench`: the firmware's own step benchmark at boot (firmware/src/bench.rs).
fn bench(
    a: &HilArgs,
    label: &str,
    cfg: &QemuConfig<'_>,
    model: &Model<'_>,
) -> Result<bool, ToolError> {
    let mut qemu = Qemu::start(cfg)?;
    let status = qemu.wait_exit(Duration::from_secs(a.step_timeout * u64::from(a.bench)));
    let console = qemu.console();
    println!("hil --bench {label} on {}", a.board.machine());
    for line in console
        .lines()
        .filter(|l| is_boot_line(l) || l.starts_with("bench"))
    {
        println!("firmware: {line}");
    }
    let summary = console
        .lines()
        .find(|l| l.starts_with("bench steps="))
        .map(|l| {
            l.split_whitespace()
                .filter_map(|kv| kv.split_once('='))
                .filter_map(|(k, v)| v.parse::<u64>().ok().map(|n| (k.to_string(), json!(n))))
                .collect::<serde_json::Map<_, _>>()
        });
    let ok = status.is_some_and(|s| s.success()) && summary.is_some();
    let unit = if a.icount {
        "emulated instructions (QEMU -icount shift=0; not cycles)"
    } else {
        "ns of emulated time (host-speed dependent; use --icount)"
    };
    println!(
        "unit of ns_*: {unit}; model checksum {:#010x}",
        model.checksum()
    );
    println!("hil --bench: {}", if ok { "PASS" } else { "FAIL" });
    if let Some(path) = &a.json {
        write_json(
            path,
            &json!({"board": a.board.machine(), "blob": label, "footprint": footprint(&console),
                    "bench": summary, "icount": a.icount, "pass": ok}),
        )?;
    }
    Ok(ok)
}

/// The firmware's boot report on the semihosting console.
fn is_boot_line(l: &str) -> bool {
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

fn write_json(path: &std::path::Path, j: &Value) -> Result<(), ToolError> {
    let text = serde_json::to_string_pretty(j).map_err(|e| hil_error(e.to_string()))?;
    write_atomic(path, text.as_bytes())
}

/// A blob the host cannot load: the firmware must refuse it too, say why on the link, and
/// never command anything. Reported, then exit 2 (bad input).
fn refused_blob(
    a: &HilArgs,
    label: &str,
    cfg: &QemuConfig<'_>,
    host_err: &policy_core::BlobError,
) -> Result<bool, ToolError> {
    if a.embedded {
        return Err(hil_error(format!(
            "{label}: {host_err} (a refused blob is tested through the board's blob memory; drop --embedded)"
        )));
    }
    let qemu = Qemu::start(cfg)?;
    let (tx, rx) = mpsc::channel();
    let link = qemu
        .link
        .try_clone()
        .map_err(|e| hil_error(format!("link socket: {e}")))?;
    std::thread::spawn(move || reader(link, tx));
    let mut s = Session {
        qemu,
        host: LinkHost::new(),
        sent: Vec::new(),
        rx,
        uplinks: Uplinks::default(),
        started: Instant::now(),
    };
    // A session as a host would open it, goal and inputs included: none may move the robot.
    let mut open = vec![0u8];
    open.extend(s.host.hello(1, 0)?);
    open.extend(s.host.goal(5.0, 0.0)?);
    s.send(&open)?;
    for _ in 0..5 {
        s.keepalive([0.0; 5])?;
        s.collect(Duration::from_millis(200), None, |_| false)?;
    }
    let (code, detail) = blob_error_code(host_err);
    s.collect(Duration::from_secs(10), Some([0.0; 5]), |m| {
        matches!(m, Uplink::Fault(FaultCode::ModelInvalid { .. }))
    })?;
    let console = s.qemu.console();
    let reported: Vec<(u8, u32)> = s
        .uplinks
        .faults
        .iter()
        .filter_map(|f| match f {
            FaultCode::ModelInvalid { code, detail } => Some((*code, *detail)),
            _ => None,
        })
        .collect();
    let commands = s.uplinks.commands.len();
    let same = reported.first() == Some(&(code, detail));
    println!(
        "hil {label} on {}: the host refuses the blob: {host_err}",
        a.board.machine()
    );
    match reported.first() {
        Some(&(c, d)) => println!(
            "firmware reported on the link: ModelInvalid {} (code {c}, detail {d}){}",
            blob_error_name(c),
            if same {
                ", the same error"
            } else {
                ", NOT the host's error"
            }
        ),
        None => println!("firmware reported nothing on the link"),
    }
    println!("commands from the firmware: {commands} (must be 0)");
    if let Some(line) = console.lines().find(|l| l.starts_with("blob invalid")) {
        println!("firmware console: {line}");
    }
    if let Some(path) = &a.json {
        write_json(
            path,
            &json!({
                "board": a.board.machine(), "blob_refused": true,
                "host_error": host_err.to_string(),
                "host_code": {"code": code, "name": blob_error_name(code), "detail": detail},
                "reported": reported.iter().map(|(c, d)| json!({"code": c, "name": blob_error_name(*c), "detail": d})).collect::<Vec<_>>(),
                "same_error": same, "commands": commands,
                "pass": same && commands == 0,
            }),
        )?;
    }
    if !same || commands != 0 {
        return Ok(false);
    }
    Err(hil_error(format!("{label}: {host_err}")))
}

/// On-target against the host replay, step by step.
struct Report {
    board: &'static str,
    footprint: Value,
    icount: bool,
    bytes_sent: usize,
    steps_sent: usize,
    target_steps: usize,
    host_steps: usize,
    /// Frames stepped on one side only.
    frame_mismatches: Vec<u32>,
    actions_equal: usize,
    commands_equal: usize,
    uplink_commands_equal: usize,
    logits_bit_identical: usize,
    logits_max_abs_diff: f64,
    first_difference: Option<String>,
    unanswered: Vec<usize>,
    step_cost: Vec<u64>,
    stack_high_water: u32,
    faults: Vec<String>,
    undecodable: usize,
    last_status: Option<Status>,
}

/// Faults by kind, e.g. `FrameDropped(reason 5) x2`.
fn fault_summary(faults: &[FaultCode]) -> Vec<String> {
    let mut counts: std::collections::BTreeMap<String, usize> = Default::default();
    for f in faults {
        let key = match f {
            FaultCode::FrameDropped { reason, .. } => format!("FrameDropped(reason {reason})"),
            FaultCode::SourceStale { source } => format!("SourceStale({source:#06x})"),
            other => format!("{other:?}"),
        };
        *counts.entry(key).or_default() += 1;
    }
    counts
        .into_iter()
        .map(|(k, n)| format!("{k} x{n}"))
        .collect()
}

impl Report {
    #[allow(clippy::too_many_arguments)]
    fn new(
        a: &HilArgs,
        console: &str,
        log: &PollLog,
        host: &[HostStep],
        uplinks: &Uplinks,
        trace: &Trace,
        unanswered: Vec<usize>,
        bytes_sent: usize,
    ) -> Self {
        let mut r = Report {
            board: a.board.machine(),
            footprint: footprint(console),
            icount: a.icount,
            bytes_sent,
            steps_sent: trace.steps,
            target_steps: log.steps.len(),
            host_steps: host.len(),
            frame_mismatches: Vec::new(),
            actions_equal: 0,
            commands_equal: 0,
            uplink_commands_equal: 0,
            logits_bit_identical: 0,
            logits_max_abs_diff: 0.0,
            first_difference: None,
            unanswered,
            step_cost: log.steps.iter().map(|s| s.ns).collect(),
            stack_high_water: log
                .steps
                .iter()
                .map(|s| s.stack_high_water)
                .max()
                .unwrap_or(0),
            faults: fault_summary(&uplinks.faults),
            last_status: uplinks.statuses.last().copied(),
            undecodable: uplinks.undecodable,
        };
        let by_frame: std::collections::BTreeMap<u32, &TargetStep> =
            log.steps.iter().map(|s| (s.frame, s)).collect();
        let uplink_by_frame: std::collections::BTreeMap<u32, &Command> =
            uplinks.commands.iter().map(|c| (c.frame, c)).collect();
        for h in host {
            let Some(t) = by_frame.get(&h.frame) else {
                r.frame_mismatches.push(h.frame);
                continue;
            };
            let action = u8::try_from(h.output.action).unwrap_or(u8::MAX);
            let up = uplink_by_frame.get(&h.frame);
            if up.is_some_and(|c| c.action == action) {
                r.actions_equal += 1;
            }
            let bits = |c: &Command| (c.action, c.v.to_bits(), c.w.to_bits());
            if up.is_some_and(|c| bits(c) == bits(&h.command)) {
                r.commands_equal += 1;
                r.uplink_commands_equal += 1;
            }
            let diff = t
                .logits
                .iter()
                .zip(h.output.logits())
                .map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs())
                .fold(0.0, f64::max);
            r.logits_max_abs_diff = r.logits_max_abs_diff.max(diff);
            if t.logits.iter().map(|v| v.to_bits()).eq(h
                .output
                .logits()
                .iter()
                .map(|v| v.to_bits()))
            {
                r.logits_bit_identical += 1;
            }
            if r.first_difference.is_none() && up.map(|c| bits(c)) != Some(bits(&h.command)) {
                r.first_difference = Some(format!(
                    "frame {}: target command {:?}, host {:?}, logits max abs diff {diff:.3e}",
                    h.frame,
                    up.map(|c| (c.action, c.v, c.w)),
                    (h.command.action, h.command.v, h.command.w)
                ));
            }
        }
        for t in &log.steps {
            if !host.iter().any(|h| h.frame == t.frame) {
                r.frame_mismatches.push(t.frame);
            }
        }
        r
    }

    fn passed(&self) -> bool {
        self.host_steps > 0
            && self.target_steps == self.host_steps
            && self.frame_mismatches.is_empty()
            && self.actions_equal == self.host_steps
            && self.commands_equal == self.host_steps
            && self.unanswered.is_empty()
    }

    fn cost(&self) -> (u64, u64, u64) {
        let mut v = self.step_cost.clone();
        v.sort_unstable();
        let med = v.get(v.len() / 2).copied().unwrap_or(0);
        (
            v.first().copied().unwrap_or(0),
            med,
            v.last().copied().unwrap_or(0),
        )
    }

    fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let pct = |k: usize| 100.0 * k as f64 / self.host_steps.max(1) as f64;
        let _ = writeln!(
            s,
            "board {}, firmware footprint {}",
            self.board, self.footprint
        );
        let _ = writeln!(
            s,
            "{} frames sent ({} link bytes); stepped: {} on the target, {} in the host replay",
            self.steps_sent, self.bytes_sent, self.target_steps, self.host_steps
        );
        let _ = writeln!(
            s,
            "on-target actions equal to the host:           {:>6.2}% ({} of {})",
            pct(self.actions_equal),
            self.actions_equal,
            self.host_steps
        );
        let _ = writeln!(
            s,
            "supervised commands bit-identical to the host: {:>6.2}% ({} of {})",
            pct(self.commands_equal),
            self.commands_equal,
            self.host_steps
        );
        let _ = writeln!(
            s,
            "logits bit-identical: {} of {}; max abs difference {:.3e} (host: AVX2+FMA kernels, target: portable kernels; the sums round in a different order)",
            self.logits_bit_identical, self.host_steps, self.logits_max_abs_diff
        );
        if let Some(d) = &self.first_difference {
            let _ = writeln!(s, "first difference: {d}");
        }
        if !self.frame_mismatches.is_empty() {
            let _ = writeln!(
                s,
                "frames stepped on one side only: {:?}",
                self.frame_mismatches
            );
        }
        if !self.unanswered.is_empty() {
            let _ = writeln!(
                s,
                "frames the firmware never answered: {:?}",
                self.unanswered
            );
        }
        let (lo, med, hi) = self.cost();
        let unit = if self.icount {
            "emulated instructions (QEMU -icount shift=0; not cycles)"
        } else {
            "ns of emulated SysTick time (host-speed dependent; use --icount)"
        };
        let _ = writeln!(
            s,
            "cost of the poll that stepped: min {lo} / median {med} / max {hi} {unit}"
        );
        let _ = writeln!(s, "deepest stack used: {} bytes", self.stack_high_water);
        let _ = writeln!(
            s,
            "uplink faults: {}; undecodable uplink frames: {}",
            if self.faults.is_empty() {
                "none".to_string()
            } else {
                self.faults.join(", ")
            },
            self.undecodable
        );
        if let Some(st) = &self.last_status {
            let _ = writeln!(s, "last status from the firmware: {st:?}");
        }
        let _ = writeln!(
            s,
            "\non-target vs host: {}",
            if self.passed() { "PASS" } else { "FAIL" }
        );
        s
    }

    fn json(&self) -> Value {
        let (lo, med, hi) = self.cost();
        json!({
            "board": self.board, "footprint": self.footprint,
            "frames_sent": self.steps_sent, "bytes_sent": self.bytes_sent,
            "target_steps": self.target_steps, "host_steps": self.host_steps,
            "actions_equal": self.actions_equal, "commands_equal": self.commands_equal,
            "logits_bit_identical": self.logits_bit_identical,
            "logits_max_abs_diff": self.logits_max_abs_diff,
            "frame_mismatches": self.frame_mismatches, "unanswered": self.unanswered,
            "step_cost": {"unit": if self.icount { "instructions" } else { "virtual_ns" }, "min": lo, "median": med, "max": hi},
            "stack_high_water": self.stack_high_water,
            "faults": self.faults, "undecodable": self.undecodable,
            "on_target_pass": self.passed(),
        })
    }
}
