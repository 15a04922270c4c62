//! The control-loop step: bytes in, a supervised velocity out, and the decision clock.
//!
//! [`Controller::poll`] takes the link's bytes in (streaming feature chunks into the
//! projector, keeping the freshest complete observation and the latest odometry), says
//! whether a decision is due ([`Poll::due`], [`crate::decision`]), and computes the supervised
//! command. It never runs the policy step: the caller does, with [`Controller::decide`], on
//! the host and in tests right away, on the firmware later in a task below the supervisor's
//! (issue 25). [`Controller::poll_and_decide`] is both in one call, for the simple callers.
//!
//! policy-core's [`Frame`] borrows the scratch buffer for as long as a frame streams in (and
//! waits, complete, for its decision), and gives it back only by being dropped. So the caller
//! owns the scratch and lends it per frame through a [`Workspace`]; when a frame is stepped
//! (or dropped), the workspace is spent and the caller lends the scratch again. A new
//! `begin_frame` resets the projector, so a frame dropped half-way leaves nothing behind.
//!
//! ```ignore
//! let mut scratch = [0f32; SCRATCH];
//! loop {
//!     let mut ws = Workspace::new(&mut scratch);
//!     while !ws.is_spent() {
//!         let poll = controller.poll_and_decide(&mut ws, rx.pending(), clock.now());
//!         rx.consume(poll.consumed);
//!         wheels.set(poll.command.v, poll.command.w);
//!     }
//! }
//! ```

use policy_core::{Episode, Features, Frame, Model, PolarGoal, Projector, StepError, StepOutput};

use crate::decision::{newer, DecisionClock, DecisionConfig, Held, Outcome};
use crate::encoder::{framed_len, Encoder};
use crate::fault_queue::{FaultQueue, FAULT_QUEUE};
use crate::identity::ModelId;
use crate::link::{LinkError, Received, Receiver};
use crate::parts::Parts;
use crate::reassembly::{DropReason, Reassembly, Verdict};
use crate::supervisor::{Faults, Source, Supervisor, SupervisorConfig};
use crate::time::{Duration, Instant};
use crate::update_inbox::UpdateInbox;
pub use crate::update_inbox::UpdateMsg;
pub use crate::wire::Mode;
mod step_job;
pub use step_job::StepJob;

use crate::wire::{
    BottleneckFrame, BottleneckPart, Command, Downlink, FaultCode, FeatureChunk, LinkCounters,
    Scan, Status, StepErrorKind, Uplink, WireError, MAX_PARTED_VALUES, MAX_SCAN_BEAMS,
};

/// The scratch buffer, lent to the controller for one frame.
pub enum Workspace<'s, 'w> {
    /// Not yet used: a bottleneck frame can step in it, a feature frame can begin in it.
    Idle(&'s mut [f32]),
    /// A feature frame is streaming in.
    Streaming(Frame<'s, 'w>),
    /// A feature frame is complete and waits for its decision.
    Complete(Frame<'s, 'w>),
    /// Used up: lend the scratch again.
    Spent,
}

impl<'s> Workspace<'s, '_> {
    pub fn new(scratch: &'s mut [f32]) -> Self {
        Workspace::Idle(scratch)
    }

    pub fn is_spent(&self) -> bool {
        matches!(self, Workspace::Spent)
    }

    /// Whether a new feature frame can start here without a fresh `begin_frame`.
    fn is_fresh(&self) -> bool {
        match self {
            Workspace::Idle(_) => true,
            Workspace::Streaming(f) => f.tokens() == 0,
            Workspace::Complete(_) | Workspace::Spent => false,
        }
    }
}

/// What one [`Controller::poll`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Poll {
    /// Input bytes consumed; offer the rest on the next poll.
    pub consumed: usize,
    /// The supervised command for the wheels, always finite and within the limits.
    pub command: Command,
    pub faults: Faults,
    /// A decision due now: run it with [`Controller::decide`]. `poll` reports it at every
    /// call until it is taken or its window closes.
    pub due: Option<Decision>,
    /// The policy step taken in this call ([`Controller::poll_and_decide`] only; at most one),
    /// and the decision it took.
    pub stepped: Option<StepOutput>,
    pub decided: Option<Decision>,
    /// The latest fault raised in this poll; every fault also waits in
    /// [`Controller::take_fault`]'s queue.
    pub fault: Option<FaultCode>,
}

/// A decision due: which observation and which odometry reading to step on. Everything the
/// step needs besides the observation itself, which stays where it is (the scan or
/// bottleneck in the controller, a streamed frame in the [`Workspace`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    /// The decision's index in the episode (0 at the goal).
    pub index: u32,
    /// The observation's id (`frame` of its chunks, scan or bottleneck).
    pub observation: u32,
    /// How long ago the observation completed.
    pub age: Duration,
    /// The [`crate::wire::Odometry::seq`] of the reading used, and the reading.
    pub odometry_seq: u32,
    pub odometry: policy_core::Odometry,
}

/// What kind of observation is held: a streamed feature frame (in the workspace), the
/// projector's bottleneck computed on the host, or a lidar agent's scan (its projector runs
/// here); the latter two as values in the controller.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Features,
    Bottleneck,
    Scan,
}

/// The complete observation waiting for a decision.
#[derive(Clone, Copy, Debug)]
struct Observation {
    held: Held,
    kind: Kind,
    /// Values of `Core::bottleneck` in use (whole observations).
    values: usize,
}

/// What handling one message asks of the poll loop.
enum Flow {
    Continue,
    /// Return to the caller (the workspace is spent).
    Return,
    /// Return, and hand the same message out again once a fresh workspace is lent.
    Hold,
}

/// Everything but the receiver, so a message borrowed from the receiver's buffer can be
/// handled while the rest of the state changes.
struct Core<'m, 'w, 'h> {
    model: &'m Model<'w>,
    episode: Episode<'h>,
    reassembly: Reassembly,
    /// The parted bottleneck being assembled.
    parts: Parts,
    supervisor: Supervisor,
    mode: Mode,
    odom: policy_core::Odometry,
    odom_seq: u32,
    /// The policy's latest velocity, while an episode runs.
    target: Option<(f32, f32)>,
    last_frame: u32,
    /// The odometry reading the last decision used.
    last_odom_seq: u32,
    last_action: u8,
    clock: DecisionClock,
    /// The freshest complete observation not yet decided on.
    held: Option<Observation>,
    /// The last observation stepped on in this session: nothing older or equal steps.
    last_stepped: Option<u32>,
    /// The session whose episodes are counted, and the episode last started in it.
    session: Option<u32>,
    episode_id: Option<u32>,
    /// Episode starts and new sessions (wrapping): a step job's result applies only to the
    /// episode it was taken from, and a restart under the same id is another one.
    starts: u32,
    decisions_missed: u32,
    superseded: u32,
    recovered: u32,
    /// A host-computed bottleneck, or a scan's ranges in metres, widened from the wire.
    bottleneck: [f32; MAX_INPUT_VALUES],
    frames_stepped: u32,
    frames_dropped: u32,
    stepped: Option<StepOutput>,
    fault: Option<FaultCode>,
    /// Every fault raised, until the caller takes it for the uplink.
    outbox: FaultQueue<FAULT_QUEUE>,
    /// The update message (schema 8) waiting for [`Controller::take_update`].
    update: UpdateInbox,
}

/// The safety controller's side of the link, around one policy-core model and episode.
pub struct Controller<'m, 'w, 'h> {
    rx: Receiver,
    core: Core<'m, 'w, 'h>,
    command: Command,
    faults: Faults,
    uplink: Encoder<UPLINK_PACKET>,
}

const STALE_BITS: u16 =
    Faults::FRAME_STALE | Faults::ODOMETRY_STALE | Faults::HEARTBEAT_STALE | Faults::LIDAR_STALE;

/// The forced stops that withhold a decision (every stopping fault but a stale frame).
const FORCED_STOP: u16 =
    Faults::ODOMETRY_STALE | Faults::HEARTBEAT_STALE | Faults::LIDAR_STALE | Faults::LINK_CLOSED;

/// f32 values of the largest bottleneck (parted ones included) or scan.
const MAX_INPUT_VALUES: usize = if MAX_PARTED_VALUES > MAX_SCAN_BEAMS {
    MAX_PARTED_VALUES
} else {
    MAX_SCAN_BEAMS
};

/// Largest uplink packet (a `Status` with its counters).
pub const UPLINK_PACKET: usize = 96;
/// Output buffer size for any framed uplink packet.
pub const UPLINK_FRAMED: usize = framed_len(UPLINK_PACKET);

impl<'m, 'w, 'h> Controller<'m, 'w, 'h> {
    /// A controller for `model`, keeping the episode's hidden state in `hidden`
    /// (`model.requirements().hidden_f32` values).
    pub fn new(
        model: &'m Model<'w>,
        hidden: &'h mut [f32],
        config: SupervisorConfig,
    ) -> Result<Self, StepError> {
        Ok(Controller {
            rx: Receiver::new(ModelId::of_model(model)),
            core: Core {
                model,
                episode: Episode::new(model.config(), hidden)?,
                reassembly: Reassembly::new(),
                parts: Parts::new(),
                supervisor: Supervisor::new(config),
                mode: Mode::AwaitingGoal,
                odom: policy_core::Odometry::default(),
                odom_seq: 0,
                target: None,
                last_frame: 0,
                last_odom_seq: 0,
                last_action: Command::NO_ACTION,
                clock: DecisionClock::new(DecisionConfig::default()),
                held: None,
                last_stepped: None,
                session: None,
                episode_id: None,
                starts: 0,
                decisions_missed: 0,
                superseded: 0,
                recovered: 0,
                bottleneck: [0.0; MAX_INPUT_VALUES],
                frames_stepped: 0,
                frames_dropped: 0,
                stepped: None,
                fault: None,
                outbox: FaultQueue::new(),
                update: UpdateInbox::new(),
            },
            command: Command {
                frame: 0,
                odometry: 0,
                action: Command::NO_ACTION,
                v: 0.0,
                w: 0.0,
            },
            faults: Faults(Faults::LINK_CLOSED),
            uplink: Encoder::new(),
        })
    }

    /// The same controller deciding on `config`'s clock instead of the default (3 Hz, 250 ms,
    /// a 100 ms window).
    pub fn with_decisions(mut self, config: DecisionConfig) -> Self {
        self.core.clock = DecisionClock::new(config);
        self
    }

    pub fn decision_config(&self) -> &DecisionConfig {
        self.core.clock.config()
    }

    /// Accepts only downlink packets tagged with `key` from now on, and only a Hello of a
    /// session newer than `last_session` ([`Self::last_session`], kept across a restart by
    /// the firmware where it can). Closes the link. See [`crate::auth`].
    #[cfg(feature = "auth-link")]
    pub fn set_link_key(&mut self, key: crate::auth::LinkKey, last_session: Option<u32>) {
        self.rx.set_link_key(key, last_session);
    }

    /// From now on, accepts only packets tagged with `key` bound to this boot's counter
    /// ([`crate::link::Receiver::set_link_key_at_boot`]): a session recorded before a restart
    /// never authenticates after it. Send [`Self::challenge`] while the link is closed.
    #[cfg(feature = "auth-link")]
    pub fn set_link_key_at_boot(&mut self, key: crate::auth::LinkKey, boot: u32) {
        self.rx.set_link_key_at_boot(key, boot);
    }

    /// The boot counter to announce ([`crate::wire::Uplink::Challenge`]), if keyed at boot.
    #[cfg(feature = "auth-link")]
    pub fn challenge(&self) -> Option<crate::wire::Challenge> {
        self.rx.boot().map(|boot| crate::wire::Challenge { boot })
    }

    /// The last session opened with the link key.
    #[cfg(feature = "auth-link")]
    pub fn last_session(&self) -> Option<u32> {
        self.rx.last_session()
    }

    pub fn model(&self) -> &'m Model<'w> {
        self.core.model
    }

    pub fn mode(&self) -> Mode {
        self.core.mode
    }

    pub fn episode(&self) -> &Episode<'h> {
        &self.core.episode
    }

    /// The last command given.
    pub fn command(&self) -> Command {
        self.command
    }

    pub fn counters(&self) -> LinkCounters {
        LinkCounters {
            frames_stepped: self.core.frames_stepped,
            frames_dropped: self.core.frames_dropped,
            decisions_missed: self.core.decisions_missed,
            observations_superseded: self.core.superseded,
            observations_recovered: self.core.recovered,
            ..*self.rx.counters()
        }
    }

    pub fn status(&self) -> Status {
        Status {
            mode: self.core.mode.code(),
            faults: self.faults.0,
            session: self.core.session.unwrap_or(0),
            episode: self.core.episode_id.unwrap_or(0),
            counters: self.counters(),
        }
    }

    /// The episode last started in this session (its [`crate::wire::Goal::episode`]).
    pub fn episode_id(&self) -> Option<u32> {
        self.core.episode_id
    }

    /// One control-loop step at `now`: consumes `input` (until it is used up or the workspace
    /// is spent), says whether a decision is due ([`Poll::due`]; the caller runs it with
    /// [`Self::decide`]), then computes the supervised command. It never runs the policy
    /// step. Call it at the control rate even without input: that is what ramps the robot
    /// down when inputs stop, and what closes a decision's window.
    pub fn poll<'s>(&mut self, ws: &mut Workspace<'s, 'w>, input: &[u8], now: Instant) -> Poll
    where
        'm: 's,
    {
        let consumed = self.intake(ws, input, now);
        let due = self.due(now);
        self.supervise(consumed, due, now)
    }

    /// [`Self::poll`], and the due decision taken at once, before the command is computed (so
    /// it drives from this call on): the synchronous loop of the host, the tests and today's
    /// firmware.
    pub fn poll_and_decide<'s>(
        &mut self,
        ws: &mut Workspace<'s, 'w>,
        input: &[u8],
        now: Instant,
    ) -> Poll
    where
        'm: 's,
    {
        let consumed = self.intake(ws, input, now);
        let mut due = self.due(now);
        let mut decided = None;
        if let Some(d) = due {
            if self.decide(ws, &d, now).is_some() {
                (due, decided) = (None, Some(d));
            }
        }
        Poll {
            decided,
            ..self.supervise(consumed, due, now)
        }
    }

    /// Runs the policy step of decision `d` (from [`Poll::due`]) on its observation with its
    /// odometry. `None` if the observation is no longer held (a newer one replaced it since),
    /// if `ws` cannot host the step (a whole observation needs an idle workspace, a streamed
    /// frame is in the one it completed in: lend a fresh one and poll again), or if
    /// policy-core refused it (dropped, counted and reported as a frame refusal). The new
    /// target drives from the next [`Self::poll`].
    pub fn decide<'s>(
        &mut self,
        ws: &mut Workspace<'s, 'w>,
        d: &Decision,
        now: Instant,
    ) -> Option<StepOutput>
    where
        'm: 's,
    {
        let held = self.core.held.filter(|h| h.held.id == d.observation)?;
        let model: &'s Model<'w> = self.core.model;
        let core = &mut self.core;
        let stepped = match held.kind {
            Kind::Features => {
                let Workspace::Complete(_) = ws else {
                    return None;
                };
                let Workspace::Complete(frame) = core::mem::replace(ws, Workspace::Spent) else {
                    return None;
                };
                frame.step(&mut core.episode, &d.odometry)
            }
            Kind::Bottleneck | Kind::Scan => {
                let Workspace::Idle(scratch) = ws else {
                    return None;
                };
                let values = core.bottleneck.get(..held.values).unwrap_or(&[]);
                step_values(
                    model,
                    scratch,
                    &mut core.episode,
                    values,
                    held.kind,
                    &d.odometry,
                )
            }
        };
        core.held = None;
        match stepped {
            Ok(out) => {
                core.clock.taken();
                core.on_step(d, out, now);
                core.stepped = Some(out);
                Some(out)
            }
            Err(e) => {
                core.refuse_frame(d.observation, e);
                None
            }
        }
    }

    /// Consumes `input` until it is used up or the workspace is spent; returns the bytes taken.
    fn intake<'s>(&mut self, ws: &mut Workspace<'s, 'w>, input: &[u8], now: Instant) -> usize
    where
        'm: 's,
    {
        let mut consumed = 0;
        self.core.stepped = None;
        self.core.fault = None;
        while !ws.is_spent() {
            let rest = input.get(consumed..).unwrap_or(&[]);
            let (n, received) = self.rx.poll(rest);
            consumed += n;
            let flow = match received {
                Received::Nothing => break,
                Received::Refused(e) => {
                    self.core.note_refusal(e);
                    Flow::Continue
                }
                Received::Message { msg, .. } => self.core.handle(msg, ws, now),
            };
            match flow {
                Flow::Continue => {}
                Flow::Return => break,
                Flow::Hold => {
                    self.rx.hold();
                    break;
                }
            }
        }
        consumed
    }

    /// The decision clock's verdict at `now`: a decision due, or none (a missed one counted
    /// and reported).
    fn due(&mut self, now: Instant) -> Option<Decision> {
        let core = &mut self.core;
        if core.mode != Mode::Running {
            return None;
        }
        // A step while the wheels are forced to stop would feed back an action they never
        // run. A stale frame is what a step cures, and the zones are the paper's safety layer,
        // which training simulates: neither withholds a decision.
        let faults = core.supervisor.faults(self.rx.is_open(), now);
        let forced = faults.0 & FORCED_STOP != 0;
        let held = core.held.map(|h| h.held);
        match core.clock.check(held.as_ref(), forced, now) {
            Outcome::Wait => None,
            Outcome::Due { index, age } => Some(Decision {
                index,
                observation: held.map_or(0, |h| h.id),
                age,
                odometry_seq: core.odom_seq,
                odometry: core.odom,
            }),
            Outcome::Missed {
                first,
                count,
                reason,
            } => {
                core.decisions_missed = core.decisions_missed.wrapping_add(count);
                core.raise(FaultCode::decision_missed(first, reason));
                debug!("decision {} missed ({})", first, reason.code());
                None
            }
        }
    }

    /// The supervised command at `now`, and what the call did.
    fn supervise(&mut self, consumed: usize, due: Option<Decision>, now: Instant) -> Poll {
        let target = match self.core.mode {
            Mode::Running => self.core.target,
            Mode::AwaitingGoal | Mode::Stopped => None,
        };
        let s = self.core.supervisor.update(target, self.rx.is_open(), now);
        let newly_stale = s.faults.0 & !self.faults.0 & STALE_BITS;
        if newly_stale != 0 {
            let stale = FaultCode::SourceStale {
                source: newly_stale,
            };
            self.core.outbox.push(stale);
            // `Poll::fault` keeps what the messages raised, which says more.
            self.core.fault = self.core.fault.or(Some(stale));
        }
        self.faults = s.faults;
        self.command = Command {
            frame: self.core.last_frame,
            odometry: self.core.last_odom_seq,
            action: self.core.last_action,
            v: s.v,
            w: s.w,
        };
        Poll {
            consumed,
            command: self.command,
            faults: s.faults,
            due,
            stepped: self.core.stepped,
            decided: None,
            fault: self.core.fault,
        }
    }

    /// The oldest fault raised and not yet taken, to send up the link; the queue keeps the
    /// latest [`FAULT_QUEUE`].
    pub fn take_fault(&mut self) -> Option<FaultCode> {
        self.core.outbox.pop()
    }

    /// Faults overwritten in the queue before [`Self::take_fault`] took them (wrapping).
    pub fn faults_lost(&self) -> u32 {
        self.core.outbox.lost()
    }

    /// The model-update message (schema 8) received and not yet taken: hand it to
    /// `update::Agent` and send its report up. Until it is taken, the next update message
    /// waits in the receiver (and the poll that meets it returns there), so take it between
    /// polls.
    pub fn take_update(&mut self) -> Option<UpdateMsg<'_>> {
        self.core.update.take()
    }

    /// Frames an uplink message (command, status or fault) into `out` (at least
    /// [`UPLINK_FRAMED`] bytes).
    pub fn encode_uplink(&mut self, msg: &Uplink, out: &mut [u8]) -> Result<usize, WireError> {
        self.uplink.encode(msg, out)
    }
}

/// Steps an observation held as values: a scan through the blob's own projector
/// ([`Kind::Scan`]), a host-computed bottleneck straight into the GRU (any other kind). The
/// one place both the in-line [`Controller::decide`] and a [`StepJob`] step such values.
fn step_values(
    model: &Model<'_>,
    scratch: &mut [f32],
    episode: &mut Episode<'_>,
    values: &[f32],
    kind: Kind,
    odometry: &policy_core::Odometry,
) -> Result<StepOutput, StepError> {
    if kind == Kind::Scan {
        model.step(scratch, episode, Features::F32(values), odometry)
    } else {
        model.step_bottleneck(scratch, episode, values, odometry)
    }
}

impl<'m, 'w> Core<'m, 'w, '_> {
    fn note_refusal(&mut self, e: LinkError) {
        match e {
            LinkError::SchemaMismatch { got, expected } => {
                self.raise(FaultCode::SchemaMismatch { got, expected })
            }
            LinkError::ModelMismatch { got, expected } => {
                self.raise(FaultCode::ModelMismatch { got, expected })
            }
            // Counted by the receiver; a lost chunk shows up as a dropped frame.
            _ => {}
        }
    }

    fn raise(&mut self, fault: FaultCode) {
        self.fault = Some(fault);
        self.outbox.push(fault);
    }

    fn drop_frame(&mut self, frame: u32, reason: DropReason) {
        self.frames_dropped = self.frames_dropped.wrapping_add(1);
        self.raise(FaultCode::frame_dropped(frame, reason));
        debug!("frame {} dropped ({})", frame, reason.code());
    }

    /// policy-core refused the frame: the error's kind goes up the link with the drop.
    fn refuse_frame(&mut self, frame: u32, e: StepError) {
        let kind = StepErrorKind::from(&e);
        self.frames_dropped = self.frames_dropped.wrapping_add(1);
        self.raise(FaultCode::frame_refused(frame, kind));
        warn!("policy-core refused frame {} ({})", frame, kind.code());
    }

    /// Whether a completed observation may wait for a decision: an episode runs and it is
    /// newer than the last one held or stepped on.
    fn admit(&mut self, frame: u32) -> bool {
        if self.mode != Mode::Running || !self.episode.is_started() {
            self.drop_frame(frame, DropReason::NotReady);
            return false;
        }
        let older = |last: Option<u32>| last.is_some_and(|l| !newer(frame, l));
        if older(self.last_stepped) || older(self.held.map(|h| h.held.id)) {
            self.drop_frame(frame, DropReason::Outdated);
            return false;
        }
        true
    }

    /// A newer observation replaces the held one (the freshest wins).
    fn hold(&mut self, held: Observation) {
        if self.held.is_some() {
            self.superseded = self.superseded.wrapping_add(1);
        }
        self.held = Some(held);
    }

    /// Whether a goal's episode id starts a new episode: the first of the session, or newer
    /// than the current one. A repeat, a reordered or replayed goal changes nothing.
    fn starts_episode(&self, episode: u32) -> bool {
        self.episode_id.is_none_or(|cur| newer(episode, cur))
    }

    fn handle<'s>(&mut self, msg: Downlink<'_>, ws: &mut Workspace<'s, 'w>, now: Instant) -> Flow
    where
        'm: 's,
    {
        match msg {
            Downlink::Hello(h) => {
                if self.session != Some(h.session) {
                    // A new host: its episode and observation ids start afresh.
                    self.session = Some(h.session);
                    self.starts = self.starts.wrapping_add(1);
                    self.episode_id = None;
                    self.last_stepped = None;
                    self.held = None;
                    self.parts.reset();
                }
                Flow::Continue
            }
            Downlink::FeatureChunk(c) => self.on_chunk(&c, ws, now),
            Downlink::Bottleneck(b) => self.on_bottleneck(&b, ws, now),
            Downlink::BottleneckPart(p) => self.on_part(&p, ws, now),
            Downlink::Scan(s) => self.on_scan(&s, ws, now),
            Downlink::Odometry(o) => {
                self.odom = o.into();
                self.odom_seq = o.seq;
                self.supervisor.feed(Source::Odometry, now);
                Flow::Continue
            }
            Downlink::Goal(g) => {
                if self.starts_episode(g.episode) {
                    let started = self.episode.start(PolarGoal { r: g.r, phi: g.phi });
                    self.on_episode_start(started, g.episode, now);
                }
                Flow::Continue
            }
            Downlink::AnchoredGoal(g) => {
                if self.starts_episode(g.episode) {
                    let started = self.episode.start_at(g.goal(), g.start());
                    self.on_episode_start(started, g.episode, now);
                }
                Flow::Continue
            }
            Downlink::Lidar(scan) => {
                self.supervisor.set_scan(scan, now);
                Flow::Continue
            }
            Downlink::Heartbeat(_) => {
                self.supervisor.feed(Source::Heartbeat, now);
                Flow::Continue
            }
            Downlink::Stop(s) => {
                self.on_stop(s.episode);
                Flow::Continue
            }
            // The storage is the caller's: the message waits in the inbox (schema 8); one
            // arriving while another waits is held in the receiver for the next poll.
            Downlink::UpdateBegin(b) => self.inbox(|i| i.put_begin(&b)),
            Downlink::UpdateChunk(c) => self.inbox(|i| i.put_chunk(&c)),
            Downlink::UpdateFinish => self.inbox(UpdateInbox::put_finish),
        }
    }

    fn inbox(&mut self, put: impl FnOnce(&mut UpdateInbox) -> bool) -> Flow {
        if self.update.is_full() {
            Flow::Hold
        } else {
            put(&mut self.update);
            Flow::Continue
        }
    }

    /// The host's stop: the running episode ends as the stop action ends it, so `supervise`
    /// ramps the wheels down from this poll, no decision falls due and no step job's result
    /// applies (`finish` wants `Running`). A stop for an older episode than the current one
    /// (replayed, reordered) changes nothing; one for a newer id stops the current episode,
    /// whose Goal the host may have sent but the controller not yet seen.
    fn on_stop(&mut self, episode: u32) {
        let Some(cur) = self.episode_id else {
            return;
        };
        if self.mode != Mode::Running || newer(cur, episode) {
            return;
        }
        self.end_episode();
        info!("host stop: episode {} over", cur);
    }

    /// The running episode is over (the stop action or the host's Stop): the wheels ramp down
    /// from this poll, no decision falls due, and what was held for the next decision is let
    /// go (a step job's stop action can end the episode while a newer observation waits).
    fn end_episode(&mut self) {
        self.mode = Mode::Stopped;
        self.clock.stop();
        self.target = None;
        self.held = None;
    }

    fn on_episode_start(&mut self, started: Result<(), StepError>, episode: u32, now: Instant) {
        match started {
            Ok(()) => {
                self.mode = Mode::Running;
                self.starts = self.starts.wrapping_add(1);
                self.episode_id = Some(episode);
                self.target = None;
                self.last_action = Command::action_code(self.episode.previous_action());
                // A frame seen before this goal says nothing about the new episode.
                self.supervisor.forget(Source::Frame);
                self.held = None;
                self.clock.start(now);
                info!("episode {} started", episode);
            }
            Err(_) => warn!("goal refused"),
        }
    }

    /// A frame in progress is abandoned: if it had tokens, the workspace is spent.
    fn abandon<'s>(&mut self, ws: &mut Workspace<'s, 'w>, frame: u32, reason: DropReason) {
        self.drop_frame(frame, reason);
        if !ws.is_fresh() {
            *ws = Workspace::Spent;
        }
    }

    fn on_chunk<'s>(
        &mut self,
        c: &FeatureChunk<'_>,
        ws: &mut Workspace<'s, 'w>,
        now: Instant,
    ) -> Flow
    where
        'm: 's,
    {
        if self.takes_scans() {
            // Counted once per frame, at its first chunk; the rest are part of that drop.
            if c.index == 0 {
                self.drop_frame(c.frame, DropReason::WrongInput);
            }
            return Flow::Continue;
        }
        if c.index == 0 {
            if let Some(old) = self.reassembly.abort() {
                self.abandon(ws, old, DropReason::MissingChunk);
            }
            if let Workspace::Complete(_) = ws {
                // The frame waiting for its decision gives way to the newer one.
                *ws = Workspace::Spent;
                self.superseded = self.superseded.wrapping_add(1);
                self.held = None;
                return Flow::Hold;
            }
            if !ws.is_fresh() {
                *ws = Workspace::Spent;
                return Flow::Hold;
            }
        }
        let last = match self.reassembly.on_chunk(c) {
            Verdict::Orphan => return Flow::Continue,
            Verdict::Drop { frame, reason } => {
                self.abandon(ws, frame, reason);
                return if ws.is_spent() {
                    Flow::Return
                } else {
                    Flow::Continue
                };
            }
            Verdict::Push { last, .. } => last,
        };
        // Take the workspace out (leaving it spent) and put it back only where it stays usable.
        let model: &'s Model<'w> = self.model;
        let mut frame = match core::mem::replace(ws, Workspace::Spent) {
            Workspace::Idle(scratch) => match model.begin_frame(scratch) {
                Ok(frame) => frame,
                Err(e) => {
                    self.reassembly.abort();
                    self.refuse_frame(c.frame, e);
                    return Flow::Return;
                }
            },
            Workspace::Streaming(frame) => frame,
            Workspace::Complete(_) | Workspace::Spent => {
                self.reassembly.abort();
                self.drop_frame(c.frame, DropReason::NoWorkspace);
                return Flow::Return;
            }
        };
        if let Err(e) = frame.push(Features::F16Le(c.data)) {
            self.reassembly.abort();
            self.refuse_frame(c.frame, e);
            // A refused push leaves the frame as it was: with no tokens yet it is still fresh.
            if frame.tokens() == 0 {
                *ws = Workspace::Streaming(frame);
            }
            return Flow::Return;
        }
        if !last {
            *ws = Workspace::Streaming(frame);
            return Flow::Continue;
        }
        if !self.admit(c.frame) {
            return Flow::Return;
        }
        *ws = Workspace::Complete(frame);
        self.hold(Observation {
            held: Held {
                id: c.frame,
                completed: now,
            },
            kind: Kind::Features,
            values: 0,
        });
        Flow::Continue
    }

    fn on_bottleneck(
        &mut self,
        b: &BottleneckFrame<'_>,
        ws: &mut Workspace<'_, 'w>,
        now: Instant,
    ) -> Flow {
        let values = b.data.chunks_exact(4);
        let n = values.len();
        let values = values.map(|v| f32::from_le_bytes([v[0], v[1], v[2], v[3]]));
        self.on_whole(b.frame, Kind::Bottleneck, values, n, ws, now)
    }

    /// A part of a parted bottleneck: held until the observation completes (its lost parts
    /// rebuilt from parity), then a whole observation as a `Bottleneck` is.
    fn on_part(
        &mut self,
        p: &BottleneckPart<'_>,
        ws: &mut Workspace<'_, 'w>,
        now: Instant,
    ) -> Flow {
        let out = self.parts.on_part(p);
        if let Some((frame, reason)) = out.dropped {
            self.drop_frame(frame, reason);
        }
        let Some(done) = out.completed else {
            return Flow::Continue;
        };
        if done.recovered > 0 {
            self.recovered = self.recovered.wrapping_add(1);
        }
        if !self.accept_whole(done.frame, ws) {
            return Flow::Continue;
        }
        let values = self.parts.bytes(done.len).chunks_exact(4);
        let n = values.len();
        for (dst, v) in self.bottleneck.iter_mut().zip(values) {
            *dst = f32::from_le_bytes([v[0], v[1], v[2], v[3]]);
        }
        self.hold_whole(done.frame, Kind::Bottleneck, n, ws, now)
    }

    /// Whether the model's observation is a lidar scan rather than ViT features.
    fn takes_scans(&self) -> bool {
        matches!(self.model.config().projector, Projector::Lidar { .. })
    }

    /// A lidar agent's whole observation in one message: widened to metres, then one step.
    fn on_scan(&mut self, s: &Scan<'_>, ws: &mut Workspace<'_, 'w>, now: Instant) -> Flow {
        if !self.takes_scans() {
            self.drop_frame(s.frame, DropReason::WrongInput);
            return Flow::Continue;
        }
        let n = s.beams().min(self.bottleneck.len());
        self.on_whole(s.frame, Kind::Scan, s.ranges_m(), n, ws, now)
    }

    /// A whole observation in one message (`n` of `values` used): it abandons a frame in
    /// progress (and gives way over a complete one), and is held for the next decision.
    fn on_whole(
        &mut self,
        frame: u32,
        kind: Kind,
        values: impl Iterator<Item = f32>,
        n: usize,
        ws: &mut Workspace<'_, 'w>,
        now: Instant,
    ) -> Flow {
        if !self.accept_whole(frame, ws) {
            return Flow::Continue;
        }
        for (dst, v) in self.bottleneck.iter_mut().zip(values) {
            *dst = v;
        }
        self.hold_whole(frame, kind, n, ws, now)
    }

    /// A whole observation arrived: a frame in progress is abandoned; whether it is admitted
    /// (a complete feature frame waiting then gives way: the workspace is spent).
    fn accept_whole(&mut self, frame: u32, ws: &mut Workspace<'_, 'w>) -> bool {
        if let Some(old) = self.reassembly.abort() {
            self.abandon(ws, old, DropReason::MissingChunk);
        }
        if !self.admit(frame) {
            return false;
        }
        if let Workspace::Complete(_) = ws {
            *ws = Workspace::Spent;
        }
        true
    }

    /// Holds the whole observation now in `bottleneck` (`n` values) for the next decision.
    fn hold_whole(
        &mut self,
        frame: u32,
        kind: Kind,
        n: usize,
        ws: &mut Workspace<'_, 'w>,
        now: Instant,
    ) -> Flow {
        self.hold(Observation {
            held: Held {
                id: frame,
                completed: now,
            },
            kind,
            values: n,
        });
        if ws.is_spent() {
            Flow::Return
        } else {
            Flow::Continue
        }
    }

    fn on_step(&mut self, d: &Decision, out: StepOutput, now: Instant) {
        self.frames_stepped = self.frames_stepped.wrapping_add(1);
        self.supervisor.feed(Source::Frame, now);
        self.last_frame = d.observation;
        self.last_odom_seq = d.odometry_seq;
        self.last_stepped = Some(d.observation);
        self.last_action = Command::action_code(self.episode.previous_action());
        if self.model.is_stop(out.action) {
            // The stop action ends the episode (the paper's success condition).
            self.end_episode();
            info!("stop action: episode over");
        } else {
            self.target = Some(out.velocity);
        }
    }
}
