//! The paper's metrics per episode and their aggregates.
//!
//! - SR: success = the first stop action within `success_radius` of the goal, the distance
//!   taken at the stop decision. SR at rest: the same, the distance taken where the robot
//!   comes to rest after that stop (`rest`): 0.194 m further on from 0.7 m/s.
//! - SPL: success * l* / max(l, l*), l the true path length, l* the geodesic shortest path
//!   (string-pulled on the inflated grid, see `world::geodesic`).
//! - SCT (Yokoyama et al. 2021): success * c* / max(c, c*), c the time of the stop action,
//!   c* the minimum completion time along the shortest path under the motion model. Here c*
//!   is the time to drive l* from rest to rest on the linear channel alone (the supervisor's
//!   limiter, then the second-order model, full speed until the last moment to brake), with
//!   turning free: a lower bound on any trajectory of length >= l*, so SCT <= 1 is honest.
//!
//! Aggregates are means with normal 95% confidence half-widths (1.96 s / sqrt(n)).

use firmware_bridge::supervisor::{Limiter, Limits};
use firmware_bridge::Instant;
use serde::Serialize;

use crate::config::{DT, PHYSICS_HZ};
use crate::motion::{Drive, MotionConfig};

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpisodeResult {
    pub index: usize,
    pub map: String,
    pub start: [f64; 3],
    pub goal: [f64; 2],
    pub geodesic: f64,
    pub success: bool,
    /// True distance to the goal at the stop action (or at the step limit).
    pub final_distance: f64,
    /// True distance to the goal where the robot comes to rest after the stop action (or
    /// the step limit), braking under the supervisor's stop (`rest::coast_to_rest`).
    pub rest_distance: f64,
    /// `stopped` and `rest_distance` within the success radius.
    pub success_at_rest: bool,
    pub stopped: bool,
    pub steps: u32,
    pub time: f64,
    pub path_length: f64,
    pub min_time: f64,
    pub spl: f64,
    pub sct: f64,
    pub contacts: u32,
    pub mean_speed: f64,
    /// Physics ticks in which the supervisor changed the command.
    pub interventions: u32,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Estimate {
    pub mean: f64,
    pub ci95: f64,
}

impl Estimate {
    pub fn of(values: impl Iterator<Item = f64>) -> Self {
        let v: Vec<f64> = values.collect();
        let n = v.len() as f64;
        if v.is_empty() {
            return Estimate {
                mean: 0.0,
                ci95: 0.0,
            };
        }
        let mean = v.iter().sum::<f64>() / n;
        let var = if v.len() > 1 {
            v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
        } else {
            0.0
        };
        Estimate {
            mean,
            ci95: 1.96 * (var / n).sqrt(),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Aggregate {
    pub episodes: usize,
    pub sr: Estimate,
    /// SR with the distance where the robot comes to rest.
    pub sr_at_rest: Estimate,
    pub spl: Estimate,
    pub sct: Estimate,
    pub contacts: Estimate,
    pub mean_speed: Estimate,
}

impl Aggregate {
    pub fn of(results: &[EpisodeResult]) -> Self {
        let e = |f: fn(&EpisodeResult) -> f64| Estimate::of(results.iter().map(f));
        Aggregate {
            episodes: results.len(),
            sr: e(|r| f64::from(u8::from(r.success))),
            sr_at_rest: e(|r| f64::from(u8::from(r.success_at_rest))),
            spl: e(|r| r.spl),
            sct: e(|r| r.sct),
            contacts: e(|r| f64::from(r.contacts)),
            mean_speed: e(|r| r.mean_speed),
        }
    }
}

/// Rest-to-rest distance against time on the linear channel, for c*.
#[derive(Clone, Debug)]
pub struct MinTime {
    /// (distance covered, time to rest) for each tick count at full command.
    table: Vec<(f64, f64)>,
}

impl MinTime {
    pub fn new(motion: &MotionConfig, limits: &Limits, horizon_s: f64) -> Self {
        let ticks = (horizon_s * f64::from(PHYSICS_HZ)) as u32;
        let mut table = Vec::with_capacity(ticks as usize);
        let mut d = 0.0;
        let mut drive = Drive::new(motion, DT);
        let mut limiter = Limiter::new(*limits);
        let mut t = 0u64;
        for _ in 0..ticks {
            // Braking from the state reached after k ticks at full command.
            let (mut bd, mut bl, mut bt, mut bdist) = (drive, limiter.clone(), t, d);
            loop {
                bt += 1;
                let (v, _) = bl.step((0.0, 0.0), Instant::from_micros(bt * 1_000_000 / 30));
                let [(v0, _), (v1, _)] = bd.step(f64::from(v), 0.0);
                bdist += 0.5 * (v0 + v1) * DT;
                if v1.abs() < 1e-3 && v == 0.0 {
                    break;
                }
            }
            table.push((bdist, bt as f64 * DT));
            t += 1;
            let (v, _) = limiter.step(
                (limits.v_max, 0.0),
                Instant::from_micros(t * 1_000_000 / 30),
            );
            let [(v0, _), (v1, _)] = drive.step(f64::from(v), 0.0);
            d += 0.5 * (v0 + v1) * DT;
        }
        MinTime { table }
    }

    /// The least time to cover `length` from rest to rest.
    pub fn for_length(&self, length: f64) -> f64 {
        match self.table.iter().find(|&&(d, _)| d >= length) {
            Some(&(_, t)) => t,
            None => self
                .table
                .last()
                .map_or(0.0, |&(d, t)| t * length / d.max(1e-9)),
        }
    }
}

/// SPL and SCT of one episode.
pub fn spl_sct(success: bool, length: f64, geodesic: f64, time: f64, min_time: f64) -> (f64, f64) {
    if !success {
        return (0.0, 0.0);
    }
    (
        geodesic / length.max(geodesic).max(1e-9),
        min_time / time.max(min_time).max(1e-9),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_time_is_monotone_and_bounded_by_full_speed() {
        let m = MinTime::new(&MotionConfig::default(), &Limits::default(), 40.0);
        let mut last = 0.0;
        for d in [0.5, 1.0, 2.0, 5.0, 10.0] {
            let t = m.for_length(d);
            assert!(t > last);
            assert!(t > d / 0.7, "{d}: {t}");
            // Ramps cost well under two seconds over full speed.
            assert!(t < d / 0.7 + 2.0, "{d}: {t}");
            last = t;
        }
    }

    #[test]
    fn spl_and_sct_follow_the_definitions() {
        assert_eq!(spl_sct(false, 5.0, 5.0, 9.0, 8.0), (0.0, 0.0));
        assert_eq!(spl_sct(true, 10.0, 5.0, 16.0, 8.0), (0.5, 0.5));
        assert_eq!(spl_sct(true, 4.0, 5.0, 7.0, 8.0), (1.0, 1.0));
        let a = Estimate::of([1.0, 0.0, 1.0, 0.0].into_iter());
        assert_eq!(a.mean, 0.5);
        assert!((a.ci95 - 1.96 * (1.0f64 / 3.0 / 4.0).sqrt()).abs() < 1e-12);
    }
}
