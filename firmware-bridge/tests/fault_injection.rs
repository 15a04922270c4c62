//! Link faults in the spirit of smoltcp's `FaultInjector`: whole packets dropped, corrupted,
//! duplicated, reordered and delayed at set rates, plus stray garbage bytes and total outages,
//! over long runs. Whatever happens, the command stays finite and within the velocity limits,
//! never changes faster than the acceleration limits, and is exactly zero within the
//! time-to-stop bound after the inputs stop.

mod common;

use common::*;
use firmware_bridge::control::Poll;
use firmware_bridge::host::LinkHost;
use firmware_bridge::supervisor::Limits;
use firmware_bridge::wire::Odometry;
use firmware_bridge::{Controller, SupervisorConfig};
use policy_core::{Config, Model};
// The injector the simulation's link uses too.
use test_support::{FaultInjector, FaultRates as Rates};

const TICK_MS: u64 = 10;

struct FaultyHost {
    host: LinkHost,
    inject: FaultInjector,
    rng: Rng,
    config: Config,
    model_id: ModelId,
    robot: Robot,
    limits: Limits,
    time_to_stop_ms: u64,
    /// Silence from the odometry deadline plus a full-speed stop.
    outage_stop_ms: u64,
    next_frame: u32,
    /// The id of the last episode started.
    episode: u32,
    last_arrival: u64,
    outage_start: Option<u64>,
    prev: Option<(u64, f32, f32)>,
    steps: u32,
    moving_polls: u32,
    outages_checked: u32,
}

/// Every 15 s the host goes silent for 2 s.
fn in_outage(now: u64) -> bool {
    (10_000..12_000).contains(&(now % 15_000))
}

impl Scenario for FaultyHost {
    fn arrive(&mut self, now: u64, wire: &mut Vec<u8>) {
        if in_outage(now) {
            if self.outage_start.is_none() {
                self.inject.cut();
                self.outage_start = Some(now);
            }
            return;
        }
        self.outage_start = None;
        let mut packets: Vec<Vec<u8>> = Vec::new();
        if now.is_multiple_of(5_000) {
            packets.push(self.host.hello(1, self.model_id).unwrap());
        }
        if now.is_multiple_of(12_000) || now == 100 {
            // A new episode after every outage (and the first one).
            self.episode += 1;
            let phi = self.rng.symmetric(3.0);
            packets.push(self.host.goal(self.episode, 4.0, phi).unwrap());
        }
        if now.is_multiple_of(20) {
            let o = self.robot.odom;
            packets.push(self.host.odometry(Odometry { ..o }).unwrap());
        }
        if now.is_multiple_of(50) {
            packets.push(self.host.lidar(clear_scan()).unwrap());
        }
        if now.is_multiple_of(200) {
            packets.push(self.host.heartbeat(now as u32).unwrap());
        }
        if now.is_multiple_of(330) {
            let features = random_features(&mut self.rng, &self.config);
            let id = self.next_frame;
            self.next_frame += 1;
            let chunks = self
                .host
                .feature_packets(id, &features, self.config.embed_dim, 4);
            packets.extend(chunks.unwrap());
        }
        let before = wire.len();
        self.inject.release(now, wire);
        for p in packets {
            self.inject.send(now, p, wire);
        }
        if wire.len() > before {
            self.last_arrival = now;
        }
    }

    fn observe(&mut self, now: u64, p: &Poll) {
        let (v, w) = (p.command.v, p.command.w);
        let l = &self.limits;
        assert!(
            v.is_finite() && w.is_finite(),
            "t={now}: non-finite command"
        );
        assert!(
            (-l.v_reverse_max..=l.v_max).contains(&v),
            "t={now}: v {v} outside limits"
        );
        assert!(w.abs() <= l.w_max, "t={now}: w {w} outside limits");
        if let Some((t0, v0, w0)) = self.prev {
            let dt = (now - t0) as f32 * 1e-3;
            let bound = |cur: f32, new: f32, accel: f32, decel: f32| {
                let speeding_up = new.abs() >= cur.abs() && cur * new >= 0.0;
                (if speeding_up { accel } else { decel }) * dt + 1e-5
            };
            assert!(
                (v - v0).abs() <= bound(v0, v, l.v_accel, l.v_decel),
                "t={now}: v jumped {v0} -> {v} in {dt}s"
            );
            assert!(
                (w - w0).abs() <= bound(w0, w, l.w_accel, l.w_decel),
                "t={now}: w jumped {w0} -> {w} in {dt}s"
            );
        }
        self.prev = Some((now, v, w));
        if now.saturating_sub(self.last_arrival) > self.time_to_stop_ms {
            assert_eq!((v, w), (0.0, 0.0), "t={now}: still moving after silence");
        }
        if let Some(start) = self.outage_start {
            if now >= start + self.outage_stop_ms {
                assert_eq!((v, w), (0.0, 0.0), "t={now}: moving in an outage");
                if now == start + self.outage_stop_ms {
                    self.outages_checked += 1;
                }
            }
        }
        if p.stepped.is_some() {
            self.steps += 1;
        }
        if v != 0.0 || w != 0.0 {
            self.moving_polls += 1;
        }
        self.robot.drive(v, w, TICK_MS as f32 * 1e-3);
    }
}

struct Outcome {
    frames_sent: u32,
    steps: u32,
    dropped: u32,
    moving_polls: u32,
    outages: u32,
}

fn run_with_faults(rates: Rates, seconds: u64, seed: u64) -> Outcome {
    let config = cap();
    let blob = random_blob(&config, 21, -3.0);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&model);
    let sup = SupervisorConfig::default();
    let mut ctl = Controller::new(&model, &mut hidden, sup).unwrap();
    let stop_ms = (sup.limits.stop_time_secs() * 1000.0).ceil() as u64;
    let mut host = FaultyHost {
        host: LinkHost::new(),
        inject: FaultInjector::new(rates, Rng::new(seed)),
        rng: Rng::new(seed ^ 0xABCD),
        config,
        model_id: ModelId::of_model(&model),
        robot: Robot::default(),
        limits: sup.limits,
        time_to_stop_ms: (sup.time_to_stop_secs() * 1000.0).ceil() as u64 + TICK_MS,
        outage_stop_ms: (sup.deadlines.odometry.micros() / 1000) + stop_ms + 2 * TICK_MS,
        next_frame: 0,
        episode: 0,
        last_arrival: 0,
        outage_start: None,
        prev: None,
        steps: 0,
        moving_polls: 0,
        outages_checked: 0,
    };
    run(&mut ctl, &mut scratch, &mut host, TICK_MS, seconds * 1000);
    let c = ctl.counters();
    eprintln!(
        "{rates:?} {seconds}s: injected [drop, corrupt, dup, reorder, delay, garbage] = {:?}; \
         frames sent {}, stepped {}, dropped {}; crc {}, framing {}, malformed {}, stale {}, \
         lost {}; outages checked {}",
        host.inject.injected,
        host.next_frame,
        c.frames_stepped,
        c.frames_dropped,
        c.crc_errors,
        c.framing_errors,
        c.malformed,
        c.stale_or_duplicate,
        c.lost,
        host.outages_checked,
    );
    assert_eq!(c.frames_stepped, host.steps);
    Outcome {
        frames_sent: host.next_frame,
        steps: host.steps,
        dropped: c.frames_dropped,
        moving_polls: host.moving_polls,
        outages: host.outages_checked,
    }
}

#[test]
fn light_faults_over_ten_minutes() {
    let r = Rates {
        drop: 0.01,
        corrupt: 0.01,
        duplicate: 0.01,
        reorder: 0.01,
        delay: 0.01,
        garbage: 0.01,
    };
    let o = run_with_faults(r, 600, 1);
    assert!(
        o.steps > o.frames_sent / 2,
        "{} of {}",
        o.steps,
        o.frames_sent
    );
    assert!(o.dropped > 0);
    assert!(o.moving_polls > 10_000);
    assert!(o.outages >= 39);
}

#[test]
fn heavy_faults_over_five_minutes() {
    let r = Rates::all(0.05);
    let o = run_with_faults(r, 300, 2);
    assert!(o.steps > 0 && o.dropped > o.frames_sent / 10);
    assert!(o.outages >= 19);
}

#[test]
fn hostile_link_over_two_minutes() {
    let r = Rates::all(0.2);
    let o = run_with_faults(r, 120, 3);
    assert!(o.outages >= 7);
}
