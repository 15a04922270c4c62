//! The soak (issue 26 item 6): one firmware under QEMU (lockstep link) for a set time,
//! sessions one after another (Hello, goal, an episode of frames with odometry, lidar and
//! heartbeats, a Stop), every downlink packet through link-model's faults (drop, corrupt,
//! duplicate, reorder, delay, garbage) and its Gilbert-Elliott line (bursts, bit errors),
//! and model updates streamed over the same faulty link while the old model drives.
//!
//! Checked throughout, from the firmware's own poll log and its uplink: it never exits (a
//! panic or a hard fault exits QEMU, firmware/src/main.rs), every supervised output it logged
//! and every command it sent is inside the supervisor's velocity limits bit for bit, and
//! every change of the output from one 1 ms round to the next is within the acceleration
//! limits in exact arithmetic (the limiter's own rule, firmware-bridge's supervisor/
//! limiter.rs); the sessions complete; each update ends as planned (confirmed, or refused
//! with the old model driving on). The host replay of `hil` does not apply here: a model
//! swap mid-run changes the model the replay would need.

use std::time::{Duration, Instant};

use firmware_bridge::host::{UpdateOutcome, UpdateSender};
use firmware_bridge::supervisor::Limits;
use firmware_bridge::wire::{
    Downlink, FaultCode, FeatureChunk, LinkCounters, Mode, Status, UpdateStage, Uplink,
};
use firmware_bridge::{Faults, ModelId, SupervisorConfig};
use link_model::{FaultRates, LineSpec, Wire as FaultWire};
use policy_core::Model;
use serde_json::{json, Value};

use crate::poll_replay::{PollLog, Supervised};
use crate::qemu::QemuConfig;
use crate::run_error::RunError;
use crate::session::Session;

/// One update the soak sends: its signed metadata, signature and stream (image, then golden
/// trace), and what must come of it.
pub struct UpdatePlan {
    pub name: String,
    pub metadata: Vec<u8>,
    pub signature: Vec<u8>,
    pub payload: Vec<u8>,
    /// The model the Hello names once this update is confirmed.
    pub model_id: ModelId,
    pub expect: UpdateOutcome,
}

pub struct SoakOptions {
    /// The host's time the soak runs for (it runs on, up to `overtime`, until every update
    /// has an outcome and the session under way has ended).
    pub duration: Duration,
    pub overtime: Duration,
    pub frames_per_session: usize,
    pub tokens_per_chunk: usize,
    pub rates: FaultRates,
    pub line: LineSpec,
    pub seed: u64,
    /// Sent in order; the first after `sessions_before_update` sessions, each next that many
    /// sessions after the last one's outcome.
    pub updates: Vec<UpdatePlan>,
    pub sessions_before_update: usize,
    /// How long (the firmware's ms) a frame waits for its answer before it is given up.
    pub step_timeout_ms: u32,
    /// A line on stderr this often (the host's time): where the soak is.
    pub progress: Option<Duration>,
}

/// What one update came to.
#[derive(Clone, Debug)]
pub struct UpdateResult {
    pub name: String,
    pub outcome: Option<UpdateOutcome>,
    pub expected: UpdateOutcome,
    /// The stages reported, each once, in order (the refusals of a chunk at the wrong offset,
    /// which only rewind the stream, are counted in `rewinds`).
    pub stages: Vec<UpdateStage>,
    pub rewinds: u32,
    pub began_ms: u32,
    pub ended_ms: Option<u32>,
    pub resends: u32,
    /// Frames answered in the sessions that began after the outcome (the model in force
    /// drives on).
    pub frames_after: usize,
}

impl UpdateResult {
    /// The planned outcome (a refusal for the planned reason, whatever its detail), and the
    /// model in force answered frames after it.
    pub fn passed(&self) -> bool {
        let as_planned = match (self.outcome, self.expected) {
            (
                Some(UpdateOutcome::Refused { reason: a, .. }),
                UpdateOutcome::Refused { reason: b, .. },
            ) => a == b,
            (o, e) => o == Some(e),
        };
        as_planned && self.frames_after > 0
    }
}

/// Everything the soak saw.
#[derive(Debug, Default)]
pub struct SoakReport {
    pub wall: Duration,
    pub firmware_ms: u32,
    pub sessions_started: usize,
    pub sessions_completed: usize,
    /// Sessions whose Hello had to be sent again after a model swap closed the link.
    pub sessions_reopened: usize,
    pub frames_sent: usize,
    pub frames_answered: usize,
    /// A drop reported while the host still waited for the frame; the firmware mostly
    /// reports a frame with a lost chunk dropped only when the next frame's chunks arrive,
    /// after the host gave up on it (`frames_unanswered`; the firmware's own count is
    /// `counters.frames_dropped`).
    pub frames_dropped: usize,
    /// Given up after `step_timeout_ms` without an answer.
    pub frames_unanswered: usize,
    /// Episodes the policy ended itself with its stop action.
    pub stop_actions: usize,
    pub packets_sent: u64,
    pub bytes_sent: u64,
    /// link-model's per-packet faults: drop, corrupt, duplicate, reorder, delay, garbage.
    pub injected: [u32; 6],
    /// The line's: bits flipped, packets destroyed in a burst.
    pub line_injected: [u64; 2],
    /// The firmware's link counters from its last status.
    pub counters: LinkCounters,
    /// Fault uplinks by kind.
    pub uplink_faults: std::collections::BTreeMap<String, u64>,
    pub commands: usize,
    pub supervised_outputs: usize,
    /// Outputs or commands beyond a limit: where and what.
    pub limit_violations: Vec<String>,
    pub steps_on_target: usize,
    /// The deepest stack the firmware's steps saw (firmware/src/stack.rs), over the whole
    /// run and before the first update's outcome; the meter's window (a stack that deep or
    /// deeper reads as the window) and the first step that read it.
    pub stack_high_water: Option<u32>,
    pub stack_high_water_before_updates: Option<u32>,
    pub stack_meter_capacity: Option<u32>,
    pub stack_saturated_at_ms: Option<u32>,
    pub updates: Vec<UpdateResult>,
    /// Why the run ended early (QEMU exited: a panic or a fault), with its console.
    pub aborted: Option<String>,
    pub panics: usize,
    pub console: String,
}

impl SoakReport {
    /// Every check: no exit, no panic, no limit crossed, sessions completed, every update as
    /// planned with the model in force driving after it.
    pub fn failures(&self) -> Vec<String> {
        let mut f = Vec::new();
        if let Some(a) = &self.aborted {
            f.push(format!("the run ended early: {a}"));
        }
        if self.panics > 0 {
            f.push(format!(
                "{} panic or fault lines on the console",
                self.panics
            ));
        }
        if !self.limit_violations.is_empty() {
            f.push(format!(
                "{} outputs beyond the limits, the first: {}",
                self.limit_violations.len(),
                self.limit_violations[0]
            ));
        }
        if self.sessions_completed == 0 {
            f.push("no session completed".into());
        }
        if self.steps_on_target == 0 || self.frames_answered == 0 {
            f.push("no frame was stepped".into());
        }
        for u in &self.updates {
            if !u.passed() {
                f.push(format!(
                    "update {}: {:?}, expected {:?}, {} frames answered after it",
                    u.name, u.outcome, u.expected, u.frames_after
                ));
            }
        }
        f
    }

    pub fn json(&self) -> Value {
        let kinds = [
            "drop",
            "corrupt",
            "duplicate",
            "reorder",
            "delay",
            "garbage",
        ];
        let injected: serde_json::Map<String, Value> = kinds
            .iter()
            .zip(self.injected)
            .map(|(k, n)| (k.to_string(), json!(n)))
            .chain([
                (
                    "line_bits_flipped".to_string(),
                    json!(self.line_injected[0]),
                ),
                ("burst_packets".to_string(), json!(self.line_injected[1])),
            ])
            .collect();
        let c = &self.counters;
        json!({
            "passed": self.failures().is_empty(),
            "failures": self.failures(),
            "wall_s": self.wall.as_secs_f64(),
            "firmware_s": f64::from(self.firmware_ms) / 1000.0,
            "sessions": {
                "started": self.sessions_started,
                "completed": self.sessions_completed,
                "reopened_after_swap": self.sessions_reopened,
            },
            "frames": {
                "sent": self.frames_sent,
                "answered": self.frames_answered,
                "dropped": self.frames_dropped,
                "unanswered": self.frames_unanswered,
                "stepped_on_target": self.steps_on_target,
                "episodes_ended_by_stop_action": self.stop_actions,
            },
            "downlink": {"packets": self.packets_sent, "bytes": self.bytes_sent},
            "faults_injected": injected,
            "firmware_link_counters": {
                "packets_ok": c.packets_ok,
                "framing_errors": c.framing_errors,
                "crc_errors": c.crc_errors,
                "malformed": c.malformed,
                "stale_or_duplicate": c.stale_or_duplicate,
                "lost": c.lost,
                "refused_before_hello": c.refused_before_hello,
                "frames_stepped": c.frames_stepped,
                "frames_dropped": c.frames_dropped,
                "decisions_missed": c.decisions_missed,
            },
            "uplink_faults": self.uplink_faults,
            "limits": {
                "commands_checked": self.commands,
                "supervised_outputs_checked": self.supervised_outputs,
                "violations": self.limit_violations.len(),
                "first_violations": self.limit_violations.iter().take(5).collect::<Vec<_>>(),
            },
            "stack": {
                "high_water_bytes": self.stack_high_water,
                "high_water_before_the_first_update_ended": self.stack_high_water_before_updates,
                "meter_window_bytes": self.stack_meter_capacity,
                "window_reached_at_ms": self.stack_saturated_at_ms,
            },
            "updates": self.updates.iter().map(|u| json!({
                "name": u.name,
                "outcome": format!("{:?}", u.outcome),
                "expected": format!("{:?}", u.expected),
                "stages": u.stages.iter().map(|s| format!("{s:?}")).collect::<Vec<_>>(),
                "rewinds_after_a_lost_chunk": u.rewinds,
                "began_ms": u.began_ms,
                "ended_ms": u.ended_ms,
                "resends": u.resends,
                "frames_answered_after": u.frames_after,
                "passed": u.passed(),
            })).collect::<Vec<_>>(),
            "panics": self.panics,
            "aborted": self.aborted,
        })
    }
}

/// Whether `|to - from| <= max` in exact arithmetic (the limiter's own test: TwoSum gives
/// the f64 difference's rounding error).
fn change_within(from: f32, to: f32, max: f64) -> bool {
    let (a, b) = (f64::from(to), -f64::from(from));
    let s = a + b;
    let a_part = s - b;
    let e = (a - a_part) + (b - (s - a_part));
    let (s, e) = if s < 0.0 { (-s, -e) } else { (s, e) };
    s < max || (s == max && e <= 0.0)
}

/// The velocity limits, bit for bit.
fn velocity_ok(l: &Limits, v: f32, w: f32) -> bool {
    v.is_finite() && w.is_finite() && v <= l.v_max && v >= -l.v_reverse_max && w.abs() <= l.w_max
}

/// The change of one axis in one round (1 ms) from `a` to `b`: moving away from zero is
/// bounded by `accel`, anything else by `decel` (the limiter picks by its target; the output
/// lies between the last one and the target, so the direction of the change names it).
fn axis_ok(a: f32, b: f32, accel: f32, decel: f32) -> bool {
    let speeding_up = b.abs() > a.abs() && a * b >= 0.0;
    let rate = if speeding_up { accel } else { decel };
    let dt = firmware_bridge::Duration::from_millis(1).as_secs_f32();
    change_within(a, b, f64::from(rate) * f64::from(dt))
}

/// Every supervised output in the log against the limits: the velocity bounds, and each
/// round's change from the round before (outputs are logged when they change, so an entry's
/// predecessor held until the round before it).
fn check_outputs(l: &Limits, log: &[Supervised], out: &mut Vec<String>) {
    let mut prev: Option<&Supervised> = None;
    for s in log {
        if !velocity_ok(l, s.v, s.w) {
            out.push(format!(
                "{} ms: v={} w={} beyond the velocity limits",
                s.ms, s.v, s.w
            ));
        }
        let (a, b) = prev.map_or((0.0, 0.0), |p| (p.v, p.w));
        if !axis_ok(a, s.v, l.v_accel, l.v_decel) || !axis_ok(b, s.w, l.w_accel, l.w_decel) {
            out.push(format!(
                "{} ms: v {a}->{} w {b}->{} in one round, beyond the acceleration limits",
                s.ms, s.v, s.w
            ));
        }
        prev = Some(s);
    }
}

fn fault_kind(f: &FaultCode) -> &'static str {
    match f {
        FaultCode::SchemaMismatch { .. } => "schema_mismatch",
        FaultCode::ModelMismatch { .. } => "model_mismatch",
        FaultCode::FrameDropped { .. } => "frame_dropped",
        FaultCode::SourceStale { .. } => "source_stale",
        FaultCode::ModelInvalid { .. } => "model_invalid",
        FaultCode::DecisionMissed { .. } => "decision_missed",
        #[allow(unreachable_patterns)]
        _ => "other",
    }
}

/// Where the session under way is.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    Hello,
    Goal,
    Frames,
    Stopping,
    Rest { since: u32 },
}

/// Resend period of Hello, Goal and Stop until the status reports them, in the firmware's ms.
const RESEND_MS: u32 = 300;
const KEEPALIVE_MS: u32 = 100;
/// Between sessions: long enough for the wheels to stop and a verified image to confirm.
const REST_MS: u32 = 1000;
/// The longest a rest waits for a verified image to be confirmed.
const REST_MAX_MS: u32 = 15_000;
/// A silence this long (the firmware's ms) while an update is under way: begin it again.
const UPDATE_SILENCE_MS: u32 = 1000;
/// The update's share of the line (921600 baud, 92 bytes a ms): a third, so frames and the
/// watchdog's inputs never queue behind it; and the most it may save up.
const UPDATE_BYTES_PER_MS: i64 = 30;
const UPDATE_BURST_BYTES: i64 = 4096;
const UPDATE_CHUNK: usize = 1024;

/// The faulty downlink: every packet through link-model, counted.
struct Down {
    wire: FaultWire,
    packets: u64,
    bytes: u64,
}

impl Down {
    fn put(&mut self, packet: &[u8]) {
        self.packets += 1;
        self.wire.send(packet);
    }

    /// Whatever has arrived at the wire's far end, into the session.
    fn flush(&mut self, s: &mut Session, now: u32) -> Result<(), RunError> {
        self.wire.clock(u64::from(now));
        if !self.wire.bytes.is_empty() {
            let b = std::mem::take(&mut self.wire.bytes);
            self.bytes += b.len() as u64;
            s.send(&b)?;
        }
        // Nothing replays these bytes: do not keep them.
        s.sent.clear();
        Ok(())
    }
}

/// Odometry, a clear scan and a heartbeat, each its own packet through the faults.
fn keepalive(s: &mut Session, down: &mut Down, odom: [f32; 5]) -> Result<(), RunError> {
    let now = s.ms();
    let scan = s.scan();
    for p in [
        s.host.odometry(odom)?,
        s.host.lidar(scan)?,
        s.host.heartbeat(now)?,
    ] {
        down.put(&p);
    }
    Ok(())
}

/// Runs the soak against the firmware QEMU runs as `cfg` says (`model` is the blob it boots
/// with: its id opens the first sessions, its shape sizes the frames).
pub fn soak(
    cfg: &QemuConfig<'_>,
    model: &Model<'_>,
    opts: &SoakOptions,
) -> Result<SoakReport, RunError> {
    let started = Instant::now();
    let c = *model.config();
    let frames: Vec<Vec<u8>> = (0..8u64)
        .map(|k| {
            seeded::random_frame(&c, opts.seed ^ (0xF00D + k))
                .into_iter()
                .flat_map(|v| half::f16::from_f32(v).to_le_bytes())
                .collect()
        })
        .collect();
    let limits = SupervisorConfig::default().limits;
    let mut r = SoakReport {
        sessions_started: 1,
        ..SoakReport::default()
    };
    let mut s = Session::start(cfg, Duration::from_secs(60))?;
    let mut down = Down {
        wire: FaultWire::with_line(opts.rates, Some(opts.line), opts.seed),
        packets: 0,
        bytes: 0,
    };
    let mut model_id = ModelId::of_model(model);
    let mut session = 1u32;
    let mut episode = 1u32;
    let mut phase = Phase::Hello;
    let mut last_sent = 0u32;
    let mut last_keepalive = 0u32;
    let mut status: Option<Status> = None;
    // The frame waited for: (index in the session, frame id, since); the next frame's time.
    let mut waiting: Option<(u32, u32)> = None;
    let mut frame_id = 0u32;
    let mut in_session = 0usize;
    let mut send_at = 0u32;
    // Updates: the next to send, the one under way, and when its controller last spoke.
    let mut next_update = 0usize;
    let mut update_after = opts.sessions_before_update;
    let mut active: Option<(UpdateSender<'_>, u32)> = None;
    let mut odom = [0.0f32; 5];
    s.send(&[0])?;
    let mut last_progress = Instant::now();
    // The update's bytes it may send now, and when that was reckoned.
    let (mut budget, mut budget_at) = (0i64, 0u32);
    loop {
        let new = match s.tick() {
            Ok(new) => new,
            Err(e) => {
                r.aborted = Some(e.to_string());
                break;
            }
        };
        let now = s.ms();
        for m in &new {
            match m {
                Uplink::Status(st) => status = Some(*st),
                Uplink::Command(cmd) => {
                    r.commands += 1;
                    if !velocity_ok(&limits, cmd.v, cmd.w) {
                        r.limit_violations.push(format!(
                            "{now} ms: command for frame {} v={} w={}",
                            cmd.frame, cmd.v, cmd.w
                        ));
                    }
                    if cmd.action != u8::MAX && waiting.is_some_and(|(f, _)| f == cmd.frame) {
                        waiting = None;
                        r.frames_answered += 1;
                        for u in r.updates.iter_mut().filter(|u| u.ended_ms.is_some()) {
                            u.frames_after += 1;
                        }
                        send_at = now + crate::NEXT_FRAME_AFTER_MS;
                    }
                }
                Uplink::Fault(f) => {
                    *r.uplink_faults.entry(fault_kind(f).into()).or_default() += 1;
                    if let FaultCode::FrameDropped { frame, .. } = f {
                        if waiting.is_some_and(|(w, _)| w == *frame) {
                            waiting = None;
                            r.frames_dropped += 1;
                            send_at = now + crate::NEXT_FRAME_AFTER_MS;
                        }
                    }
                }
                Uplink::Update(rep) => {
                    if let (Some((sender, heard)), Some(u)) =
                        (active.as_mut(), r.updates.last_mut())
                    {
                        *heard = now;
                        let outcome = sender.on_report(rep);
                        if let Ok((stage, _)) = rep.decoded() {
                            if stage == UpdateStage::Refused && outcome.is_none() {
                                u.rewinds += 1;
                            } else if !u.stages.contains(&stage) {
                                u.stages.push(stage);
                            }
                        }
                        if let Some(o) = outcome {
                            u.outcome = Some(o);
                            u.ended_ms = Some(now);
                            if let UpdateOutcome::Confirmed { .. } = o {
                                model_id = opts.updates[next_update - 1].model_id;
                            }
                        }
                    }
                }
                Uplink::Challenge(_) => {}
            }
        }
        if r.updates.last().is_some_and(|u| u.outcome.is_some()) && active.is_some() {
            active = None;
            update_after = r.sessions_completed + opts.sessions_before_update;
        }
        // A model swap closes the link until a Hello names the new model: open again.
        let closed =
            status.is_some_and(|st| st.session != session || st.faults & Faults::LINK_CLOSED != 0);
        if matches!(phase, Phase::Goal | Phase::Frames) && closed {
            r.sessions_reopened += 1;
            if waiting.take().is_some() {
                r.frames_unanswered += 1;
            }
            session += 1;
            phase = Phase::Hello;
        }
        match phase {
            Phase::Hello => {
                if status.is_some_and(|st| st.session == session) && !closed && last_sent != 0 {
                    phase = Phase::Goal;
                    last_sent = 0;
                } else if last_sent == 0 || now.saturating_sub(last_sent) >= RESEND_MS {
                    let p = s.host.hello(session, model_id)?;
                    down.put(&p);
                    last_sent = now.max(1);
                }
            }
            Phase::Goal => {
                let running = status
                    .is_some_and(|st| st.episode == episode && st.mode == Mode::Running.code());
                if running {
                    phase = Phase::Frames;
                    in_session = 0;
                    send_at = now;
                } else if last_sent == 0 || now.saturating_sub(last_sent) >= RESEND_MS {
                    let p = s.host.goal(episode, 3.0, 0.3)?;
                    down.put(&p);
                    last_sent = now.max(1);
                }
            }
            Phase::Frames => {
                if let Some((_, since)) = waiting {
                    if now.saturating_sub(since) >= opts.step_timeout_ms {
                        waiting = None;
                        r.frames_unanswered += 1;
                        send_at = now;
                    }
                }
                let stopped = status
                    .is_some_and(|st| st.episode == episode && st.mode == Mode::Stopped.code());
                if waiting.is_none() && stopped {
                    r.stop_actions += 1;
                    phase = Phase::Stopping;
                    last_sent = 0;
                } else if waiting.is_none() && in_session >= opts.frames_per_session {
                    phase = Phase::Stopping;
                    last_sent = 0;
                } else if waiting.is_none() && now >= send_at {
                    let features = &frames[frame_id as usize % frames.len()];
                    odom = [0.05 * in_session as f32, 0.0, 0.0, 0.2, 0.0];
                    keepalive(&mut s, &mut down, odom)?;
                    let chunk_bytes = 2 * c.embed_dim * opts.tokens_per_chunk.max(1);
                    let count = features.len().div_ceil(chunk_bytes) as u16;
                    for (index, data) in (0..count).zip(features.chunks(chunk_bytes)) {
                        if index > 0 && index % 2 == 0 {
                            keepalive(&mut s, &mut down, odom)?;
                        }
                        let chunk = FeatureChunk {
                            frame: frame_id,
                            index,
                            count,
                            data,
                        };
                        let p = s.host.send(&Downlink::FeatureChunk(chunk))?;
                        down.put(&p);
                    }
                    waiting = Some((frame_id, now));
                    frame_id += 1;
                    in_session += 1;
                    r.frames_sent += 1;
                    last_keepalive = now;
                }
            }
            Phase::Stopping => {
                if status.is_some_and(|st| st.mode != Mode::Running.code()) && last_sent != 0 {
                    r.sessions_completed += 1;
                    phase = Phase::Rest { since: now };
                } else if last_sent == 0 || now.saturating_sub(last_sent) >= RESEND_MS {
                    let p = s.host.stop(episode)?;
                    down.put(&p);
                    last_sent = now.max(1);
                }
            }
            Phase::Rest { since } => {
                let confirming = active.as_ref().is_some_and(|(u, _)| {
                    matches!(
                        u.stage(),
                        Some(UpdateStage::Verified | UpdateStage::TracePassed)
                    )
                });
                let rested = now.saturating_sub(since);
                if rested >= REST_MS && (!confirming || rested >= REST_MAX_MS) {
                    let over = started.elapsed() >= opts.duration;
                    // Every update sent and answered, and a session driven since the last.
                    let updates_done = next_update >= opts.updates.len()
                        && active.is_none()
                        && r.sessions_completed >= update_after;
                    if (over && updates_done) || started.elapsed() >= opts.duration + opts.overtime
                    {
                        break;
                    }
                    session += 1;
                    episode += 1;
                    r.sessions_started += 1;
                    phase = Phase::Hello;
                    last_sent = 0;
                }
            }
        }
        // The watchdog's inputs, whatever the phase (a frame sent brings its own).
        if now.saturating_sub(last_keepalive) >= KEEPALIVE_MS {
            keepalive(&mut s, &mut down, odom)?;
            last_keepalive = now;
        }
        // The next update, once its session count has come.
        if active.is_none()
            && next_update < opts.updates.len()
            && r.sessions_completed >= update_after
        {
            let plan = &opts.updates[next_update];
            next_update += 1;
            let sender = UpdateSender::new(&plan.metadata, &plan.signature, &plan.payload)
                .with_chunk(UPDATE_CHUNK)
                .with_window(2);
            (budget, budget_at) = (0, now);
            active = Some((sender, now));
            r.updates.push(UpdateResult {
                name: plan.name.clone(),
                outcome: None,
                expected: plan.expect,
                stages: Vec::new(),
                rewinds: 0,
                began_ms: now,
                ended_ms: None,
                resends: 0,
                frames_after: 0,
            });
        }
        if let Some((sender, heard)) = active.as_mut() {
            if now.saturating_sub(*heard) >= UPDATE_SILENCE_MS {
                sender.resend();
                *heard = now;
                if let Some(u) = r.updates.last_mut() {
                    u.resends += 1;
                }
            }
            budget = (budget + i64::from(now.saturating_sub(budget_at)) * UPDATE_BYTES_PER_MS)
                .min(UPDATE_BURST_BYTES);
            budget_at = now;
            if budget > 0 {
                for p in sender.packets(&mut s.host)? {
                    budget -= p.len() as i64;
                    down.put(&p);
                }
            }
        }
        down.flush(&mut s, now)?;
        r.firmware_ms = now;
        if let Some(every) = opts.progress {
            if last_progress.elapsed() >= every {
                last_progress = Instant::now();
                eprintln!(
                    "soak {:.0} s: firmware {} ms, {:?}, session {session} (completed {}), frames {} sent {} answered {} dropped {} unanswered, update {:?} acked {:?}, status {:?}",
                    started.elapsed().as_secs_f64(),
                    now,
                    phase,
                    r.sessions_completed,
                    r.frames_sent,
                    r.frames_answered,
                    r.frames_dropped,
                    r.frames_unanswered,
                    r.updates.last().map(|u| (&u.name, u.stages.last(), u.outcome)),
                    active.as_ref().map(|(u, _)| (u.acked(), u.total())),
                    status.map(|st| (st.mode, st.session, st.episode, st.faults)),
                );
            }
        }
    }
    let log_bytes = s.qemu.stop();
    r.console = s.qemu.console();
    r.wall = started.elapsed();
    r.packets_sent = down.packets;
    r.bytes_sent = down.bytes;
    r.injected = down.wire.injected();
    r.line_injected = down.wire.line_injected();
    r.counters = status.map(|st| st.counters).unwrap_or_default();
    r.panics = r
        .console
        .lines()
        .filter(|l| l.starts_with("panic") || l.starts_with("hard fault"))
        .count();
    let log = PollLog::parse(&log_bytes)?;
    r.steps_on_target = log.steps.len();
    r.stack_high_water = log.steps.iter().map(|s| s.stack_high_water).max();
    let first_end = r
        .updates
        .iter()
        .find_map(|u| u.ended_ms)
        .unwrap_or(u32::MAX);
    r.stack_high_water_before_updates = log
        .steps
        .iter()
        .filter(|s| s.ms < first_end)
        .map(|s| s.stack_high_water)
        .max();
    // The boot's footprint line: `... stack_capacity=N`.
    r.stack_meter_capacity = r
        .console
        .split_whitespace()
        .find_map(|kv| kv.strip_prefix("stack_capacity="))
        .and_then(|n| n.parse().ok());
    r.stack_saturated_at_ms = r.stack_meter_capacity.and_then(|cap| {
        log.steps
            .iter()
            .find(|s| s.stack_high_water >= cap)
            .map(|s| s.ms)
    });
    r.supervised_outputs = log.supervised.len();
    check_outputs(&limits, &log.supervised, &mut r.limit_violations);
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn out(ms: u32, v: f32, w: f32) -> Supervised {
        Supervised {
            ms,
            v,
            w,
            faults: 0,
        }
    }

    #[test]
    fn the_limits_check_passes_the_limiters_own_ramps_and_catches_a_jump_or_an_overspeed() {
        let l = Limits::default();
        let mut limiter = firmware_bridge::supervisor::Limiter::new(l);
        let mut log: Vec<Supervised> = Vec::new();
        for ms in 0..3000u32 {
            // Full speed ahead turning left, then a stop turning right, then reverse asked.
            let target = match ms {
                0..1000 => (1.0, 4.0),
                1000..2000 => (0.0, -4.0),
                _ => (-1.0, 0.5),
            };
            let (v, w) = limiter.step(target, firmware_bridge::Instant::from_millis(ms.into()));
            if log.last().is_none_or(|p| p.v != v || p.w != w) {
                log.push(out(ms, v, w));
            }
        }
        let mut bad = Vec::new();
        check_outputs(&l, &log, &mut bad);
        assert!(bad.is_empty(), "{bad:?}");
        assert!(
            log.len() > 100,
            "the ramps changed the output {} times",
            log.len()
        );
        // One round from standstill to full speed.
        let last = log.last().map_or(0, |s| s.ms);
        log.push(out(last + 1, l.v_max, 0.0));
        check_outputs(&l, &log, &mut bad);
        assert_eq!(bad.len(), 1, "{bad:?}");
        assert!(!velocity_ok(&l, l.v_max.next_up(), 0.0));
        assert!(
            !velocity_ok(&l, -f32::MIN_POSITIVE, 0.0),
            "the policy never reverses"
        );
        assert!(!velocity_ok(&l, 0.0, f32::NAN));
        assert!(velocity_ok(&l, l.v_max, -l.w_max));
    }

    #[test]
    fn an_update_passes_only_as_planned_and_with_frames_driven_after_it() {
        use firmware_bridge::wire::UpdateRefusal as R;
        let refused = |reason, detail| Some(UpdateOutcome::Refused { reason, detail });
        let mut u = UpdateResult {
            name: "u".into(),
            outcome: refused(R::TraceActionDiffers, 1),
            expected: UpdateOutcome::Refused {
                reason: R::TraceActionDiffers,
                detail: 0,
            },
            stages: Vec::new(),
            rewinds: 0,
            began_ms: 0,
            ended_ms: Some(1),
            resends: 0,
            frames_after: 0,
        };
        assert!(!u.passed(), "no frame driven after the refusal");
        u.frames_after = 1;
        assert!(u.passed(), "the refusal's detail (the step) is not planned");
        u.outcome = refused(R::Rollback, 0);
        assert!(!u.passed(), "refused for another reason");
        u.expected = UpdateOutcome::Confirmed { counter: 1 };
        u.outcome = Some(UpdateOutcome::Confirmed { counter: 2 });
        assert!(!u.passed(), "another counter");
        u.outcome = Some(UpdateOutcome::Confirmed { counter: 1 });
        assert!(u.passed());
        u.outcome = None;
        assert!(!u.passed(), "no outcome");
    }
}
