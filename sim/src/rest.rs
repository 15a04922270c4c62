//! Where the robot comes to rest after its episode ends. The episode's figures (SR, the
//! distance, SPL, SCT) are taken at the stop decision, when the robot may still be moving at
//! up to 0.7 m/s: braking from there carries it on by v^2 / (2 a) of the limiter's ramp
//! (0.098 m at its 2.5 m/s^2) plus v times the drive's brake lag (0.108 m), 0.194 m in all
//! (`tests/rest.rs`). The robot does stop, so the distance where it stands still is measured
//! too, on a copy of the robot: the plant's own state, trace and counters stay those of the
//! stop decision.
//!
//! After a stop the supervisor's target is zero whatever the lidar zones or the watchdog say
//! (both only ever lower a target), so its command is the limiter's ramp from the last
//! command to zero. That last command is the plant's trace's, whichever path drove it
//! (the reference loop, the deployed controller, the firmware under QEMU): the coast is
//! the same computation for all of them.

use firmware_bridge::supervisor::{Limiter, Limits};
use firmware_bridge::Instant;
use nalgebra::Vector2;
use seeded::Rng;

use crate::config::PHYSICS_HZ;
use crate::plant::Plant;

/// Below this |v| (m/s) and |w| (rad/s), with a zero command, the robot is at rest: a
/// millimetre per second, what a critically damped brake leaves within a few ticks.
pub const REST_SPEED: f64 = 1e-3;
/// The coast's bound (ticks, 5 s): the limiter stops from any permitted command within
/// 0.3 s and the drive follows within a few tenths more, so only a robot held against
/// something that keeps it moving would reach it.
pub const REST_BOUND_TICKS: u64 = 5 * PHYSICS_HZ as u64;

/// The limiter's clock restarts this many ticks (1000 s) in: long enough that the first step
/// reaches any command within the limits at once, and a multiple of 3, so the microsecond
/// clock's 33333/33334 us ticks fall as they would have after the stop.
const SEED_TICKS: u64 = 1000 * PHYSICS_HZ as u64;

/// The robot at rest after a coast.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rest {
    pub position: Vector2<f64>,
    /// True distance from there to the goal.
    pub distance: f64,
    /// Physics ticks the coast took.
    pub ticks: u64,
    /// False if [`REST_BOUND_TICKS`] passed first (the distance is then the bound's).
    pub at_rest: bool,
}

fn at(tick: u64) -> Instant {
    Instant::from_micros(tick * 1_000_000 / u64::from(PHYSICS_HZ))
}

/// Coasts a copy of `plant`'s robot under the supervisor's stop (the limiter's ramp from the
/// last command to zero) through the same physics and collisions until it is at rest.
pub fn coast_to_rest(plant: &Plant<'_>, limits: &Limits) -> Rest {
    let last = plant
        .trace
        .last()
        .map_or((0.0, 0.0), |t| (t.cmd_v, t.cmd_w));
    // The limiter holds no public state to set: one step at time zero and one at the restart
    // (any change is within the limits then) put it on the last command.
    let mut limiter = Limiter::new(*limits);
    let base = plant.ticks().saturating_sub(1) + SEED_TICKS;
    limiter.step(last, at(0));
    let mut cmd = limiter.step(last, at(base));
    let mut robot = plant.robot.clone();
    // The odometry's noise only: the true pose draws nothing.
    let mut rng = Rng::new(0);
    let mut ticks = 0;
    let at_rest = loop {
        let (v, w) = robot.drive.velocity();
        if cmd == (0.0, 0.0) && v.abs() < REST_SPEED && w.abs() < REST_SPEED {
            break true;
        }
        if ticks >= REST_BOUND_TICKS {
            break false;
        }
        ticks += 1;
        cmd = limiter.step((0.0, 0.0), at(base + ticks));
        robot.tick(
            &plant.world.grid,
            f64::from(cmd.0),
            f64::from(cmd.1),
            &mut rng,
        );
    };
    let position = robot.position();
    Rest {
        position,
        distance: (position - plant.spec.goal).norm(),
        ticks,
        at_rest,
    }
}
