//! The policy agent through the real deployment path: the host side (features, odometry,
//! lidar summary, heartbeat, the goal, framed by firmware-bridge's host end, `LinkHost`, onto
//! link-model's possibly faulty `Wire`) -> firmware-bridge's `Controller` (policy-core step,
//! watchdog, limiter, lidar zones) -> the simulated wheels, with the controller polled at the
//! 30 Hz physics rate and the scratch lent per frame as firmware does.
//!
//! The features come from a [`FeatureSource`]. By default they are synthetic: no trained
//! visual agent exists yet, so each agent step sends a seeded random P x E frame
//! (seeded's `random_frame`, as f16). host-tools' `ViewEncoder` sends the rendered
//! egocentric view through a candle ViT instead (`policy-tools sim --encoder`). The loop, the
//! link, the supervisor and the dynamics are the real ones either way.
//!
//! A lidar agent (a blob of the `lidar` projector kind) gets the real observation instead: every
//! simulated scan (the lidar's 10 Hz), reduced to the blob's beam count and sent as a `Scan` in
//! u16 millimetres (`agent_scan`), so a trained lidar blob drives through the same link,
//! controller and supervisor it would on the robot. The controller owns the decision clock
//! (firmware-bridge's `decision`): it decides every 333 ms on the freshest scan, so a lost scan
//! means a 100 ms older one, not a skipped decision.
//!
//! Nothing crosses the link reliably: the Hello and the goal go through the same faulty wire
//! as everything else and are resent every 100 ms until the controller's `Status`, read back
//! through a faulty uplink, reports the session and the episode.

use std::fmt;
use std::time::Instant as WallClock;

use firmware_bridge::control::UPLINK_FRAMED;
use firmware_bridge::host::{LinkHost, UplinkReader};
use firmware_bridge::wire::{Odometry, Uplink, WireError};
use firmware_bridge::{Controller, Decision, Faults, Mode, ModelId, SupervisorConfig, Workspace};
use half::f16;
use link_model::{FaultRates, LineSpec, Wire};
use policy_core::{Features, Model, Projector, StepError};

use crate::agent_scan::agent_scan_mm;
use crate::config::{PHYSICS_HZ, TICKS_PER_STEP};
use crate::observer::{Observer, Sent, Stepped, Tick, Unobserved};
// Stages was defined here; hil and policy-tools still name it as `sim::deployed::Stages`.
use crate::plant::Plant;
use crate::reference::Ending;
pub use crate::stages::Stages;

#[derive(Debug)]
pub enum PolicyError {
    Model(StepError),
    Wire(WireError),
    /// The sim's lidar beams do not reduce to the lidar blob's.
    ScanBeams {
        sim: usize,
        agent: usize,
    },
    /// The feature source (the host's encoder) failed on frame `frame`.
    Features {
        frame: u32,
        message: String,
    },
}

impl fmt::Display for PolicyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PolicyError::Model(e) => write!(f, "policy: {e:?}"),
            PolicyError::Wire(e) => write!(f, "link encoding: {e:?}"),
            PolicyError::ScanBeams { sim, agent } => write!(
                f,
                "the sim's {sim} lidar beams are not a multiple of the blob's {agent} \
                 (set lidar.beams in the sim config)"
            ),
            PolicyError::Features { frame, message } => {
                write!(f, "features of frame {frame}: {message}")
            }
        }
    }
}

impl std::error::Error for PolicyError {}

impl From<WireError> for PolicyError {
    fn from(e: WireError) -> Self {
        PolicyError::Wire(e)
    }
}

fn wrap(a: f64) -> f64 {
    a.sin().atan2(a.cos())
}

/// The synthetic features of one frame: P x E little-endian f16.
pub fn synthetic_features(model: &Model<'_>, seed: u64, frame: u32) -> Vec<u8> {
    let values = seeded::random_frame(model.config(), seed ^ (u64::from(frame) << 32));
    values
        .iter()
        .flat_map(|&v| f16::from_f32(v).to_le_bytes())
        .collect()
}

/// A policy step the controller took, with what it stepped on: a lidar agent's scan as the
/// host sent it (empty for a ViT agent's features) and the odometry reading the decision used
/// (its `seq` the host's).
#[derive(Clone, Debug, PartialEq)]
pub struct DeployedStep {
    pub frame: u32,
    pub scan_mm: Vec<u16>,
    pub odometry: Odometry,
    pub action: usize,
}

/// How often the host resends its Hello and goal until the controller's status reports them,
/// and how often the controller sends its status: 100 ms, three physics ticks.
const RETRY_TICKS: u64 = 3;

/// The lidar's scan period (10 Hz) and the camera's frame period (the agent's 3 Hz): an
/// observation that would arrive later than this after its capture is not sent.
const SCAN_PERIOD_US: u64 = 100_000;
const FRAME_PERIOD_US: u64 = 333_333;

/// What the host sends as frame `frame`'s features (P x E little-endian f16), from the
/// plant as it is when the frame is captured: the synthetic frames, or a rendered view
/// through a ViT (host-tools' `ViewEncoder`).
pub trait FeatureSource {
    fn features(&mut self, plant: &Plant<'_>, frame: u32) -> Result<Vec<u8>, String>;

    /// [`Self::features`], with the source's own stages (the camera's capture, the
    /// preprocessing, the ViT) added to `at.stages` and its camera frame shown to
    /// `at.observer`. By default the plain call, untimed.
    fn features_at(
        &mut self,
        plant: &Plant<'_>,
        frame: u32,
        _at: &mut Capture<'_>,
    ) -> Result<Vec<u8>, String> {
        self.features(plant, frame)
    }

    /// Asked at every physics tick of a visual agent's episode (`due`: a frame is to be
    /// captured now; `frame`: the id the next frame sent takes): the features of a frame when
    /// one is ready to send. By default the frame is captured and encoded at once when due; a
    /// pipelined source (the ViT on its own thread while the plant ticks on) captures when due
    /// and answers at the tick its pass is done.
    fn poll_features(
        &mut self,
        plant: &Plant<'_>,
        due: bool,
        frame: u32,
        at: &mut Capture<'_>,
    ) -> Result<Option<Vec<u8>>, String> {
        if !due {
            return Ok(None);
        }
        self.features_at(plant, frame, at).map(Some)
    }

    /// Whether the host runs the blob's projector to its bottleneck and sends that (the
    /// paper's split: ViT and projector on the host, the GRU and heads on the controller)
    /// instead of the features.
    fn host_bottleneck(&self) -> bool {
        false
    }
}

/// What a source's frame is captured into: the host's stage times and the recorder, at plant
/// time `t_us`.
pub struct Capture<'a> {
    pub stages: &'a mut Stages,
    pub observer: &'a mut dyn Observer,
    pub t_us: u64,
}

/// [`synthetic_features`] as a source.
pub struct Synthetic<'m, 'b> {
    pub model: &'m Model<'b>,
    pub seed: u64,
}

impl FeatureSource for Synthetic<'_, '_> {
    fn features(&mut self, _: &Plant<'_>, frame: u32) -> Result<Vec<u8>, String> {
        Ok(synthetic_features(self.model, self.seed, frame))
    }
}

/// One episode of the deployed path, as set up: the policy, its supervisor, the step limit,
/// and the link's faults.
#[derive(Clone, Copy)]
pub struct Deployment<'m, 'b> {
    pub model: &'m Model<'b>,
    pub supervisor: SupervisorConfig,
    /// Agent steps before the episode is cut off.
    pub max_steps: u32,
    pub faults: FaultRates,
    /// The physical line under the faults, both ways (`None`: an instant pipe).
    pub line: Option<LineSpec>,
    /// Draws the link's faults.
    pub seed: u64,
}

/// What a deployed episode did.
#[derive(Clone, Debug)]
pub struct Deployed {
    pub ending: Ending,
    /// Every policy step the controller took, in order.
    pub steps: Vec<DeployedStep>,
    /// Ended by [`Deployment::run_with`]'s flag.
    pub interrupted: Option<Interrupted>,
}

/// How an interrupted episode stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Interrupted {
    /// Plant ms from the host's first `Stop` to the status that showed the controller
    /// stopped; `None` if none did within [`STOP_WAIT_TICKS`] (its watchdog stops the wheels).
    pub confirmed_ms: Option<u32>,
}

/// How long an interrupted episode waits for a status showing its `Stop`, in the
/// controller's ms (`hil`'s PIL waits this long in the firmware's).
pub const STOP_WAIT_MS: u32 = 200;
/// [`STOP_WAIT_MS`] in physics ticks: 6 at 30 Hz.
pub const STOP_WAIT_TICKS: u64 = (STOP_WAIT_MS * PHYSICS_HZ / 1000) as u64;

impl Deployment<'_, '_> {
    /// Runs the episode `plant` holds with the policy in the loop: the host sends the
    /// features from `source` (a lidar blob gets the scan instead), the controller decides on
    /// what arrives, the wheels get its supervised command at every physics tick.
    pub fn run(
        &self,
        plant: &mut Plant<'_>,
        source: &mut dyn FeatureSource,
    ) -> Result<Deployed, PolicyError> {
        self.run_timed(plant, source, &mut Stages::default())
    }

    /// [`Self::run`], with what each of the host's stages took added to `stages`.
    pub fn run_timed(
        &self,
        plant: &mut Plant<'_>,
        source: &mut dyn FeatureSource,
        stages: &mut Stages,
    ) -> Result<Deployed, PolicyError> {
        self.run_with(plant, source, stages, &mut Unobserved, &|_| false)
    }

    /// [`Self::run_timed`], with `observer` shown the episode as it runs (a recorder).
    pub fn run_observed(
        &self,
        plant: &mut Plant<'_>,
        source: &mut dyn FeatureSource,
        stages: &mut Stages,
        observer: &mut dyn Observer,
    ) -> Result<Deployed, PolicyError> {
        self.run_with(plant, source, stages, observer, &|_| false)
    }

    /// [`Self::run_observed`], ended early once `stop` says so (Ctrl-C; asked after every
    /// tick with the plant's tick count, so a test can stop at a given tick): from the next
    /// tick the host sends the episode's `Stop` (schema 7) instead of observations, every tick
    /// until a status shows the controller stopped or [`STOP_WAIT_TICKS`] pass, and the
    /// episode ends there ([`Deployed::interrupted`]).
    pub fn run_with(
        &self,
        plant: &mut Plant<'_>,
        source: &mut dyn FeatureSource,
        stages: &mut Stages,
        observer: &mut dyn Observer,
        stop: &dyn Fn(u64) -> bool,
    ) -> Result<Deployed, PolicyError> {
        let model = self.model;
        let lidar_agent = matches!(model.config().projector, Projector::Lidar { .. });
        if lidar_agent {
            plant.keep_ranges();
        }
        let req = model.requirements();
        let mut scratch = vec![0f32; req.scratch_f32];
        let mut hidden = vec![0f32; req.hidden_f32];
        let mut ctl =
            Controller::new(model, &mut hidden, self.supervisor).map_err(PolicyError::Model)?;
        let mut host = SimHost::open(self, lidar_agent, source, plant, stages, observer);
        host.arrive(plant)?;
        let mut steps = Vec::new();
        let last_tick = u64::from(self.max_steps) * u64::from(TICKS_PER_STEP);
        let mut cursor = 0;
        let mut out = vec![0u8; UPLINK_FRAMED];
        loop {
            let mut ws = Workspace::new(&mut scratch);
            while !ws.is_spent() {
                let p = ctl.poll_and_decide(&mut ws, &host.wire.bytes[cursor..], plant.now());
                cursor += p.consumed;
                host.stages.faults += u64::from(p.fault.is_some());
                let now_us = plant.now().micros();
                // The queue the firmware empties into `Fault` uplinks; nothing else reads it.
                while let Some(fault) = ctl.take_fault() {
                    host.observer.fault(now_us, &fault);
                }
                if let (Some(out), Some(d)) = (p.stepped, p.decided) {
                    host.decided(d.observation);
                    let step = host.step_taken(&d, out.action);
                    let hidden = ctl.episode().hidden();
                    host.observer.stepped(
                        now_us,
                        &Stepped {
                            decision: d,
                            output: out,
                            hidden_norm: hidden.iter().map(|h| h * h).sum::<f32>().sqrt(),
                            input: &step.scan_mm,
                        },
                    );
                    steps.push(step);
                    if ctl.mode() == Mode::Stopped {
                        return Ok(Deployed {
                            ending: Ending::now(plant, true, steps.len() as u32),
                            steps,
                            interrupted: None,
                        });
                    }
                }
                if cursor == host.wire.bytes.len() {
                    // The tick's input is consumed: the wheels get this tick's command, and
                    // every 100 ms the status goes up the link.
                    if plant.ticks().is_multiple_of(RETRY_TICKS) {
                        let status = ctl.status();
                        host.observer.status(now_us, &status);
                        if let Ok(n) = ctl.encode_uplink(&Uplink::Status(status), &mut out) {
                            host.uplink.send(out.get(..n).unwrap_or(&[]));
                        }
                    }
                    plant.step((p.command.v, p.command.w), p.faults);
                    let pose = plant.robot.pose;
                    host.observer.tick(&Tick {
                        t_us: now_us,
                        odometry: host.odometry,
                        command: p.command,
                        faults: p.faults,
                        pose: (
                            pose.translation.x,
                            pose.translation.y,
                            pose.rotation.angle(),
                        ),
                    });
                    // Cut: by the stop flag (the steps taken) or by the step limit.
                    let interrupted = host.stopping(plant, stop);
                    if interrupted.is_some() || plant.ticks() >= last_tick {
                        let counted = match interrupted {
                            Some(_) => steps.len() as u32,
                            None => self.max_steps,
                        };
                        return Ok(Deployed {
                            ending: Ending::now(plant, false, counted),
                            steps,
                            interrupted,
                        });
                    }
                    host.wire.bytes.clear();
                    cursor = 0;
                    host.arrive(plant)?;
                }
            }
        }
    }
}

/// The session this host opens, and the episode it starts.
const SESSION: u32 = 1;
const EPISODE: u32 = 1;

/// The robot's host computer in the loop: it reads the plant's sensors, frames what the
/// controller needs with the one host end of the link, sends it down the wire, and reads the
/// controller's status back.
struct SimHost<'a, 'm, 'b> {
    stages: &'a mut Stages,
    observer: &'a mut dyn Observer,
    /// The odometry reading sent at this tick (its seq the one framed).
    odometry: Odometry,
    /// When each observation went down the wire (its id the index).
    sent_at: Vec<WallClock>,
    model: &'m Model<'b>,
    lidar_agent: bool,
    source: &'a mut dyn FeatureSource,
    host: LinkHost,
    model_id: ModelId,
    /// The goal, polar, relative to the start pose.
    goal: (f32, f32),
    wire: Wire,
    /// The controller's uplink, as faulty as the downlink.
    uplink: Wire,
    reader: UplinkReader,
    /// Whether a status has reported the session open, and the episode running.
    session_open: bool,
    episode_started: bool,
    frames_sent: u32,
    /// Observations not sent because the line would have delivered them later than the next
    /// one is taken (a sane host does not queue what will be stale).
    frames_skipped: u32,
    /// The scan sent as each frame (lidar agent).
    sent: Vec<Vec<u16>>,
    /// The projector's scratch when the host runs it to the bottleneck (else empty).
    bottleneck_scratch: Vec<f32>,
    /// The tick the host's first `Stop` went out at (Ctrl-C), and whether a status since
    /// showed the controller stopped.
    stop_sent: Option<u64>,
    stop_seen: bool,
}

impl<'a, 'm, 'b> SimHost<'a, 'm, 'b> {
    fn open(
        d: &Deployment<'m, 'b>,
        lidar_agent: bool,
        source: &'a mut dyn FeatureSource,
        plant: &Plant<'_>,
        stages: &'a mut Stages,
        observer: &'a mut dyn Observer,
    ) -> Self {
        let to_goal = plant.spec.goal - plant.spec.start.translation.vector;
        let r = to_goal.norm() as f32;
        let phi = wrap(to_goal.y.atan2(to_goal.x) - plant.spec.start.rotation.angle()) as f32;
        observer.goal(r, phi);
        let bottleneck_scratch = if source.host_bottleneck() {
            vec![0f32; d.model.requirements().scratch_f32]
        } else {
            Vec::new()
        };
        SimHost {
            stages,
            observer,
            odometry: Odometry::from(plant.odometry()),
            sent_at: Vec::new(),
            model: d.model,
            lidar_agent,
            source,
            // A burst's noise would otherwise take the packet after it down too.
            host: LinkHost::new().with_leading_delimiter(),
            model_id: ModelId::of_model(d.model),
            goal: (r, phi),
            wire: Wire::with_line(d.faults, d.line, d.seed ^ 0x6c69_6e6b),
            uplink: Wire::with_line(d.faults, d.line, d.seed ^ 0x7570_6c6b),
            reader: UplinkReader::new(),
            session_open: false,
            episode_started: false,
            frames_sent: 0,
            frames_skipped: 0,
            sent: Vec::new(),
            bottleneck_scratch,
            stop_sent: None,
            stop_seen: false,
        }
    }

    /// Ctrl-C: whether the episode ends at this tick (`stop` said so, and a status showed the
    /// controller stopped or the wait ran out); until then, `arrive` sends the Stop.
    fn stopping(&mut self, plant: &Plant<'_>, stop: &dyn Fn(u64) -> bool) -> Option<Interrupted> {
        let tick = plant.ticks();
        let Some(from) = self.stop_sent else {
            if stop(tick) {
                self.stop_sent = Some(tick);
            }
            return None;
        };
        let ms = |ticks: u64| (ticks * 1000 / u64::from(PHYSICS_HZ)) as u32;
        if self.stop_seen {
            return Some(Interrupted {
                confirmed_ms: Some(ms(tick - from)),
            });
        }
        (tick - from >= STOP_WAIT_TICKS).then_some(Interrupted { confirmed_ms: None })
    }

    /// What the status read back says: the session open, the episode started.
    fn read_uplink(&mut self) {
        let bytes = std::mem::take(&mut self.uplink.bytes);
        for msg in self.reader.read(&bytes) {
            if let Ok((_, Uplink::Status(s))) = msg {
                self.stages.statuses += 1;
                let open = s.faults & Faults::LINK_CLOSED == 0 && s.session == SESSION;
                self.session_open |= open;
                self.episode_started |=
                    open && s.mode != Mode::AwaitingGoal.code() && s.episode == EPISODE;
                self.stop_seen |= self.stop_sent.is_some()
                    && (s.mode == Mode::Stopped.code() || s.mode == Mode::AwaitingGoal.code());
            }
        }
    }

    /// What the host sends at this physics tick: the Hello and the goal every 100 ms until the
    /// status reports them, odometry and a heartbeat always, the lidar summary when the lidar
    /// has a new scan, and the observations: every new scan (lidar agent), or at each agent
    /// step features from the source.
    fn arrive(&mut self, plant: &mut Plant<'_>) -> Result<(), PolicyError> {
        let now_us = plant.now().micros();
        let now_ms = now_us / 1000;
        self.uplink.clock_us(now_us);
        self.read_uplink();
        self.wire.clock_us(now_us);
        if self.stop_sent.is_some() {
            // Stopping: the Stop every tick until a status shows it, the watchdog's inputs
            // still fed (the wheels ramp down by the Stop, not by a stale source).
            self.wire.send(&self.host.stop(EPISODE)?);
            self.send_odometry(Odometry::from(plant.odometry()))?;
            self.wire.send(&self.host.heartbeat(now_ms as u32)?);
            return Ok(());
        }
        if plant.ticks().is_multiple_of(RETRY_TICKS) {
            if !self.session_open {
                self.wire.send(&self.host.hello(SESSION, self.model_id)?);
            }
            if !self.episode_started {
                let (r, phi) = self.goal;
                self.wire.send(&self.host.goal(EPISODE, r, phi)?);
            }
        }
        let t0 = WallClock::now();
        let odom = Odometry::from(plant.odometry());
        let (summary, new) = plant.lidar();
        let t1 = WallClock::now();
        self.stages.capture.push(t1 - t0);
        let ms = now_ms as u32;
        self.send_odometry(odom)?;
        self.wire.send(&self.host.heartbeat(ms)?);
        if new {
            self.wire.send(&self.host.lidar(summary)?);
            self.observer.lidar(now_us, plant.last_ranges(), &summary);
        }
        if self.lidar_agent {
            if new {
                let frame = self.frames_sent;
                let beams = self.model.config().tokens;
                let t2 = WallClock::now();
                let ranges = plant.last_ranges();
                let mm = agent_scan_mm(ranges, beams).ok_or(PolicyError::ScanBeams {
                    sim: ranges.len(),
                    agent: beams,
                })?;
                let t3 = WallClock::now();
                self.stages.preprocess.push(t3 - t2);
                let packet = self.host.scan(frame, &mm)?;
                if self.too_late(now_us, packet.len(), SCAN_PERIOD_US) {
                    return Ok(());
                }
                self.wire.send(&packet);
                self.observer.sent(now_us, frame, Sent::Scan(&mm));
                let t4 = WallClock::now();
                self.stages.link_send.push((t4 - t3) + (t2 - t1));
                self.sent_at.push(t4);
                self.sent.push(mm);
                self.frames_sent += 1;
            } else {
                self.stages.link_send.push(WallClock::now() - t1);
            }
            return Ok(());
        }
        let due = plant.ticks().is_multiple_of(u64::from(TICKS_PER_STEP));
        let frame = self.frames_sent;
        let mut at = Capture {
            stages: &mut *self.stages,
            observer: &mut *self.observer,
            t_us: now_us,
        };
        let Some(features) = self
            .source
            .poll_features(plant, due, frame, &mut at)
            .map_err(|message| PolicyError::Features { frame, message })?
        else {
            return Ok(());
        };
        if self.source.host_bottleneck() {
            return self.send_bottleneck(now_us, frame, &features);
        }
        let t5 = WallClock::now();
        let embed = self.model.config().embed_dim;
        let tokens = LinkHost::max_tokens_per_chunk(embed);
        let packets = self.host.feature_packets(frame, &features, embed, tokens)?;
        let bytes = packets.iter().map(Vec::len).sum();
        if self.too_late(now_us, bytes, FRAME_PERIOD_US) {
            return Ok(());
        }
        for p in packets {
            self.wire.send(&p);
        }
        let t6 = WallClock::now();
        self.stages.link_send.push(t6 - t5);
        self.sent_at.push(t6);
        self.observer.sent(now_us, frame, Sent::Features(&features));
        self.frames_sent += 1;
        Ok(())
    }

    /// The paper's split: frame `frame`'s features through the blob's projector on the host,
    /// its bottleneck down the link (in parts when it is larger than one packet).
    fn send_bottleneck(
        &mut self,
        now_us: u64,
        frame: u32,
        features: &[u8],
    ) -> Result<(), PolicyError> {
        let t0 = WallClock::now();
        let mut f = self
            .model
            .begin_frame(&mut self.bottleneck_scratch)
            .map_err(PolicyError::Model)?;
        f.push(Features::F16Le(features))
            .map_err(PolicyError::Model)?;
        let p = f.finish().map_err(PolicyError::Model)?;
        let values = p.bottleneck().to_vec();
        let t1 = WallClock::now();
        self.stages.bottleneck.push(t1 - t0);
        let packet = self.host.bottleneck(frame, &values)?;
        if self.too_late(now_us, packet.len(), FRAME_PERIOD_US) {
            return Ok(());
        }
        self.wire.send(&packet);
        let t2 = WallClock::now();
        self.stages.link_send.push(t2 - t1);
        self.sent_at.push(t2);
        self.observer.sent(now_us, frame, Sent::Bottleneck(&values));
        self.frames_sent += 1;
        Ok(())
    }

    /// Sends `odom` and keeps it (with the seq it went out under) as the tick's reading, the
    /// one the observer's tick shows: on the stopping path too, where the wheels still move.
    fn send_odometry(&mut self, odom: Odometry) -> Result<(), PolicyError> {
        self.wire.send(&self.host.odometry(odom)?);
        self.odometry = Odometry {
            seq: self.host.last_odometry_seq(),
            ..odom
        };
        Ok(())
    }

    /// Whether an observation of `bytes` bytes sent at `now_us` would arrive after the next
    /// one is taken, `period_us` later: then it is not sent (and the ids stay dense: the
    /// next observation takes its id).
    fn too_late(&mut self, now_us: u64, bytes: usize, period_us: u64) -> bool {
        let late = self.wire.arrival_us(bytes) > now_us + period_us;
        self.frames_skipped += u32::from(late);
        late
    }

    /// The controller decided on observation `frame`: its round trip from the send.
    fn decided(&mut self, frame: u32) {
        self.stages.commands += 1;
        if let Some(t) = self.sent_at.get(frame as usize) {
            self.stages.round_trip.push(t.elapsed());
        }
    }

    /// The record of decision `d`, whose step chose `action`.
    fn step_taken(&self, d: &Decision, action: usize) -> DeployedStep {
        let o = d.odometry;
        DeployedStep {
            frame: d.observation,
            scan_mm: self
                .sent
                .get(d.observation as usize)
                .cloned()
                .unwrap_or_default(),
            odometry: Odometry {
                seq: d.odometry_seq,
                x: o.x,
                y: o.y,
                theta: o.theta,
                v: o.v,
                w: o.w,
            },
            action,
        }
    }
}
