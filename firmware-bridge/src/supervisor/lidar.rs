//! The lidar safety layer the policy never sees (the paper's collision guard, in the manner
//! of nav2's collision monitor): rectangular zones ahead of the robot, a stop zone that
//! removes forward motion and a slowdown zone that scales the command.
//!
//! Zones start at the lidar (x = 0) and reach `length` forward, `half_width` to each side, so
//! along any ray the part inside a zone starts at the robot: if a sector's nearest return is
//! outside the zone, everything behind it is too. Each sector is tested along its two edges
//! and its centre. Size the stop zone for `v_max^2 / (2 v_decel)` plus a control period of
//! travel, since the limiter still brakes at its deceleration limit.

use core::f32::consts::PI;

use crate::wire::{LidarSummary, LIDAR_NO_RETURN, LIDAR_SECTORS};

/// A rectangle ahead of the robot: `0 <= x <= length`, `|y| <= half_width` (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Zone {
    pub length: f32,
    pub half_width: f32,
}

impl Zone {
    fn contains(&self, x: f32, y: f32) -> bool {
        (0.0..=self.length).contains(&x) && y.abs() <= self.half_width
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Zones {
    pub stop: Zone,
    pub slowdown: Zone,
    /// Factor on both axes while something is in the slowdown zone.
    pub slowdown_ratio: f32,
}

impl Default for Zones {
    fn default() -> Self {
        Zones {
            // 0.7^2 / (2 * 2.5) = 0.1 m of braking, 0.02 m per 30 ms of latency, a 0.25 m
            // half-length robot: 0.45 m ahead of the lidar.
            stop: Zone {
                length: 0.45,
                half_width: 0.3,
            },
            slowdown: Zone {
                length: 1.2,
                half_width: 0.4,
            },
            slowdown_ratio: 0.4,
        }
    }
}

/// What the latest scan says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Assessment {
    Clear,
    Slowdown,
    Stop,
}

fn sector_hits(zone: &Zone, sector: usize, range_m: f32) -> bool {
    let width = 2.0 * PI / LIDAR_SECTORS as f32;
    let start = -PI + sector as f32 * width;
    [start, start + 0.5 * width, start + width]
        .iter()
        .any(|&a| zone.contains(range_m * series_cos(a), range_m * series_sin(a)))
}

// core has no trigonometry, and the design keeps the bridge's dependencies to a few crates:
// a zone test at 16-sector resolution needs only a short series.
fn series_sin(a: f32) -> f32 {
    // Reduce to [-pi/2, pi/2] (using sin(a) = sin(pi - a)), then a 9th-order Taylor series,
    // whose error there is below 1e-5.
    let mut x = a;
    while x > PI {
        x -= 2.0 * PI;
    }
    while x < -PI {
        x += 2.0 * PI;
    }
    if x > PI / 2.0 {
        x = PI - x;
    } else if x < -PI / 2.0 {
        x = -PI - x;
    }
    let x2 = x * x;
    x * (1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0 * (1.0 - x2 / 72.0))))
}

fn series_cos(a: f32) -> f32 {
    series_sin(a + PI / 2.0)
}

impl Zones {
    pub fn assess(&self, scan: &LidarSummary) -> Assessment {
        let mut out = Assessment::Clear;
        for (i, &mm) in scan.ranges_mm.iter().enumerate() {
            if mm == LIDAR_NO_RETURN {
                continue;
            }
            let r = f32::from(mm) * 1e-3;
            if sector_hits(&self.stop, i, r) {
                return Assessment::Stop;
            }
            if sector_hits(&self.slowdown, i, r) {
                out = Assessment::Slowdown;
            }
        }
        out
    }

    /// Applies the assessment to a target velocity.
    pub fn apply(&self, a: Assessment, (v, w): (f32, f32)) -> (f32, f32) {
        match a {
            Assessment::Clear => (v, w),
            // The zones lie ahead: turning in place cannot enter them, so rotation is kept and
            // the policy can turn away.
            Assessment::Stop => (v.min(0.0), w),
            Assessment::Slowdown if v > 0.0 => {
                let k = if self.slowdown_ratio.is_finite() {
                    self.slowdown_ratio.clamp(0.0, 1.0)
                } else {
                    0.0
                };
                (v * k, w * k)
            }
            Assessment::Slowdown => (v, w),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_trigonometry_is_close() {
        for i in -100..=100 {
            let a = i as f32 * 0.07;
            assert!(
                (series_sin(a) - (a as f64).sin() as f32).abs() < 1e-3,
                "{a}"
            );
            assert!(
                (series_cos(a) - (a as f64).cos() as f32).abs() < 1e-3,
                "{a}"
            );
        }
    }
}
