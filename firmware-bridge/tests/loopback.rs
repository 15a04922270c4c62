//! Host -> link bytes -> bridge -> policy -> command, against policy-core called directly on
//! the same inputs: on a clean link the bridge's steps are exactly policy-core's.

mod common;

use common::*;
use firmware_bridge::control::Poll;
use firmware_bridge::host::LinkHost;
use firmware_bridge::wire::Odometry;
use firmware_bridge::Mode;
use policy_core::{Episode, Features, Model, PolarGoal, Pose, StepOutput};
use test_support::STOP_ACTION;

/// The host's projector bottleneck, from a frame's f16 features.
type BottleneckFn = Box<dyn FnMut(&[u8]) -> Vec<f32>>;

const TICK_MS: u64 = 10;
/// Just outside the 2 m reset radius, so the reset near the goal fires once the robot moves
/// towards it.
const GOAL: PolarGoal = PolarGoal { r: 2.1, phi: 0.0 };
const FRAME_MS: u64 = 330;

/// A clean host: hello, a goal, then odometry at 50 Hz, lidar at 20 Hz, heartbeat at 5 Hz,
/// and a frame (chunked features or a host-side bottleneck) every 330 ms. Records what each
/// frame was stepped with, so the reference can replay it.
struct CleanHost {
    host: LinkHost,
    rng: Rng,
    config: policy_core::Config,
    model_id: ModelId,
    robot: Robot,
    last_odom: Odometry,
    bottleneck_of: Option<BottleneckFn>,
    /// Where the episode starts in the odometry frame: with one, the goal is an
    /// `AnchoredGoal` and the odometry sent is absolute; without, a `Goal` and relative.
    start: Option<Pose>,
    tokens_per_chunk: usize,
    next_frame: u32,
    /// Every frame's features, by id.
    sent: Vec<Vec<u8>>,
    /// Every odometry reading sent, by seq (the host end numbers them from 1).
    odometry: Vec<Odometry>,
    /// (frame, odometry seq) of every decision the controller took.
    decided: Vec<(u32, u32)>,
    steps: Vec<StepOutput>,
    commands: Vec<(f32, f32)>,
}

impl Scenario for CleanHost {
    fn arrive(&mut self, now: u64, wire: &mut Vec<u8>) {
        if now == 0 {
            wire.extend(self.host.hello(7, self.model_id).unwrap());
            let goal = match self.start {
                Some(start) => self.host.anchored_goal(1, GOAL.r, GOAL.phi, start),
                None => self.host.goal(1, GOAL.r, GOAL.phi),
            };
            wire.extend(goal.unwrap());
        }
        if now.is_multiple_of(20) {
            self.last_odom = match self.start {
                Some(start) => absolute(start, self.robot.odom),
                None => self.robot.odom,
            };
            wire.extend(self.host.odometry(self.last_odom).unwrap());
            assert_eq!(
                self.host.last_odometry_seq() as usize,
                self.odometry.len() + 1
            );
            self.odometry.push(self.last_odom);
        }
        if now.is_multiple_of(50) {
            wire.extend(self.host.lidar(clear_scan()).unwrap());
        }
        if now.is_multiple_of(200) {
            wire.extend(self.host.heartbeat(now as u32).unwrap());
        }
        if now.is_multiple_of(FRAME_MS) && now > 0 {
            let features = random_features(&mut self.rng, &self.config);
            let id = self.next_frame;
            self.next_frame += 1;
            match &mut self.bottleneck_of {
                Some(f) => {
                    let b = f(&features);
                    wire.extend(self.host.bottleneck(id, &b).unwrap());
                }
                None => {
                    let chunks = self.host.features(
                        id,
                        &features,
                        self.config.embed_dim,
                        self.tokens_per_chunk,
                    );
                    wire.extend(chunks.unwrap());
                }
            }
            self.sent.push(features);
        }
    }

    fn observe(&mut self, _now: u64, poll: &Poll) {
        if let Some(s) = poll.stepped {
            self.steps.push(s);
            let d = poll.decided.expect("a step names its decision");
            // The command says which observation and which reading the decision used.
            assert_eq!(
                (poll.command.frame, poll.command.odometry),
                (d.observation, d.odometry_seq)
            );
            self.decided.push((d.observation, d.odometry_seq));
        }
        self.commands.push((poll.command.v, poll.command.w));
        self.robot
            .drive(poll.command.v, poll.command.w, TICK_MS as f32 * 1e-3);
    }
}

fn new_host(config: policy_core::Config, model_id: ModelId) -> CleanHost {
    CleanHost {
        host: LinkHost::new(),
        rng: Rng::new(99),
        config,
        model_id,
        robot: Robot::default(),
        last_odom: Odometry::default(),
        bottleneck_of: None,
        start: None,
        tokens_per_chunk: 3,
        next_frame: 0,
        sent: Vec::new(),
        odometry: Vec::new(),
        decided: Vec::new(),
        steps: Vec::new(),
        commands: Vec::new(),
    }
}

/// The robot's relative pose `rel` as the absolute odometry of a robot that started at `start`.
fn absolute(start: Pose, rel: Odometry) -> Odometry {
    let (s, c) = f64::from(start.theta).sin_cos();
    let (x, y) = (f64::from(rel.x), f64::from(rel.y));
    Odometry {
        x: (f64::from(start.x) + c * x - s * y) as f32,
        y: (f64::from(start.y) + s * x + c * y) as f32,
        theta: start.theta + rel.theta,
        ..rel
    }
}

/// policy-core stepped directly on what the controller decided on: each decision's frame and
/// odometry reading, as the host sent them.
fn reference(model: &Model<'_>, host: &CleanHost, start: Option<Pose>) -> Vec<StepOutput> {
    let (mut scratch, mut hidden) = buffers(model);
    let mut episode = Episode::new(model.config(), &mut hidden).unwrap();
    match start {
        Some(pose) => episode.start_at(GOAL, pose).unwrap(),
        None => episode.start(GOAL).unwrap(),
    }
    let mut out = Vec::new();
    for &(frame, seq) in &host.decided {
        let features = &host.sent[frame as usize];
        let odom = host.odometry[seq as usize - 1];
        let s = model
            .step(
                &mut scratch,
                &mut episode,
                Features::F16Le(features),
                &odom.into(),
            )
            .unwrap();
        out.push(s);
        if s.velocity == (0.0, 0.0) {
            break;
        }
    }
    out
}

fn check_parity(projector_config: policy_core::Config, bottleneck: bool) {
    check_parity_from(projector_config, bottleneck, None)
}

fn check_parity_from(projector_config: policy_core::Config, bottleneck: bool, start: Option<Pose>) {
    let blob = random_blob(&projector_config, 11, -4.0);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&model);
    let mut ctl = controller(&model, &mut hidden);
    let mut host = new_host(projector_config, ModelId::of_model(&model));
    host.start = start;
    if bottleneck {
        // The host runs the projector's bottleneck (here: policy-core itself, as host-tools
        // would), and ships the f32 values.
        let blob2 = blob.clone();
        host.bottleneck_of = Some(Box::new(move |features: &[u8]| {
            let m = Model::from_bytes(blob2.as_bytes()).unwrap();
            let mut s = vec![0.0; m.requirements().scratch_f32];
            m.project(&mut s, Features::F16Le(features))
                .unwrap()
                .bottleneck()
                .to_vec()
        }));
    }
    // 20 s: about 60 frames.
    run(&mut ctl, &mut scratch, &mut host, TICK_MS, 20_000);
    let want = reference(&model, &host, start);
    assert!(want.len() >= 10, "only {} reference steps", want.len());
    let got = &host.steps;
    assert_eq!(got.len(), want.len(), "steps taken");
    // Every frame was decided on, once, in order (frames every 330 ms against decisions every
    // 333 ms: each is due within 250 ms of its frame), with the newest reading.
    let frames: Vec<u32> = host.decided.iter().map(|d| d.0).collect();
    let expected: Vec<u32> = (0..frames.len() as u32).collect();
    assert_eq!(frames, expected);
    assert!(host.decided.iter().all(|&(_, seq)| seq > 0));
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_eq!(g, w, "step {i} differs");
    }
    // policy-core's episode reset near the goal fired once, and the bridge passed it through
    // untouched (the outputs, `reset` included, are compared below).
    assert_eq!(want.iter().filter(|s| s.reset).count(), 1, "one reset");
    let c = ctl.counters();
    assert_eq!(c.frames_dropped, 0);
    // Only the first decision, due at the goal before any frame, finds nothing to step on
    // (unless the stop action ended the episode before the last frame).
    assert_eq!(c.decisions_missed, 1);
    assert_eq!(c.crc_errors + c.framing_errors + c.malformed + c.lost, 0);
    // The robot moved (the commands were not all zero) and the supervisor kept the limits.
    assert!(host.commands.iter().any(|&(v, _)| v > 0.1));
    if want.last().map(|s| s.velocity) == Some((0.0, 0.0)) {
        assert_eq!(ctl.mode(), Mode::Stopped);
    }
}

#[test]
fn chunked_features_step_exactly_like_policy_core() {
    check_parity(cap(), false);
}

#[test]
fn pap_features_step_exactly_like_policy_core() {
    check_parity(pap(), false);
}

#[test]
fn host_bottleneck_frames_step_exactly_like_policy_core() {
    check_parity(pap(), true);
}

#[test]
fn an_anchored_goal_takes_absolute_odometry_like_policy_core() {
    // A robot whose odometry reads (-41.3, 17.9, 2.2 rad) when the episode starts.
    let start = Pose {
        x: -41.3,
        y: 17.9,
        theta: 2.2,
    };
    check_parity_from(cap(), false, Some(start));
}

#[test]
fn the_stop_action_ends_the_episode_and_the_robot_stands() {
    let config = cap();
    let blob = random_blob(&config, 5, 50.0);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&model);
    let mut ctl = controller(&model, &mut hidden);
    let mut host = new_host(config, ModelId::of_model(&model));
    run(&mut ctl, &mut scratch, &mut host, TICK_MS, 3_000);
    assert_eq!(host.steps.len(), 1, "no steps after the stop action");
    assert_eq!(host.steps[0].action, STOP_ACTION);
    assert_eq!(ctl.mode(), Mode::Stopped);
    assert!(host.commands.iter().all(|&c| c == (0.0, 0.0)));
    assert!(
        ctl.counters().frames_dropped >= 5,
        "later frames are refused"
    );
}
