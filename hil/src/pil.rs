//! Processor in the loop (`policy-tools drive --sim --board`): navsim's plant on the host, the
//! controller firmware under QEMU deciding, and the plant's wheels moved by what the firmware
//! outputs. The runtime core a ROS 2 node would call: one episode per [`run_episode`], the
//! sensors in, the wheel command out, the uplinks counted.
//!
//! Per physics tick `k` (30 Hz, plant time `t_k`), in the firmware's milliseconds from the
//! round `s0` the schedule starts at (the first after the Hello was answered): at round `s0 + floor(t_k)` the host sends the tick's
//! odometry, heartbeat, lidar summary and (at the lidar's 10 Hz) the agent's scan, which
//! arrive from the next round on at the line's 921600 baud; at round `s0 + floor(t_k+1)`
//! it reads from the firmware's poll log (UART1, every change logged with its round) the
//! supervised wheel command in force at the end of the tick, steps the plant over the tick
//! with it, and sends the next tick's sensors. The in-process 30 Hz path's controller (sim's
//! `deployed`), polled once a tick, ramps its limiter a whole tick at once, the ramp towards a
//! new target included; the firmware's ramps every millisecond from the round its step is
//! handed back, so the two part in their outputs' last bits from the first tick on (README,
//! `drive`). The firmware's `Command` uplink goes up once
//! per decision with the command of that millisecond, the first step of the limiter's ramp
//! to the new target, so it names the decision (its frame, its action: the stop that ends an
//! episode) while the poll log carries what the wheels get every millisecond after it.
//!
//! The goal goes out [`GOAL_LEAD_MS`] after `s0`, first in tick 0's burst: the decision clock
//! starts where it arrives, so every decision falls after its tick's sensors have arrived.
//! [`run_episode_emulated`] runs the same schedule against the firmware's rounds emulated on
//! the host (emulated.rs), which gives the firmware's episodes without QEMU.
//!
//! On the lockstep link (QEMU under `-icount shift=0,sleep=off`) the host answers each round
//! for exactly the rounds up to its next act, so the episode is a function of the seed alone:
//! the same on any machine, however fast. Over the pty (`Transport::Serial`) the same
//! schedule runs on the controller's clock as its statuses give it ([`StatusClock`]; QEMU
//! under `-icount shift=0` with its idle time the host's, so the firmware's time is the
//! host's, less what emulating its instructions costs beyond one ns each) with the goal
//! [`GOAL_LEAD_SERIAL_MS`] in: the agent's rate is kept, the run is not deterministic (which
//! round a byte lands in depends on the machine's load), and the plant steps with the latest
//! output the poll log holds.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use firmware_bridge::host::LinkHost;
use firmware_bridge::supervisor::{Faults, SupervisorConfig, Zones};
use firmware_bridge::wire::{Command, Mode, Odometry, Status};
use firmware_bridge::ModelId;
use policy_core::{Model, Projector};
use sim::agent_scan::agent_scan_mm;
use sim::config::{PHYSICS_HZ, TICKS_PER_STEP};
use sim::deployed::Stages;
use sim::plant::Plant;
use sim::reference::Ending;

use crate::emulated::{Buffers, Emulated, STATUS_EVERY_MS};
use crate::error::HilError;
use crate::poll_replay::PollLog;
use crate::qemu::{Board, QemuConfig, Transport};
use crate::run_error::RunError;
use crate::session::Session;

/// How long (the target's ms) an interrupted episode waits for a status showing its Stop: the
/// in-process path's wait (sim's, which counts it in ticks), one constant for both.
pub use sim::deployed::STOP_WAIT_MS;

/// The session and episode ids the host opens (one session per episode: a fresh firmware, as
/// the in-process path makes a fresh controller).
const SESSION: u32 = 1;
const EPISODE: u32 = 1;

/// How long after the schedule's origin `s0` (tick 0's round) the host sends the goal, with tick
/// 0's sensors after it. The decision clock starts where the goal arrives, so decision `j` is
/// due `GOAL_LEAD_MS` + 1 ms after the round tick `10 j`'s sensors go out at: after they
/// arrived (a scan tick's ~250 bytes take 3 rounds at 921600 baud), as the in-process
/// controller takes the tick's scan and odometry in the poll that decides. With the goal at
/// the origin, every third decision (a tick that is also a scan tick: 30 j) stepped on the
/// scan of 100 ms before, and the trajectories parted at the fourth decision.
const GOAL_LEAD_MS: u32 = 4;

/// [`GOAL_LEAD_MS`] over the pty: QEMU's UART takes a scan tick's ~250 bytes into the firmware
/// at ~22 KB/s, in 11-12 ms (up to ~35 under load; the poll log's rounds), and an odometry
/// tick's ~46 in 3-5 ms. A decision due 25 ms into its tick (`GOAL_LEAD_SERIAL_MS` + 1, the
/// goal's line time) finds that tick's scan arrived and the next tick's odometry (sent 33 ms
/// into it) not yet, as in lockstep; with the lockstep lead every third decision stepped on
/// the scan of 100 ms before.
const GOAL_LEAD_SERIAL_MS: u32 = 24;

/// The firmware to run and how to reach it.
pub struct PilConfig<'a> {
    pub qemu: &'a Path,
    pub board: Board,
    pub firmware: &'a Path,
    /// `Lockstep` (deterministic) or `Serial` (QEMU's pty through the serial-port code).
    pub link: Transport,
    pub baud: u32,
    /// The lidar blob, placed in the board's large memory by QEMU's loader.
    pub blob: &'a [u8],
    /// The simulated robot's lidar zones, for the firmware's supervisor.
    pub zones: Zones,
    /// How long (host time) the host waits for the firmware before giving up.
    pub stall_timeout: Duration,
}

/// What one episode on the firmware did.
#[derive(Clone, Debug)]
pub struct PilEpisode {
    pub ending: Ending,
    /// The host's stage times (round trip: an observation's send to its `Command` uplink).
    pub stages: Stages,
    /// Packets from the firmware that did not decode.
    pub undecodable: u64,
    /// The episode's length in the firmware's ms, and in the host's time.
    pub firmware_ms: u32,
    pub wall: Duration,
    /// Ctrl-C (the `stop` flag) ended the episode early.
    pub interrupted: bool,
    /// Interrupted: the ms (the target's) from the host's `Stop` to a status showing the
    /// controller stopped; `None` if none did within [`STOP_WAIT_MS`].
    pub stop_confirmed: Option<u32>,
    /// The polar goal sent, and the firmware's decisions with what they stepped on (for a
    /// recording, and `policy-tools replay`).
    pub goal: (f32, f32),
    pub decisions: Vec<PilDecision>,
}

/// A decision the firmware's `Command` uplink reported, with the scan and the odometry
/// reading (by its seq) the host had sent it.
#[derive(Clone, Debug)]
pub struct PilDecision {
    /// Plant time (ms) of the tick the uplink was read at.
    pub t_ms: u32,
    pub frame: u32,
    pub action: u8,
    pub odometry: Option<Odometry>,
    pub scan_mm: Vec<u16>,
}

/// What the status line shows while an episode runs.
pub struct Live {
    pub tick: u64,
    pub decisions: u64,
    pub firmware_ms: u32,
    pub v: f32,
    pub w: f32,
    pub faults: u16,
}

/// The poll log read as QEMU writes it: the supervised outputs (`C` records) in order, the
/// other records skipped, a record cut short kept for the next read.
#[derive(Default)]
struct LogTail {
    read: u64,
    pending: Vec<u8>,
    outputs: VecDeque<(u32, f32, f32, u16)>,
    current: (f32, f32, u16),
}

impl LogTail {
    fn feed(&mut self, bytes: &[u8]) -> Result<(), HilError> {
        self.read += bytes.len() as u64;
        self.pending.extend_from_slice(bytes);
        let (log, whole) = PollLog::parse_whole(&self.pending)?;
        self.outputs
            .extend(log.supervised.iter().map(|s| (s.ms, s.v, s.w, s.faults)));
        self.pending.drain(..whole);
        Ok(())
    }

    /// The supervised output in force at the end of the firmware's round `ms`.
    fn output_at(&mut self, ms: u32) -> (f32, f32, u16) {
        while let Some(&(t, v, w, f)) = self.outputs.front() {
            if t > ms {
                break;
            }
            self.current = (v, w, f);
            self.outputs.pop_front();
        }
        self.current
    }
}

/// What the episode's schedule drives: the firmware under QEMU ([`run_episode`]), or its
/// rounds emulated on the host ([`run_episode_emulated`], emulated.rs).
pub(crate) trait Target {
    /// The round the host acts at: the firmware's, or (over the pty) the host's ms.
    fn ms(&self) -> u32;
    fn host(&mut self) -> &mut LinkHost;
    fn send(&mut self, bytes: &[u8]) -> Result<(), RunError>;
    /// Runs the rounds before `ms` (answered for exactly those in lockstep).
    fn advance_to(&mut self, ms: u32) -> Result<(), RunError>;
    /// The `Command` uplinks so far.
    fn commands(&self) -> &[Command];
    /// The `Status` uplinks so far.
    fn statuses(&self) -> &[Status];
    /// The supervised output in force at the end of round `ms` (`u32::MAX`: the latest).
    fn output_at(&mut self, ms: u32) -> Result<(f32, f32, u16), RunError>;
    /// Uplinks: commands, statuses, faults, and packets that did not decode.
    fn counts(&self) -> (u64, u64, u64, u64);
}

/// The controller's clock as the host sees it over a byte pipe: a status goes up at every
/// 100th of its milliseconds (firmware/src/session.rs), so the statuses counted are its time in
/// steps of 100 ms, and between two the host's clock interpolates, never past the next one.
/// Under QEMU without `-icount` the firmware's millisecond is a SysTick interrupt, and a loaded
/// host that runs the emulator late merges several into one; under `-icount shift=0` (what
/// the PIL runs) its time stands still for what emulating an instruction costs beyond 1 ns.
/// Either way that clock falls behind the host's (10-20 % and more while other builds ran
/// here), and a plant stepped on the host's clock saw the controller decide at 2.7-2.8 Hz
/// instead of 3 (1.6 Hz under a heavier load). On this clock the plant moves as the
/// controller's time does, the agent's rate kept; what the emulator loses shows as the run's
/// real-time ratio instead. On a board both clocks are crystals, equal to a few ppm.
struct StatusClock {
    /// Statuses counted when the clock started, and so far.
    base: usize,
    seen: usize,
    /// When the last one came (the host's clock).
    at: Instant,
}

impl StatusClock {
    fn new(statuses: usize) -> Self {
        StatusClock {
            base: statuses,
            seen: statuses,
            at: Instant::now(),
        }
    }

    /// The controller's ms since the clock started: monotonic (a status come early moves it
    /// on; none coming holds it at the next one's).
    fn ms(&self) -> u32 {
        self.ms_at(Instant::now())
    }

    fn ms_at(&self, now: Instant) -> u32 {
        let since = now.saturating_duration_since(self.at).as_millis();
        let since = since.min(u128::from(STATUS_EVERY_MS)) as u32;
        ((self.seen - self.base) as u32).saturating_mul(STATUS_EVERY_MS) + since
    }

    /// `statuses` counted so far (the session's count), at `now`.
    fn saw_at(&mut self, statuses: usize, now: Instant) {
        if statuses > self.seen {
            self.seen = statuses;
            self.at = now;
        }
    }
}

/// The firmware under QEMU and its poll log; over the pty, the controller's clock.
struct Qemu {
    s: Session,
    tail: LogTail,
    clock: Option<StatusClock>,
}

impl Target for Qemu {
    fn ms(&self) -> u32 {
        match &self.clock {
            Some(c) => c.ms(),
            None => self.s.ms(),
        }
    }

    fn host(&mut self) -> &mut LinkHost {
        &mut self.s.host
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), RunError> {
        self.s.send(bytes)
    }

    fn advance_to(&mut self, ms: u32) -> Result<(), RunError> {
        let Some(clock) = self.clock.as_mut() else {
            while self.s.ms() < ms {
                self.s.rounds = u16::try_from(ms - self.s.ms()).unwrap_or(64).clamp(1, 64);
                self.s.tick()?;
            }
            return Ok(());
        };
        while clock.ms() < ms {
            // Woken by the next uplink or at the moment itself, whichever comes first.
            let wait = u64::from(ms - clock.ms()).clamp(1, 20);
            self.s.tick_within(Duration::from_millis(wait))?;
            clock.saw_at(self.s.uplinks.statuses.len(), Instant::now());
            if clock.at.elapsed() > self.s.stall_timeout {
                return Err(HilError::NoStatus {
                    seconds: self.s.stall_timeout.as_secs(),
                    console: self.s.qemu.console(),
                }
                .into());
            }
        }
        Ok(())
    }

    fn commands(&self) -> &[Command] {
        &self.s.uplinks.commands
    }

    fn statuses(&self) -> &[Status] {
        &self.s.uplinks.statuses
    }

    fn output_at(&mut self, ms: u32) -> Result<(f32, f32, u16), RunError> {
        self.tail
            .feed(&self.s.qemu.poll_log_since(self.tail.read))?;
        Ok(self.tail.output_at(ms))
    }

    fn counts(&self) -> (u64, u64, u64, u64) {
        let u = &self.s.uplinks;
        (
            u.commands.len() as u64,
            u.statuses.len() as u64,
            u.faults.len() as u64,
            u.undecodable as u64,
        )
    }
}

/// The PIL runs the lidar agent: the plant gives scans, not camera features.
fn needs_lidar(model: &Model<'_>) -> Result<(), RunError> {
    match model.config().projector {
        Projector::Lidar { .. } => Ok(()),
        _ => Err(HilError::PilNeedsLidar.into()),
    }
}

/// What opens the session: a delimiter (whatever came before on the line ends there), then
/// the Hello naming the model.
fn opening(host: &mut LinkHost, model: &Model<'_>) -> Result<Vec<u8>, RunError> {
    let mut open = vec![0u8];
    open.extend(host.hello(SESSION, ModelId::of_model(model))?);
    Ok(open)
}

/// Runs the episode `plant` holds with the firmware QEMU runs as `cfg` says deciding, until the
/// policy stops, `max_steps` decisions' time passes, or `stop` is set (Ctrl-C: the host sends
/// the episode's `Stop` and waits, briefly, for a status showing it). QEMU is stopped on
/// every path out.
pub fn run_episode(
    cfg: &PilConfig<'_>,
    model: &Model<'_>,
    plant: &mut Plant<'_>,
    max_steps: u32,
    stop: &AtomicBool,
    live: &mut dyn FnMut(&Live),
) -> Result<PilEpisode, RunError> {
    needs_lidar(model)?;
    if !matches!(cfg.link, Transport::Lockstep | Transport::Serial) {
        return Err(HilError::PilLink.into());
    }
    let started = Instant::now();
    let qemu_cfg = QemuConfig {
        qemu: cfg.qemu,
        board: cfg.board,
        firmware: cfg.firmware,
        slot_blob: Some(cfg.blob),
        // Over the pty, `-icount shift=0` (idle time still the host's): the step costs the
        // instructions it costs in lockstep (1.93 ms) instead of what QEMU's translator gets
        // on a loaded host (18 ms p50, 39 ms p99 here), and no SysTick is lost. 30 episodes:
        // SR 0.833 without it, 0.933 with it, lockstep's 0.933 (README, PIL).
        icount: cfg.link == Transport::Serial,
        transport: cfg.link,
        bench_steps: 0,
        baud: cfg.baud,
        zones: Some(cfg.zones),
    };
    let mut s = Session::start(&qemu_cfg, cfg.stall_timeout)?;
    let open = opening(&mut s.host, model)?;
    s.send(&open)?;
    let timeout_ms = u32::try_from(cfg.stall_timeout.as_millis()).unwrap_or(u32::MAX);
    s.await_hello(timeout_ms)?;
    // Over the pty the host acts on the controller's clock as its statuses give it, whose
    // origin is not the log's: the plant steps with the latest output the log holds.
    let serial = !matches!(cfg.link, Transport::Lockstep);
    let clock = serial.then(|| StatusClock::new(s.uplinks.statuses.len()));
    let mut t = Qemu {
        s,
        tail: LogTail::default(),
        clock,
    };
    let lead = if serial {
        GOAL_LEAD_SERIAL_MS
    } else {
        GOAL_LEAD_MS
    };
    let e = drive(
        &mut t, model, plant, max_steps, stop, live, serial, lead, started,
    );
    t.s.qemu.stop();
    e
}

/// [`run_episode`] with the firmware's rounds emulated on the host (emulated.rs) in place of
/// QEMU: the same schedule, the same line, the step handed back as on the M7.
pub fn run_episode_emulated(
    model: &Model<'_>,
    zones: Zones,
    plant: &mut Plant<'_>,
    max_steps: u32,
    stop: &AtomicBool,
    live: &mut dyn FnMut(&Live),
) -> Result<PilEpisode, RunError> {
    needs_lidar(model)?;
    let started = Instant::now();
    let supervisor = SupervisorConfig {
        zones,
        ..SupervisorConfig::default()
    };
    let mut buffers = Buffers::for_model(model);
    let mut t = Emulated::new(model, supervisor, &mut buffers)?;
    let open = opening(t.host(), model)?;
    t.open(&open)?;
    drive(
        &mut t,
        model,
        plant,
        max_steps,
        stop,
        live,
        false,
        GOAL_LEAD_MS,
        started,
    )
}

/// The episode's schedule (the module's doc) against `t`, from the round it is at.
#[allow(clippy::too_many_arguments)]
fn drive(
    t: &mut dyn Target,
    model: &Model<'_>,
    plant: &mut Plant<'_>,
    max_steps: u32,
    stop: &AtomicBool,
    live: &mut dyn FnMut(&Live),
    latest: bool,
    goal_lead_ms: u32,
    started: Instant,
) -> Result<PilEpisode, RunError> {
    let stop_action = sim::agent::ActionTable::from_model(model).stop();
    plant.keep_ranges();
    let mut stages = Stages::default();
    let s0 = t.ms();
    let last_tick = u64::from(max_steps) * u64::from(TICKS_PER_STEP);
    let beams = model.config().tokens;
    let mut frames_sent = 0u32;
    let mut sent_scans: Vec<Vec<u16>> = Vec::new();
    let mut sent_odometry: Vec<Odometry> = Vec::new();
    let mut seen = Decisions::default();
    let mut stopped = false;
    let mut interrupted = false;
    let goal = plant.spec.goal - plant.spec.start.translation.vector;
    let phi = goal.y.atan2(goal.x) - plant.spec.start.rotation.angle();
    let phi = phi.sin().atan2(phi.cos()) as f32;
    loop {
        let t_ms = (plant.now().micros() / 1000) as u32;
        t.advance_to(s0 + t_ms)?;
        stopped |= seen.take(t.commands(), stop_action, &mut stages, t_ms);
        if stopped || stop.load(Ordering::Relaxed) {
            interrupted = !stopped;
            break;
        }
        let mut out = Vec::new();
        if plant.ticks() == 0 {
            // The goal starts the decision clock where it arrives: GOAL_LEAD_MS after the
            // schedule's origin, so every decision falls after its tick's sensors arrived.
            t.advance_to(s0 + goal_lead_ms)?;
            out.extend(t.host().goal(EPISODE, goal.norm() as f32, phi)?);
        }
        let now = t.ms();
        let t0 = Instant::now();
        let odom = Odometry::from(plant.odometry());
        let (summary, new) = plant.lidar();
        let t1 = Instant::now();
        stages.capture.push(t1 - t0);
        out.extend(t.host().odometry(odom)?);
        sent_odometry.push(Odometry {
            seq: t.host().last_odometry_seq(),
            ..odom
        });
        out.extend(t.host().heartbeat(now)?);
        if new {
            out.extend(t.host().lidar(summary)?);
            let t2 = Instant::now();
            let ranges = plant.last_ranges();
            let mm = agent_scan_mm(ranges, beams).ok_or(HilError::PilBeams {
                sim: ranges.len(),
                agent: beams,
            })?;
            stages.preprocess.push(t2.elapsed());
            out.extend(t.host().scan(frames_sent, &mm)?);
            sent_scans.push(mm);
            frames_sent += 1;
        }
        let t3 = Instant::now();
        t.send(&out)?;
        stages.link_send.push(t3.elapsed() + (t3 - t1));
        if new {
            seen.sent_at.push(Instant::now());
        }
        let next_ms = ((plant.ticks() + 1) * 1000 / u64::from(PHYSICS_HZ)) as u32;
        t.advance_to(s0 + next_ms)?;
        stopped |= seen.take(t.commands(), stop_action, &mut stages, next_ms);
        if stopped {
            break;
        }
        let (v, w, faults) = t.output_at(if latest { u32::MAX } else { s0 + next_ms - 1 })?;
        plant.step((v, w), Faults(faults));
        live(&Live {
            tick: plant.ticks(),
            decisions: u64::from(seen.count),
            firmware_ms: t.ms() - s0,
            v,
            w,
            faults,
        });
        if plant.ticks() >= last_tick {
            break;
        }
    }
    let stop_confirmed = if interrupted { stop_episode(t)? } else { None };
    let ending = Ending::now(plant, stopped, if stopped { seen.count } else { max_steps });
    let (commands, statuses, faults, undecodable) = t.counts();
    stages.commands = commands;
    stages.statuses = statuses;
    stages.faults = faults;
    let decisions = seen
        .taken
        .iter()
        .map(|(t_ms, c)| PilDecision {
            t_ms: *t_ms,
            frame: c.frame,
            action: c.action,
            odometry: sent_odometry.iter().find(|o| o.seq == c.odometry).copied(),
            scan_mm: sent_scans
                .get(c.frame as usize)
                .cloned()
                .unwrap_or_default(),
        })
        .collect();
    Ok(PilEpisode {
        goal: (goal.norm() as f32, phi),
        decisions,
        ending,
        stages,
        undecodable,
        firmware_ms: t.ms() - s0,
        wall: started.elapsed(),
        interrupted,
        stop_confirmed,
    })
}

/// How often the Stop is resent while no status shows it (a status goes up every 100 ms).
const STOP_RESEND_MS: u32 = 50;

/// Ctrl-C: sends the episode's `Stop` (schema 7) and resends it until a status shows the
/// controller stopped (mode `Stopped`, or no episode at all), at most [`STOP_WAIT_MS`] of the
/// target's time. The ms from the first Stop to that status, `None` if none showed it in time
/// (the controller's watchdog then stops the wheels, as for a host that went away).
fn stop_episode(t: &mut dyn Target) -> Result<Option<u32>, RunError> {
    let from = t.ms();
    let statuses = t.statuses().len();
    let mut sent = None;
    while t.ms() < from + STOP_WAIT_MS {
        if sent.is_none_or(|at| t.ms() >= at + STOP_RESEND_MS) {
            let stop = t.host().stop(EPISODE)?;
            t.send(&stop)?;
            sent = Some(t.ms());
        }
        t.advance_to(t.ms() + 1)?;
        let stopped = t
            .statuses()
            .iter()
            .skip(statuses)
            .any(|s| s.mode == Mode::Stopped.code() || s.mode == Mode::AwaitingGoal.code());
        if stopped {
            return Ok(Some(t.ms() - from));
        }
    }
    Ok(None)
}

/// The decisions among the firmware's `Command` uplinks: one per new frame with an action.
#[derive(Default)]
struct Decisions {
    /// Commands looked at so far.
    looked: usize,
    last_frame: Option<u32>,
    count: u32,
    /// When each observation was sent (its id the index).
    sent_at: Vec<Instant>,
    /// The decisions' commands, with the plant time (ms) they were read at.
    taken: Vec<(u32, Command)>,
}

impl Decisions {
    /// Counts the decisions among the commands that came since the last look (with their round
    /// trip from the observation's send); true if one was the policy's stop.
    fn take(
        &mut self,
        commands: &[Command],
        stop_action: Option<usize>,
        stages: &mut Stages,
        t_ms: u32,
    ) -> bool {
        let mut stop = false;
        for m in commands.get(self.looked..).unwrap_or(&[]) {
            if m.action == Command::NO_ACTION || self.last_frame.is_some_and(|f| m.frame <= f) {
                continue;
            }
            self.last_frame = Some(m.frame);
            self.count += 1;
            self.taken.push((t_ms, *m));
            if let Some(t) = self.sent_at.get(m.frame as usize) {
                stages.round_trip.push(t.elapsed());
            }
            stop |= stop_action == Some(usize::from(m.action));
        }
        self.looked = commands.len();
        stop
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record_c(ms: u32, v: f32) -> Vec<u8> {
        let mut b = vec![b'C'];
        b.extend(ms.to_le_bytes());
        b.extend(v.to_le_bytes());
        b.extend(0f32.to_le_bytes());
        b.extend(3u16.to_le_bytes());
        b
    }

    /// The controller's clock from its statuses: the host's time between two, held at the next
    /// one's when it is late, moved on when one comes early or several at once; never back.
    #[test]
    fn the_status_clock_follows_the_controllers_statuses() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut c = StatusClock::new(3);
        c.at = t0;
        assert_eq!(c.ms_at(t0), 0);
        assert_eq!(c.ms_at(at(40)), 40);
        // The next status is late (the emulator lost time): the clock waits at it.
        assert_eq!(c.ms_at(at(250)), 100);
        c.saw_at(4, at(250));
        assert_eq!(c.ms_at(at(250)), 100);
        assert_eq!(c.ms_at(at(280)), 130);
        // One early moves the clock on to it; two at once, on by both.
        c.saw_at(5, at(290));
        assert_eq!(c.ms_at(at(290)), 200);
        c.saw_at(7, at(300));
        assert_eq!(c.ms_at(at(300)), 400);
        // The same count again changes nothing.
        c.saw_at(7, at(350));
        assert_eq!(c.ms_at(at(350)), 450);
    }

    #[test]
    fn the_log_tail_gives_the_output_in_force_and_waits_for_cut_records() {
        let mut log = vec![b'B'];
        log.extend(5u32.to_le_bytes());
        log.extend(record_c(6, 0.1));
        // A step record with two logits between the outputs.
        log.push(b'S');
        log.extend([0u8; 20]);
        log.push(2);
        log.extend([0u8; 8]);
        log.extend(record_c(9, 0.2));
        let mut tail = LogTail::default();
        // Fed in two pieces cut inside the second output.
        let cut = log.len() - 4;
        tail.feed(&log[..cut]).unwrap();
        assert_eq!(tail.output_at(8).0, 0.1);
        assert_eq!(tail.output_at(100).0, 0.1, "the cut record is not read yet");
        tail.feed(&log[cut..]).unwrap();
        assert_eq!(tail.output_at(8).0, 0.1);
        assert_eq!(tail.output_at(9), (0.2, 0.0, 3));
        assert_eq!(tail.read, log.len() as u64);
        assert!(tail.feed(b"Z").is_err());
    }
}
