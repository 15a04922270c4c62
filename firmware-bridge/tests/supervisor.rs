//! The supervisor on its own and through the controller: ramps, lidar zones, watchdog stops.

mod common;

use common::*;
use firmware_bridge::supervisor::{
    Assessment, Faults, Limits, Source, Supervisor, SupervisorConfig, Zones,
};
use firmware_bridge::wire::{LidarSummary, LIDAR_NO_RETURN, LIDAR_SECTORS};
use firmware_bridge::Instant;

fn ms(t: u64) -> Instant {
    Instant::from_millis(t)
}

/// A scan with one return at `range_m` in the sector containing `angle` (rad, robot frame).
fn scan_with(angle: f32, range_m: f32) -> LidarSummary {
    let mut ranges_mm = [LIDAR_NO_RETURN; LIDAR_SECTORS];
    let width = 2.0 * std::f32::consts::PI / LIDAR_SECTORS as f32;
    let sector = ((angle + std::f32::consts::PI) / width).floor() as usize % LIDAR_SECTORS;
    ranges_mm[sector] = (range_m * 1000.0) as u16;
    LidarSummary { ranges_mm }
}

/// A supervisor with every source fresh at `t`.
fn fed(sup: &mut Supervisor, t: u64, scan: LidarSummary) {
    for s in [Source::Frame, Source::Odometry, Source::Heartbeat] {
        sup.feed(s, ms(t));
    }
    sup.set_scan(scan, ms(t));
}

/// Drives towards `target` for `secs` at 10 ms, keeping sources fresh; returns the last command.
fn drive(
    sup: &mut Supervisor,
    scan: LidarSummary,
    target: (f32, f32),
    from: u64,
    secs: u64,
) -> (f32, f32, Faults) {
    let mut last = (0.0, 0.0, Faults::default());
    for t in (from..from + secs * 1000).step_by(10) {
        fed(sup, t, scan);
        let s = sup.update(Some(target), true, ms(t));
        last = (s.v, s.w, s.faults);
    }
    last
}

#[test]
fn zones_classify_obstacles() {
    let z = Zones::default();
    assert_eq!(z.assess(&scan_with(0.1, 0.3)), Assessment::Stop);
    assert_eq!(z.assess(&scan_with(-0.2, 0.4)), Assessment::Stop);
    assert_eq!(z.assess(&scan_with(0.05, 0.8)), Assessment::Slowdown);
    assert_eq!(z.assess(&scan_with(0.05, 2.0)), Assessment::Clear);
    // Beside and behind the robot: outside the forward zones.
    assert_eq!(z.assess(&scan_with(1.6, 0.6)), Assessment::Clear);
    assert_eq!(z.assess(&scan_with(3.0, 0.2)), Assessment::Clear);
    assert_eq!(z.assess(&clear_scan()), Assessment::Clear);
    // A zero range (blinded sensor) ahead counts as an obstacle.
    assert_eq!(z.assess(&scan_with(0.0, 0.0)), Assessment::Stop);
}

#[test]
fn stop_zone_brakes_forward_motion_but_allows_turning() {
    let mut sup = Supervisor::new(SupervisorConfig::default());
    let (v, w, _) = drive(&mut sup, clear_scan(), (0.7, 1.0), 0, 2);
    assert_eq!((v, w), (0.7, 1.0));
    // An obstacle appears 0.3 m ahead: forward motion ramps down at the deceleration limit.
    let mut t = 2000;
    let mut prev = v;
    let obstacle = scan_with(0.0, 0.3);
    loop {
        fed(&mut sup, t, obstacle);
        let s = sup.update(Some((0.7, 1.0)), true, ms(t));
        assert!(s.faults.contains(Faults::STOP_ZONE));
        assert!(prev - s.v <= 2.5 * 0.01 + 1e-6);
        prev = s.v;
        if s.v == 0.0 {
            assert_eq!(s.w, 1.0, "rotation kept");
            break;
        }
        t += 10;
        assert!(t < 2000 + 300, "v still {} after {} ms", s.v, t - 2000);
    }
}

#[test]
fn slowdown_zone_scales_both_axes() {
    let mut sup = Supervisor::new(SupervisorConfig::default());
    let (v, w, f) = drive(&mut sup, scan_with(0.0, 0.9), (0.7, 2.0), 0, 3);
    assert!(f.contains(Faults::SLOWDOWN_ZONE));
    assert!((v - 0.28).abs() < 1e-5 && (w - 0.8).abs() < 1e-5, "{v} {w}");
}

#[test]
fn ramp_from_rest_respects_acceleration_and_reaches_the_target() {
    let l = Limits::default();
    let mut sup = Supervisor::new(SupervisorConfig::default());
    let mut prev = (0.0f32, 0.0f32);
    let mut reached = None;
    for i in 0..200u64 {
        let t = i * 10;
        fed(&mut sup, t, clear_scan());
        let s = sup.update(Some((0.7, -3.0)), true, ms(t));
        if i > 0 {
            assert!(s.v - prev.0 <= l.v_accel * 0.01 + 1e-6);
            assert!((s.w - prev.1).abs() <= l.w_accel * 0.01 + 1e-6);
        }
        if (s.v, s.w) == (0.7, -3.0) && reached.is_none() {
            reached = Some(t);
        }
        prev = (s.v, s.w);
    }
    // Linear binds: 0.7 / 1.5 = 0.47 s.
    let t = reached.expect("target reached");
    assert!((460..=480).contains(&t), "{t}");
}

#[test]
fn each_stale_source_stops_the_robot_within_its_deadline() {
    let cfg = SupervisorConfig::default();
    let stop = (cfg.limits.stop_time_secs() * 1000.0).ceil() as u64 + 10;
    for silent in Source::ALL {
        let mut sup = Supervisor::new(cfg);
        drive(&mut sup, clear_scan(), (0.7, 0.0), 0, 2);
        let t_silence = 2000;
        let deadline = cfg.deadlines.of(silent).micros() / 1000;
        let mut t = t_silence;
        loop {
            for s in Source::ALL {
                if s != silent {
                    if s == Source::Lidar {
                        sup.set_scan(clear_scan(), ms(t));
                    } else {
                        sup.feed(s, ms(t));
                    }
                }
            }
            let s = sup.update(Some((0.7, 0.0)), true, ms(t));
            if t <= t_silence + deadline - 10 {
                assert_eq!(s.v, 0.7, "{silent:?}: stopped early at {t}");
            }
            if s.v == 0.0 {
                assert!(s.faults.contains(Faults::stale_bit(silent)));
                assert!(
                    t <= t_silence + deadline + stop,
                    "{silent:?}: stopped at {t}"
                );
                break;
            }
            t += 10;
            assert!(t < 10_000);
        }
    }
}

#[test]
fn a_closed_link_or_no_episode_holds_the_robot() {
    let mut sup = Supervisor::new(SupervisorConfig::default());
    for t in (0..1000).step_by(10) {
        fed(&mut sup, t, clear_scan());
        let s = sup.update(Some((0.7, 0.0)), false, ms(t));
        assert_eq!((s.v, s.w), (0.0, 0.0));
        assert!(s.faults.contains(Faults::LINK_CLOSED));
        let s = sup.update(None, true, ms(t));
        assert_eq!((s.v, s.w), (0.0, 0.0));
    }
}
