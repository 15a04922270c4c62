//! The host's `Downlink::Stop` (schema 7): mid-episode it ends the episode at once, so the
//! supervised output ramps to zero within the limiter's stop time (not after the watchdog's
//! frame deadline) and no decision is taken (no `Command` uplink) until a new Goal; a Stop for
//! an older episode changes nothing; a Goal with a newer id drives again.

mod common;

use common::*;
use firmware_bridge::host::LinkHost;
use firmware_bridge::wire::{Mode, Odometry};
use firmware_bridge::{Controller, Instant, SupervisorConfig, Workspace};

const TICK_MS: u64 = 33;
const BEAMS: usize = 36;

/// What the controller did over some ticks.
#[derive(Default)]
struct Seen {
    /// `(ms, v, w)` of the last poll of each tick.
    commands: Vec<(u64, f32, f32)>,
    decisions: usize,
}

/// One tick of a robot's host at `now`: odometry, lidar zones clear, heartbeat, a scan every
/// third tick (about 10 Hz), then what `extra` frames (a goal, a stop: after the tick's own
/// packets, so in seq order); polls until the input is used.
struct Host {
    link: LinkHost,
    robot: Robot,
    frame: u32,
    now: u64,
}

impl Host {
    fn tick(
        &mut self,
        ctl: &mut Controller<'_, '_, '_>,
        scratch: &mut [f32],
        extra: impl FnOnce(&mut LinkHost) -> Vec<u8>,
        seen: &mut Seen,
    ) {
        let mut wire = self.link.odometry(self.robot.odom).unwrap();
        wire.extend(self.link.lidar(clear_scan()).unwrap());
        wire.extend(self.link.heartbeat(self.now as u32).unwrap());
        if self.now.is_multiple_of(3 * TICK_MS) {
            self.frame += 1;
            wire.extend(self.link.scan(self.frame, &[3000; BEAMS]).unwrap());
        }
        wire.extend(extra(&mut self.link));
        let mut cursor = 0;
        let mut last = None;
        while cursor < wire.len() || last.is_none() {
            let mut ws = Workspace::new(scratch);
            let p = ctl.poll_and_decide(&mut ws, &wire[cursor..], Instant::from_millis(self.now));
            cursor += p.consumed;
            seen.decisions += usize::from(p.decided.is_some());
            last = Some(p.command);
        }
        let c = last.unwrap();
        seen.commands.push((self.now, c.v, c.w));
        self.robot.drive(c.v, c.w, TICK_MS as f32 / 1000.0);
        self.now += TICK_MS;
    }

    fn ticks(&mut self, ctl: &mut Controller<'_, '_, '_>, scratch: &mut [f32], n: usize) -> Seen {
        let mut seen = Seen::default();
        for _ in 0..n {
            self.tick(ctl, scratch, |_| Vec::new(), &mut seen);
        }
        seen
    }
}

#[test]
fn a_stop_mid_episode_ramps_to_zero_at_once_and_no_decision_follows_until_a_goal() {
    let config = lidar();
    let blob = random_blob(&config, 11, -6.0);
    let model = policy_core::Model::from_bytes(blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&model);
    let supervisor = SupervisorConfig::default();
    let mut ctl = Controller::new(&model, &mut hidden, supervisor).unwrap();
    let mut host = Host {
        link: LinkHost::new(),
        robot: Robot {
            odom: Odometry::default(),
        },
        frame: 0,
        now: 0,
    };
    // The Hello first, on its own: sensors before it would be refused.
    let hello = host.link.hello(1, ModelId::of_model(&model)).unwrap();
    let mut ws = Workspace::new(&mut scratch);
    let p = ctl.poll_and_decide(&mut ws, &hello, Instant::from_millis(0));
    assert_eq!(p.consumed, hello.len());
    let goal = |l: &mut LinkHost| l.goal(1, 8.0, 0.2).unwrap();
    let mut seen = Seen::default();
    host.tick(&mut ctl, &mut scratch, goal, &mut seen);
    let driving = host.ticks(&mut ctl, &mut scratch, 90);
    assert_eq!(ctl.mode(), Mode::Running);
    assert!(driving.decisions >= 8, "{} decisions", driving.decisions);
    let moving = driving.commands.last().unwrap();
    assert!(
        moving.1.abs() + moving.2.abs() > 0.05,
        "the robot drives before the stop: {moving:?}"
    );

    // A Stop for an older episode (replayed) changes nothing.
    let stale = |l: &mut LinkHost| l.stop(0).unwrap();
    let mut after_stale = Seen::default();
    host.tick(&mut ctl, &mut scratch, stale, &mut after_stale);
    assert_eq!(ctl.mode(), Mode::Running);

    // The stop: mode Stopped in the very poll that reads it, the output never grows again and
    // stands within the limiter's stop time (plus the tick it arrives in), far inside the
    // frame deadline after which the watchdog alone would stop it.
    let stop = |l: &mut LinkHost| l.stop(1).unwrap();
    let mut stopping = Seen::default();
    let stopped_at = host.now;
    host.tick(&mut ctl, &mut scratch, stop, &mut stopping);
    assert_eq!(ctl.mode(), Mode::Stopped);
    assert_eq!(ctl.status().mode, Mode::Stopped.code());
    assert_eq!(ctl.status().episode, 1);
    let rest = host.ticks(&mut ctl, &mut scratch, 60);
    stopping.commands.extend(rest.commands);
    stopping.decisions += rest.decisions;
    assert_eq!(
        stopping.decisions, 0,
        "no decision (no Command uplink) after the stop"
    );
    let stop_ms = (supervisor.limits.sanitized().stop_time_secs() * 1000.0).ceil() as u64;
    let deadline_ms = supervisor.deadlines.frame.micros() / 1000;
    assert!(
        stop_ms + TICK_MS < deadline_ms,
        "{stop_ms} ms vs {deadline_ms} ms"
    );
    let mut speed = moving.1.abs();
    for &(ms, v, w) in &stopping.commands {
        assert!(
            v.abs() <= speed + 1e-6,
            "speed grew after the stop at {ms} ms: {v}"
        );
        speed = v.abs();
        if ms >= stopped_at + stop_ms + TICK_MS {
            assert_eq!(
                (v, w),
                (0.0, 0.0),
                "still moving {} ms after the stop",
                ms - stopped_at
            );
        }
    }
    // A repeat of the stop changes nothing either.
    let mut repeat = Seen::default();
    host.tick(&mut ctl, &mut scratch, stop, &mut repeat);
    assert_eq!((ctl.mode(), repeat.decisions), (Mode::Stopped, 0));
    // Every packet was taken in order: none refused, none lost, none malformed.
    let c = ctl.counters();
    assert_eq!(
        (
            c.refused_before_hello,
            c.stale_or_duplicate,
            c.lost,
            c.malformed
        ),
        (0, 0, 0, 0)
    );

    // A newer goal starts episode 2 as today: decisions and motion again.
    let goal = |l: &mut LinkHost| l.goal(2, 8.0, 0.2).unwrap();
    let mut resumed = Seen::default();
    host.tick(&mut ctl, &mut scratch, goal, &mut resumed);
    let more = host.ticks(&mut ctl, &mut scratch, 60);
    assert_eq!(ctl.mode(), Mode::Running);
    assert_eq!(ctl.episode_id(), Some(2));
    assert!(resumed.decisions + more.decisions >= 5);
    assert!(more.commands.iter().any(|c| c.1.abs() + c.2.abs() > 0.05));
}

#[test]
fn a_stop_before_any_goal_or_for_a_newer_episode() {
    with_controller(&lidar(), 3, -6.0, |ctl, scratch, id| {
        let mut link = LinkHost::new();
        let mut wire = link.hello(1, id).unwrap();
        wire.extend(link.stop(5).unwrap());
        let mut cursor = 0;
        while cursor < wire.len() {
            let mut ws = Workspace::new(scratch);
            cursor += ctl
                .poll_and_decide(&mut ws, &wire[cursor..], Instant::from_millis(1))
                .consumed;
        }
        // Nothing runs: nothing to stop; the controller still waits for a goal.
        assert_eq!(ctl.mode(), Mode::AwaitingGoal);
        let mut wire = link.goal(1, 3.0, 0.0).unwrap();
        // The host's goal 2 raced ahead of the controller: its stop still stops episode 1.
        wire.extend(link.stop(2).unwrap());
        let mut cursor = 0;
        while cursor < wire.len() {
            let mut ws = Workspace::new(scratch);
            cursor += ctl
                .poll_and_decide(&mut ws, &wire[cursor..], Instant::from_millis(2))
                .consumed;
        }
        assert_eq!(ctl.mode(), Mode::Stopped);
        assert_eq!(ctl.counters().malformed, 0);
    });
}
