//! The simulated robot: a disc under the motion model, moved on the true occupancy grid so
//! that it never penetrates an obstacle. A tick whose motion would overlap an obstacle moves
//! only as far along its chord as stays clear (bisection), keeps its rotation (turning a disc
//! in place cannot collide), halts the linear channel as a bumper would, and counts one
//! contact when the robot comes into touch. The episode goes on.
//!
//! Odometry integrates the measured wheel velocities, with a relative scale error per tick and
//! a constant yaw-rate bias, in the frame of the episode's start pose; the metrics use the
//! true pose.

use nalgebra::{Isometry2, Vector2};
use seeded::Rng;

use crate::config::{OdometryConfig, DT};
use crate::motion::MotionConfig;
use crate::motion::{integrate, Drive};
use crate::noise::gaussian;
use crate::world::Grid;

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OdometryReading {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub w: f64,
}

/// The reading as the link carries it (`seq` is the host end's to number).
impl From<OdometryReading> for firmware_bridge::wire::Odometry {
    fn from(o: OdometryReading) -> Self {
        firmware_bridge::wire::Odometry {
            seq: 0,
            x: o.x as f32,
            y: o.y as f32,
            theta: o.theta as f32,
            v: o.v as f32,
            w: o.w as f32,
        }
    }
}

#[derive(Clone, Debug)]
pub struct Robot {
    pub pose: Isometry2<f64>,
    pub drive: Drive,
    radius: f64,
    in_contact: bool,
    pub contacts: u32,
    /// Distance travelled by the true pose (m).
    pub travelled: f64,
    odom_pose: Isometry2<f64>,
    odom_velocity: (f64, f64),
    odom_config: OdometryConfig,
}

/// What one tick did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tick {
    /// The actual (v, w) at the end of the tick.
    pub v: f64,
    pub w: f64,
    /// True if the tick's motion was blocked.
    pub blocked: bool,
}

impl Robot {
    pub fn new(
        pose: Isometry2<f64>,
        radius: f64,
        motion: &MotionConfig,
        odom_config: OdometryConfig,
    ) -> Self {
        Robot {
            pose,
            drive: Drive::new(motion, DT),
            radius,
            in_contact: false,
            contacts: 0,
            travelled: 0.0,
            odom_pose: Isometry2::identity(),
            odom_velocity: (0.0, 0.0),
            odom_config,
        }
    }

    pub fn radius(&self) -> f64 {
        self.radius
    }

    pub fn position(&self) -> Vector2<f64> {
        self.pose.translation.vector
    }

    pub fn heading(&self) -> f64 {
        self.pose.rotation.angle()
    }

    /// One physics tick with the wheel command (v, w) held.
    pub fn tick(&mut self, grid: &Grid, v: f64, w: f64, rng: &mut Rng) -> Tick {
        let [(v0, w0), (v1, w1)] = self.drive.step(v, w);
        let (vm, wm) = (0.5 * (v0 + v1), 0.5 * (w0 + w1));
        let target = integrate(&self.pose, vm, wm, DT);
        let from = self.position();
        let to = target.translation.vector;
        let blocked = grid.disc_hits(to, self.radius);
        let reached = if blocked {
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..16 {
                let mid = 0.5 * (lo + hi);
                if grid.disc_hits(from + (to - from) * mid, self.radius) {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            from + (to - from) * lo
        } else {
            to
        };
        self.travelled += (reached - from).norm();
        self.pose = Isometry2::from_parts(reached.into(), target.rotation);
        if blocked {
            self.drive.linear.halt();
            if !self.in_contact {
                self.contacts += 1;
            }
        }
        self.in_contact = blocked;
        self.update_odometry(vm, wm, rng);
        let (v, w) = self.drive.velocity();
        Tick { v, w, blocked }
    }

    /// The encoders see the wheels' arc even when a wall holds the body back, as real ones
    /// do when wheels slip against an obstacle.
    fn update_odometry(&mut self, vm: f64, wm: f64, rng: &mut Rng) {
        let c = self.odom_config;
        let v = vm * (1.0 + c.scale_std * gaussian(rng));
        let w = wm * (1.0 + c.scale_std * gaussian(rng)) + c.yaw_bias;
        self.odom_pose = integrate(&self.odom_pose, v, w, DT);
        self.odom_velocity = (v, w);
    }

    /// The odometry the agent sees, relative to the episode's start pose.
    pub fn odometry(&self) -> OdometryReading {
        let t = self.odom_pose.translation.vector;
        OdometryReading {
            x: t.x,
            y: t.y,
            theta: self.odom_pose.rotation.angle(),
            v: self.odom_velocity.0,
            w: self.odom_velocity.1,
        }
    }
}
