//! The control-loop step: bytes in, a supervised velocity out.
//!
//! policy-core's [`Frame`] borrows the scratch buffer for as long as a frame streams in, and
//! gives it back only by being dropped. So the caller owns the scratch and lends it per frame
//! through a [`Workspace`]; when a frame is complete (or dropped), the workspace is spent and
//! the caller lends the scratch again. A new `begin_frame` resets the projector, so a frame
//! dropped half-way leaves nothing behind.
//!
//! ```ignore
//! let mut scratch = [0f32; SCRATCH];
//! loop {
//!     let mut ws = Workspace::new(&mut scratch);
//!     while !ws.is_spent() {
//!         let poll = controller.poll(&mut ws, rx.pending(), clock.now());
//!         rx.consume(poll.consumed);
//!         wheels.set(poll.command.v, poll.command.w);
//!     }
//! }
//! ```

use policy_core::{Episode, Features, Frame, Model, PolarGoal, Projector, StepError, StepOutput};

use crate::encoder::{framed_len, Encoder};
use crate::fault_queue::{FaultQueue, FAULT_QUEUE};
use crate::identity::ModelId;
use crate::link::{LinkError, Received, Receiver};
use crate::reassembly::{DropReason, Reassembly, Verdict};
use crate::supervisor::{Faults, Source, Supervisor, SupervisorConfig};
use crate::time::Instant;
pub use crate::wire::Mode;
use crate::wire::{
    BottleneckFrame, Command, Downlink, FaultCode, FeatureChunk, LinkCounters, Scan, Status,
    StepErrorKind, Uplink, WireError, MAX_BOTTLENECK_VALUES, MAX_SCAN_BEAMS,
};

/// The scratch buffer, lent to the controller for one frame.
pub enum Workspace<'s, 'w> {
    /// Not yet used: a bottleneck frame can step in it, a feature frame can begin in it.
    Idle(&'s mut [f32]),
    /// A feature frame is streaming in.
    Streaming(Frame<'s, 'w>),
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
            Workspace::Spent => false,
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
    /// The policy step taken in this poll, if any (at most one: poll returns after a step).
    pub stepped: Option<StepOutput>,
    /// The latest fault raised in this poll; every fault also waits in
    /// [`Controller::take_fault`]'s queue.
    pub fault: Option<FaultCode>,
}

/// What a whole-observation message holds: the projector's bottleneck computed on the host,
/// or a lidar agent's scan (its projector runs here).
#[derive(Clone, Copy)]
enum Whole {
    Bottleneck,
    Scan,
}

/// What handling one message asks of the poll loop.
enum Flow {
    Continue,
    /// Return to the caller (a step was taken, or the workspace is spent).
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
    supervisor: Supervisor,
    mode: Mode,
    odom: policy_core::Odometry,
    /// The policy's latest velocity, while an episode runs.
    target: Option<(f32, f32)>,
    last_frame: u32,
    last_action: u8,
    /// A host-computed bottleneck, or a scan's ranges in metres, widened from the wire.
    bottleneck: [f32; MAX_INPUT_VALUES],
    frames_stepped: u32,
    frames_dropped: u32,
    stepped: Option<StepOutput>,
    fault: Option<FaultCode>,
    /// Every fault raised, until the caller takes it for the uplink.
    outbox: FaultQueue<FAULT_QUEUE>,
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

/// f32 values of the largest bottleneck or scan.
const MAX_INPUT_VALUES: usize = if MAX_BOTTLENECK_VALUES > MAX_SCAN_BEAMS {
    MAX_BOTTLENECK_VALUES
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
                supervisor: Supervisor::new(config),
                mode: Mode::AwaitingGoal,
                odom: policy_core::Odometry::default(),
                target: None,
                last_frame: 0,
                last_action: Command::NO_ACTION,
                bottleneck: [0.0; MAX_INPUT_VALUES],
                frames_stepped: 0,
                frames_dropped: 0,
                stepped: None,
                fault: None,
                outbox: FaultQueue::new(),
            },
            command: Command {
                frame: 0,
                action: Command::NO_ACTION,
                v: 0.0,
                w: 0.0,
            },
            faults: Faults(Faults::LINK_CLOSED),
            uplink: Encoder::new(),
        })
    }

    /// Accepts only downlink packets tagged with `key` from now on, and only a Hello of a
    /// session newer than `last_session` ([`Self::last_session`], kept across a restart by
    /// the firmware where it can). Closes the link. See [`crate::auth`].
    #[cfg(feature = "auth-link")]
    pub fn set_link_key(&mut self, key: crate::auth::LinkKey, last_session: Option<u32>) {
        self.rx.set_link_key(key, last_session);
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
            ..*self.rx.counters()
        }
    }

    pub fn status(&self) -> Status {
        Status {
            mode: self.core.mode.code(),
            faults: self.faults.0,
            counters: self.counters(),
        }
    }

    /// One control-loop step at `now`: consumes `input` up to the next policy step (or until
    /// the workspace is spent), then computes the supervised command. Call it at the control
    /// rate even without input: that is what ramps the robot down when inputs stop.
    pub fn poll<'s>(&mut self, ws: &mut Workspace<'s, 'w>, input: &[u8], now: Instant) -> Poll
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
            action: self.core.last_action,
            v: s.v,
            w: s.w,
        };
        Poll {
            consumed,
            command: self.command,
            faults: s.faults,
            stepped: self.core.stepped,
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

    /// Frames an uplink message (command, status or fault) into `out` (at least
    /// [`UPLINK_FRAMED`] bytes).
    pub fn encode_uplink(&mut self, msg: &Uplink, out: &mut [u8]) -> Result<usize, WireError> {
        self.uplink.encode(msg, out)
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

    /// Whether a completed frame may be stepped on.
    fn ready(&self, now: Instant) -> bool {
        self.mode == Mode::Running
            && self.episode.is_started()
            && self.supervisor.is_fresh(Source::Odometry, now)
    }

    fn handle<'s>(&mut self, msg: Downlink<'_>, ws: &mut Workspace<'s, 'w>, now: Instant) -> Flow
    where
        'm: 's,
    {
        match msg {
            Downlink::Hello(_) => Flow::Continue,
            Downlink::FeatureChunk(c) => self.on_chunk(&c, ws, now),
            Downlink::Bottleneck(b) => self.on_bottleneck(&b, ws, now),
            Downlink::Scan(s) => self.on_scan(&s, ws, now),
            Downlink::Odometry(o) => {
                self.odom = o.into();
                self.supervisor.feed(Source::Odometry, now);
                Flow::Continue
            }
            Downlink::Goal(g) => {
                let started = self.episode.start(PolarGoal { r: g.r, phi: g.phi });
                self.on_episode_start(started, g.r);
                Flow::Continue
            }
            Downlink::AnchoredGoal(g) => {
                let started = self.episode.start_at(g.goal(), g.start());
                self.on_episode_start(started, g.r);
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
        }
    }

    fn on_episode_start(&mut self, started: Result<(), StepError>, r: f32) {
        match started {
            Ok(()) => {
                self.mode = Mode::Running;
                self.target = None;
                self.last_action = Command::action_code(self.episode.previous_action());
                // A frame seen before this goal says nothing about the new episode.
                self.supervisor.forget(Source::Frame);
                info!("episode started, goal r {}", r);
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
            Workspace::Spent => {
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
        if !self.ready(now) {
            self.drop_frame(c.frame, DropReason::NotReady);
            return Flow::Return;
        }
        match frame.step(&mut self.episode, &self.odom) {
            Ok(out) => self.on_step(c.frame, out, now),
            Err(e) => self.refuse_frame(c.frame, e),
        }
        Flow::Return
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
        self.on_whole(b.frame, Whole::Bottleneck, values, n, ws, now)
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
        self.on_whole(s.frame, Whole::Scan, s.ranges_m(), n, ws, now)
    }

    /// A whole observation in one message (`n` of `values` used): it abandons a frame in
    /// progress, waits for a fresh workspace, and steps once if the controller is ready.
    fn on_whole(
        &mut self,
        frame: u32,
        kind: Whole,
        values: impl Iterator<Item = f32>,
        n: usize,
        ws: &mut Workspace<'_, 'w>,
        now: Instant,
    ) -> Flow {
        if let Some(old) = self.reassembly.abort() {
            self.abandon(ws, old, DropReason::MissingChunk);
        }
        let Workspace::Idle(scratch) = ws else {
            // Streaming with no tokens yet, or spent: step once the scratch is lent again.
            *ws = Workspace::Spent;
            return Flow::Hold;
        };
        if !self.ready(now) {
            self.drop_frame(frame, DropReason::NotReady);
            return Flow::Continue;
        }
        for (dst, v) in self.bottleneck.iter_mut().zip(values) {
            *dst = v;
        }
        let values = self.bottleneck.get(..n).unwrap_or(&[]);
        let (episode, odom) = (&mut self.episode, &self.odom);
        let stepped = match kind {
            Whole::Bottleneck => self.model.step_bottleneck(scratch, episode, values, odom),
            Whole::Scan => self
                .model
                .step(scratch, episode, Features::F32(values), odom),
        };
        match stepped {
            Ok(out) => {
                self.on_step(frame, out, now);
                Flow::Return
            }
            Err(e) => {
                self.refuse_frame(frame, e);
                Flow::Continue
            }
        }
    }

    fn on_step(&mut self, frame: u32, out: StepOutput, now: Instant) {
        self.frames_stepped = self.frames_stepped.wrapping_add(1);
        self.supervisor.feed(Source::Frame, now);
        self.last_frame = frame;
        self.last_action = Command::action_code(self.episode.previous_action());
        self.stepped = Some(out);
        if self.model.is_stop(out.action) {
            // The stop action ends the episode (the paper's success condition).
            self.mode = Mode::Stopped;
            self.target = None;
            info!("stop action: episode over");
        } else {
            self.target = Some(out.velocity);
        }
    }
}
