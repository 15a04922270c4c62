//! A step taken out of the controller (`begin`, `StepJob::run`, `finish`; issue 25): it
//! gives the bits `decide` gives, the supervisor keeps supervising while it is out (a stop
//! zone entered then holds the robot before the result is back), and a result for another
//! episode, or older than a decision period, never drives.

mod common;

use common::*;
use firmware_bridge::control::{Decision, Poll};
use firmware_bridge::host::LinkHost;
use firmware_bridge::wire::{LidarSummary, Odometry, LIDAR_SECTORS};
use firmware_bridge::{Controller, Faults, Instant, Mode, StepJob, Workspace};
use policy_core::Model;

fn at(ms: u64) -> Instant {
    Instant::from_millis(ms)
}

/// Hello, a goal and every watchdog fed: what opens an episode.
fn opening(host: &mut LinkHost, id: ModelId, episode: u32) -> Vec<u8> {
    let mut b = host.hello(1, id).unwrap();
    b.extend(host.goal(episode, 4.0, 0.3).unwrap());
    b.extend(keepalive(host, 0));
    b
}

fn keepalive(host: &mut LinkHost, ms: u32) -> Vec<u8> {
    let mut b = host
        .odometry(Odometry {
            x: 0.1,
            y: 0.0,
            theta: 0.05,
            v: 0.2,
            w: 0.0,
            seq: ms,
        })
        .unwrap();
    b.extend(host.lidar(clear_scan()).unwrap());
    b.extend(host.heartbeat(ms).unwrap());
    b
}

/// Polls (without deciding) until `bytes` are consumed or the workspace is spent.
fn feed<'m: 's, 's, 'w>(
    ctl: &mut Controller<'m, 'w, '_>,
    ws: &mut Workspace<'s, 'w>,
    bytes: &[u8],
    now: Instant,
) -> Poll {
    let mut at = 0;
    loop {
        let p = ctl.poll(ws, &bytes[at..], now);
        at += p.consumed;
        if at >= bytes.len() || p.consumed == 0 || ws.is_spent() {
            return p;
        }
    }
}

struct Rig {
    blob: policy_core::AlignedBuf,
}

impl Rig {
    fn new() -> Self {
        Rig {
            blob: random_blob(&pap(), 11, -4.0),
        }
    }

    fn model(&self) -> Model<'_> {
        Model::from_bytes(self.blob.as_bytes()).unwrap()
    }
}

fn frame_bytes(host: &mut LinkHost, model: &Model<'_>, frame: u32, seed: u64) -> Vec<u8> {
    let c = *model.config();
    let features = random_features(&mut Rng::new(seed), &c);
    host.features(frame, &features, c.embed_dim, 4).unwrap()
}

#[test]
fn a_job_steps_the_bits_decide_steps_and_drives_from_the_next_poll() {
    let rig = Rig::new();
    let model = rig.model();
    let id = ModelId::of_model(&model);
    let (mut s_a, mut h_a) = buffers(&model);
    let (mut s_b, mut h_b) = buffers(&model);
    let (mut s_job, mut h_job) = buffers(&model);
    let mut input = vec![0.0; StepJob::input_f32(&model)];
    let mut a = controller(&model, &mut h_a);
    let mut b = controller(&model, &mut h_b);
    let mut job = StepJob::new(&model, &mut h_job, &mut input).unwrap();
    let mut host = LinkHost::new();
    let mut bytes = opening(&mut host, id, 1);
    bytes.extend(frame_bytes(&mut host, &model, 1, 5));
    for step in 0..3u64 {
        let now = at(10 + step * 334);
        if step > 0 {
            bytes = keepalive(&mut host, now.micros() as u32 / 1000);
            bytes.extend(frame_bytes(&mut host, &model, 1 + step as u32, 5 + step));
        }
        // A: the synchronous loop.
        let mut ws = Workspace::new(&mut s_a);
        let mut cursor = 0;
        let mut stepped = None;
        while stepped.is_none() {
            let p = a.poll_and_decide(&mut ws, &bytes[cursor..], now);
            cursor += p.consumed;
            stepped = p.stepped;
            assert!(
                p.consumed > 0 || stepped.is_some(),
                "step {step}: A never stepped"
            );
        }
        let want = stepped.unwrap();
        let cmd_a = a.command();
        // B: begin at the due poll, run aside, finish one period's fraction later.
        let mut ws = Workspace::new(&mut s_b);
        let p = feed(&mut b, &mut ws, &bytes, now);
        let d = p.due.expect("a decision is due once the frame completes");
        assert!(b.begin(&mut ws, &d, &mut job, now));
        assert!(
            ws.is_spent(),
            "a streamed frame leaves its workspace at begin"
        );
        assert!(job.is_pending());
        // While the job is out the decision is taken: no second one is due.
        let p = b.poll(&mut Workspace::new(&mut s_b), &[], now);
        assert_eq!(p.due, None);
        job.run(&model, &mut s_job);
        let got = b.finish(&mut job, now).expect("the result applies");
        assert!(job.decision().is_none());
        assert_eq!(got.action, want.action, "step {step}");
        let bits = |o: &policy_core::StepOutput| {
            o.logits().iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        };
        assert_eq!(bits(&got), bits(&want), "step {step}");
        assert_eq!(b.episode().hidden(), a.episode().hidden(), "step {step}");
        // The new target drives from the next poll (the limiter's ramp then differs by when
        // it starts); what the command reports of the decision is the same.
        let cmd_b = b.poll(&mut Workspace::new(&mut s_b), &[], now).command;
        let decision = |c: firmware_bridge::wire::Command| (c.frame, c.odometry, c.action);
        assert_eq!(decision(cmd_b), decision(cmd_a), "step {step}");
        assert_eq!(b.counters().frames_stepped, step as u32 + 1);
    }
}

/// What the one-controller tests start from, as `let`s in the test's own scope (they borrow
/// each other, so no function can hand them back): the model, a controller and an empty job
/// over buffers of their own, the link's host end, and `bytes` that open episode 1 and carry
/// frame 1 (features of `seed`); `s` and `s_job` are the scratch of the controller and the job.
macro_rules! one_job {
    ($model:ident, $ctl:ident, $job:ident, $host:ident, $bytes:ident, $s:ident, $s_job:ident, seed $seed:expr) => {
        let rig = Rig::new();
        let $model = rig.model();
        let id = ModelId::of_model(&$model);
        let (mut $s, mut h) = buffers(&$model);
        let (mut $s_job, mut h_job) = buffers(&$model);
        let mut input = vec![0.0; StepJob::input_f32(&$model)];
        let mut $ctl = controller(&$model, &mut h);
        let mut $job = StepJob::new(&$model, &mut h_job, &mut input).unwrap();
        let mut $host = LinkHost::new();
        let mut $bytes = opening(&mut $host, id, 1);
        $bytes.extend(frame_bytes(&mut $host, &$model, 1, $seed));
    };
}

fn blocked_ahead() -> LidarSummary {
    let mut s = clear_scan();
    // The sector straight ahead (sectors run from -pi): an obstacle 0.2 m away.
    s.ranges_mm[LIDAR_SECTORS / 2] = 200;
    s.ranges_mm[LIDAR_SECTORS / 2 - 1] = 200;
    s
}

#[test]
fn the_supervisor_stops_for_a_zone_while_the_job_is_out_and_a_new_episode_drops_its_result() {
    one_job!(model, ctl, job, host, bytes, s, s_job, seed 9);
    let mut ws = Workspace::new(&mut s);
    let p = feed(&mut ctl, &mut ws, &bytes, at(5));
    let d = p.due.unwrap();
    assert!(ctl.begin(&mut ws, &d, &mut job, at(5)));
    // A stop zone 3 ms later, the job still out: the very next poll holds forward motion.
    let stop = host.lidar(blocked_ahead()).unwrap();
    let p = feed(&mut ctl, &mut Workspace::new(&mut s), &stop, at(8));
    assert!(p.faults.contains(Faults::STOP_ZONE), "{:?}", p.faults);
    assert!(p.command.v <= 0.0, "v {}", p.command.v);
    // A new episode starts before the result is back: the result is dropped.
    let goal = host.goal(2, 1.0, 0.0).unwrap();
    feed(&mut ctl, &mut Workspace::new(&mut s), &goal, at(9));
    job.run(&model, &mut s_job);
    let dropped = ctl.counters().frames_dropped;
    assert_eq!(ctl.finish(&mut job, at(20)), None);
    assert_eq!(ctl.counters().frames_dropped, dropped + 1);
    assert_eq!(ctl.counters().frames_stepped, 0);
    assert_eq!(ctl.episode_id(), Some(2));
    assert_eq!(ctl.mode(), Mode::Running);
    assert!(ctl.episode().hidden().iter().all(|&x| x == 0.0));
    assert!(ctl.episode().previous_action().is_none());
}

#[test]
fn a_result_older_than_a_period_never_drives() {
    one_job!(model, ctl, job, host, bytes, s, s_job, seed 3);
    let mut ws = Workspace::new(&mut s);
    let d = feed(&mut ctl, &mut ws, &bytes, at(5)).due.unwrap();
    assert!(ctl.begin(&mut ws, &d, &mut job, at(5)));
    job.run(&model, &mut s_job);
    let period_ms = ctl.decision_config().period.micros() / 1000;
    assert_eq!(ctl.finish(&mut job, at(5 + period_ms + 1)), None);
    assert_eq!(ctl.counters().frames_stepped, 0);
    assert_eq!(ctl.command().frame, 0);
    // A job that holds nothing hands nothing back.
    assert_eq!(ctl.finish(&mut job, at(400)), None);
}

/// A job's stop action ends the episode as the host's Stop does: the observation held while the
/// job was out is let go with it, so a decision on it steps nothing after the stop.
#[test]
fn a_stop_action_from_a_job_lets_go_of_what_was_held_meanwhile() {
    // A policy that always stops.
    let blob = random_blob(&pap(), 11, 50.0);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let id = ModelId::of_model(&model);
    let (mut s, mut h) = buffers(&model);
    let (mut s_next, _) = buffers(&model);
    let (mut s_job, mut h_job) = buffers(&model);
    let mut input = vec![0.0; StepJob::input_f32(&model)];
    let mut ctl = controller(&model, &mut h);
    let mut job = StepJob::new(&model, &mut h_job, &mut input).unwrap();
    let mut host = LinkHost::new();
    let mut bytes = opening(&mut host, id, 1);
    bytes.extend(frame_bytes(&mut host, &model, 1, 4));
    let mut ws = Workspace::new(&mut s);
    let d = feed(&mut ctl, &mut ws, &bytes, at(5)).due.unwrap();
    assert!(ctl.begin(&mut ws, &d, &mut job, at(5)));
    // Frame 2 completes while the job is out: held for the next decision.
    let mut next = Workspace::new(&mut s_next);
    feed(
        &mut ctl,
        &mut next,
        &frame_bytes(&mut host, &model, 2, 6),
        at(8),
    );
    assert!(matches!(next, Workspace::Complete(_)));
    job.run(&model, &mut s_job);
    let out = ctl.finish(&mut job, at(20)).expect("the result applies");
    assert!(model.is_stop(out.action), "action {}", out.action);
    assert_eq!(ctl.mode(), Mode::Stopped);
    let on_held = Decision {
        observation: 2,
        ..d
    };
    assert_eq!(
        ctl.decide(&mut next, &on_held, at(21)).map(|o| o.action),
        None
    );
    assert_eq!(ctl.counters().frames_stepped, 1);
}
