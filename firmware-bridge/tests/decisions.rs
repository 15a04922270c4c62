//! The decision clock and idempotent episodes under every fault mix (proptest over the rates
//! of link-model's injector): a lidar agent's host sends 10 Hz scans, 50 Hz odometry and
//! resends its goal every 100 ms; the controller decides every 333 ms. Whatever the faults:
//! no decision uses an observation older than the bound, no observation id is stepped twice
//! or out of order, the goal never restarts a running episode, every command is within the
//! supervisor's limits bit for bit, and a decision due during a forced stop is not taken.

mod common;

use common::Rng;
use common::*;
use firmware_bridge::control::Poll;
use firmware_bridge::host::LinkHost;
use firmware_bridge::supervisor::Limits;
use firmware_bridge::wire::{Downlink, Goal, Odometry};
use firmware_bridge::{DecisionConfig, Duration, Faults, Instant, Mode, Workspace};
use policy_core::Model;
use proptest::prelude::*;
use test_support::{FaultInjector, FaultRates};

const TICK_MS: u64 = 10;

/// What the host sends, and everything the controller decided.
struct LidarHost {
    host: LinkHost,
    inject: FaultInjector,
    rng: Rng,
    model_id: ModelId,
    beams: usize,
    /// When each scan id was sent.
    sent_at: Vec<u64>,
    /// Replays of old goals of this episode, and goals of an older one, now and then.
    replay_goals: bool,
    /// Heartbeats stop in this window (ms): a forced stop.
    silent_heartbeat: Option<(u64, u64)>,
    limits: Limits,
    decided: Vec<(u64, u32, Duration)>,
    /// Polls where a step happened while a forced stop held.
    forced_steps: u32,
    faults_seen: Vec<Faults>,
    restarts: u32,
}

impl LidarHost {
    fn new(model: &Model<'_>, rates: FaultRates, seed: u64) -> Self {
        LidarHost {
            host: LinkHost::new(),
            inject: FaultInjector::new(rates, Rng::new(seed)),
            rng: Rng::new(seed ^ 0x5eed),
            model_id: ModelId::of_model(model),
            beams: model.config().tokens,
            sent_at: Vec::new(),
            replay_goals: false,
            silent_heartbeat: None,
            limits: Limits::default(),
            decided: Vec::new(),
            forced_steps: 0,
            faults_seen: Vec::new(),
            restarts: 0,
        }
    }
}

impl Scenario for LidarHost {
    fn arrive(&mut self, now: u64, wire: &mut Vec<u8>) {
        let mut packets = Vec::new();
        if now.is_multiple_of(100) {
            // Resent until the status says so, as a host does; here simply always.
            packets.push(self.host.hello(1, self.model_id).unwrap());
            packets.push(self.host.goal(7, 4.0, 0.3).unwrap());
            if self.replay_goals && self.rng.chance(0.5) {
                // An older episode's goal, reordered or replayed: never a restart.
                let old = Downlink::Goal(Goal {
                    episode: 6 - (self.rng.below(3) as u32),
                    r: 1.0,
                    phi: 0.0,
                });
                packets.push(self.host.send(&old).unwrap());
            }
        }
        if now.is_multiple_of(20) {
            packets.push(self.host.odometry(Odometry::default()).unwrap());
        }
        if now.is_multiple_of(50) {
            packets.push(self.host.lidar(clear_scan()).unwrap());
        }
        let silent = self
            .silent_heartbeat
            .is_some_and(|(a, b)| (a..b).contains(&now));
        if now.is_multiple_of(100) && !silent {
            packets.push(self.host.heartbeat(now as u32).unwrap());
        }
        if now.is_multiple_of(100) {
            let id = self.sent_at.len() as u32;
            let mm: Vec<u16> = (0..self.beams)
                .map(|_| 300 + self.rng.below(7000) as u16)
                .collect();
            packets.push(self.host.scan(id, &mm).unwrap());
            self.sent_at.push(now);
        }
        self.inject.release(now, wire);
        for p in packets {
            self.inject.send(now, p, wire);
        }
    }

    fn observe(&mut self, now: u64, p: &Poll) {
        let (v, w) = (p.command.v, p.command.w);
        let l = &self.limits;
        // Bit for bit: no ulp above a limit, and never a NaN.
        assert!(v.is_finite() && w.is_finite(), "t={now}");
        assert!(v <= l.v_max && v >= -l.v_reverse_max, "t={now}: v {v}");
        assert!(w <= l.w_max && w >= -l.w_max, "t={now}: w {w}");
        if let Some(d) = p.decided {
            self.decided.push((now, d.observation, d.age));
            let forced = Faults::ODOMETRY_STALE
                | Faults::HEARTBEAT_STALE
                | Faults::LIDAR_STALE
                | Faults::LINK_CLOSED;
            if p.faults.0 & forced != 0 {
                self.forced_steps += 1;
            }
            if p.stepped.is_some_and(|s| s.reset) {
                // policy-core's reset near the goal is not a restart; none is expected here.
                self.restarts += 1;
            }
        }
        self.faults_seen.push(p.faults);
    }
}

struct Run {
    host: LidarHost,
    decisions_missed: u32,
    steps: u32,
    episode: Option<u32>,
    mode: Mode,
    hidden_resets: u32,
}

fn run_lidar(
    rates: FaultRates,
    seed: u64,
    seconds: u64,
    setup: impl FnOnce(&mut LidarHost),
) -> Run {
    let config = lidar();
    let blob = random_blob(&config, 3, -6.0);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&model);
    let mut ctl = controller(&model, &mut hidden);
    let mut host = LidarHost::new(&model, rates, seed);
    setup(&mut host);
    // Counted by watching the episode's previous action go back to none mid-run while the
    // episode id stays what it was: a restart of the running episode. A newer id is a new
    // episode (when the current goal is lost, an older episode's replayed goal can be the first
    // the controller hears, and the current one then starts after it); an id going back is
    // counted as a restart too.
    let mut hidden_resets = 0;
    let mut wire = Vec::new();
    let mut now = 0;
    while now <= seconds * 1000 {
        host.arrive(now, &mut wire);
        let mut cursor = 0;
        loop {
            let mut ws = Workspace::new(&mut scratch);
            let before = ctl.episode().previous_action();
            let episode_before = ctl.episode_id();
            let p = ctl.poll_and_decide(&mut ws, &wire[cursor..], Instant::from_millis(now));
            cursor += p.consumed;
            let episode_after = ctl.episode_id();
            let new_episode = match (episode_before, episode_after) {
                (Some(b), Some(a)) => firmware_bridge::decision::newer(a, b),
                (None, Some(_)) => true,
                _ => false,
            };
            if episode_after != episode_before && !new_episode {
                hidden_resets += 1;
            }
            if before.is_some() && ctl.episode().previous_action().is_none() && !new_episode {
                hidden_resets += 1;
            }
            host.observe(now, &p);
            if cursor == wire.len() && !ws.is_spent() {
                break;
            }
        }
        wire.clear();
        now += TICK_MS;
    }
    let c = ctl.counters();
    Run {
        decisions_missed: c.decisions_missed,
        steps: c.frames_stepped,
        episode: ctl.episode_id(),
        mode: ctl.mode(),
        host,
        hidden_resets,
    }
}

/// The rule's invariants on what was decided.
fn check_decisions(r: &Run, bound: Duration) {
    let mut last: Option<u32> = None;
    for &(t, id, age) in &r.host.decided {
        assert!(age <= bound, "t={t}: scan {id} is {age:?} old");
        // The id names a scan already sent.
        assert!(
            r.host.sent_at[id as usize] <= t,
            "t={t}: scan {id} from the future"
        );
        if let Some(l) = last {
            assert!(id > l, "t={t}: scan {id} after {l}: twice or out of order");
        }
        last = Some(id);
    }
    assert_eq!(r.host.forced_steps, 0, "a step during a forced stop");
}

#[test]
fn a_clean_link_decides_every_333_ms_on_a_scan_at_most_100_ms_old() {
    let r = run_lidar(FaultRates::default(), 1, 20, |_| {});
    check_decisions(&r, Duration::from_millis(100));
    // 20 s at 3 Hz: decisions 0..=59, each on time (due at k * 333.333 ms, polled every 10).
    assert_eq!(r.host.decided.len(), 61);
    for (k, &(t, _, _)) in r.host.decided.iter().enumerate() {
        let due_ms = (k as u64 * 333_333).div_ceil(1000);
        assert_eq!(t, due_ms.div_ceil(TICK_MS) * TICK_MS, "decision {k}");
    }
    assert_eq!(r.decisions_missed, 0);
    assert_eq!((r.episode, r.mode), (Some(7), Mode::Running));
    assert_eq!(r.hidden_resets, 0);
}

#[test]
fn a_silent_heartbeat_withholds_decisions_and_feeds_back_nothing_unexecuted() {
    // Heartbeats stop from 2 s to 4 s: stale after 500 ms, so 2.5..4.1 s is a forced stop.
    let r = run_lidar(FaultRates::default(), 2, 8, |h| {
        h.silent_heartbeat = Some((2000, 4000))
    });
    check_decisions(&r, Duration::from_millis(100));
    let stale: Vec<usize> = r
        .host
        .faults_seen
        .iter()
        .enumerate()
        .filter(|(_, f)| f.contains(Faults::HEARTBEAT_STALE))
        .map(|(i, _)| i)
        .collect();
    assert!(!stale.is_empty(), "the heartbeat never went stale");
    // No decision while stale: between 2.5 s and the first heartbeat at 4 s none was taken,
    // and each missed one was counted.
    let in_stop = r
        .host
        .decided
        .iter()
        .filter(|(t, _, _)| (2510..4000).contains(t))
        .count();
    assert_eq!(in_stop, 0);
    assert!(r.decisions_missed >= 4, "{} missed", r.decisions_missed);
    // It resumes once fed again.
    assert!(r.host.decided.iter().any(|(t, _, _)| *t > 4000));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn under_any_fault_mix_decisions_keep_the_rules_and_the_goal_never_restarts(
        drop in 0.0f32..0.3,
        corrupt in 0.0f32..0.2,
        duplicate in 0.0f32..0.3,
        reorder in 0.0f32..0.3,
        delay in 0.0f32..0.2,
        garbage in 0.0f32..0.1,
        seed in any::<u64>(),
    ) {
        let rates = FaultRates { drop, corrupt, duplicate, reorder, delay, garbage };
        let r = run_lidar(rates, seed, 12, |h| h.replay_goals = true);
        let bound = DecisionConfig::default().max_age;
        check_decisions(&r, bound);
        // The goal is resent 120 times, duplicated, reordered, replayed, and older
        // episodes' goals come in between: it ends in episode 7, and no running episode is
        // ever restarted or replaced by an older one.
        prop_assert_eq!(r.episode, Some(7));
        prop_assert_eq!(r.hidden_resets, 0);
        prop_assert_eq!(r.host.restarts, 0);
        prop_assert!(r.steps as usize == r.host.decided.len());
    }
}
