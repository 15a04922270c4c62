//! The robot's response to a velocity command: a second-order linear system per channel
//! (linear v, angular w), as Bono et al. 2024 model the real robot, with one (natural
//! frequency, damping) pair for speeding up and another for braking, and a cap on the
//! acceleration the drive can deliver. Integrated at the physics rate with the command held
//! over each tick (zero-order hold), so the discrete response equals the analytic one at
//! every tick when the caps do not bind.
//!
//! The parameters are not the paper's (its identified values are not published): the
//! defaults in [`MotionConfig`] are chosen to give a 0.7 m/s indoor robot rise times of a few
//! hundred milliseconds, and braking quicker than speeding up. Replace them with identified
//! values through the config file.

use nalgebra::{Isometry2, Matrix2, Matrix3, Vector2};
use serde::{Deserialize, Serialize};

/// One second-order response `x'' + 2 zeta omega x' + omega^2 x = omega^2 u`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Response {
    /// Natural frequency omega (rad/s).
    pub natural_freq: f64,
    /// Damping ratio zeta (1: critically damped).
    pub damping: f64,
}

/// One channel: the response when speeding up, the response when braking, and the largest
/// acceleration the drive delivers either way (magnitudes, units/s^2).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelConfig {
    pub accelerate: Response,
    pub brake: Response,
    pub max_accel: f64,
    pub max_decel: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionConfig {
    /// Linear velocity channel (m/s).
    pub linear: ChannelConfig,
    /// Angular velocity channel (rad/s).
    pub angular: ChannelConfig,
}

impl Default for MotionConfig {
    /// Chosen, not identified: v reaches 90% of a 0.7 m/s step within 0.25-0.6 s and brakes
    /// to 10% faster than that (both checked by a test); w is about twice as quick. The caps sit above the supervisor's
    /// limits (1.5 / 2.5 m/s^2, 8 / 12 rad/s^2), so they bind only on unsupervised commands.
    fn default() -> Self {
        MotionConfig {
            linear: ChannelConfig {
                accelerate: Response {
                    natural_freq: 9.0,
                    damping: 0.9,
                },
                brake: Response {
                    natural_freq: 13.0,
                    damping: 1.0,
                },
                max_accel: 2.0,
                max_decel: 3.5,
            },
            angular: ChannelConfig {
                accelerate: Response {
                    natural_freq: 16.0,
                    damping: 0.8,
                },
                brake: Response {
                    natural_freq: 22.0,
                    damping: 1.0,
                },
                max_accel: 14.0,
                max_decel: 20.0,
            },
        }
    }
}

/// The zero-order-hold discretisation of one response over one tick: `s' = phi s + gamma u`
/// with `s = (x, x')`.
#[derive(Clone, Copy, Debug)]
struct Discrete {
    phi: Matrix2<f64>,
    gamma: Vector2<f64>,
}

impl Discrete {
    fn new(r: Response, dt: f64) -> Self {
        let w2 = r.natural_freq * r.natural_freq;
        // exp of the augmented matrix [[A, B], [0, 0]] * dt holds phi and gamma together.
        let m = Matrix3::new(
            0.0,
            1.0,
            0.0,
            -w2,
            -2.0 * r.damping * r.natural_freq,
            w2,
            0.0,
            0.0,
            0.0,
        ) * dt;
        let e = m.exp();
        Discrete {
            phi: Matrix2::new(e[(0, 0)], e[(0, 1)], e[(1, 0)], e[(1, 1)]),
            gamma: Vector2::new(e[(0, 2)], e[(1, 2)]),
        }
    }
}

/// Whether a move from `current` towards `target` brakes (towards zero or through it), the
/// same rule as the supervisor's limiter.
pub fn is_braking(current: f64, target: f64) -> bool {
    !(target.abs() >= current.abs() && current * target >= 0.0)
}

/// One channel's state and its discretised responses.
#[derive(Clone, Copy, Debug)]
pub struct Channel {
    accelerate: Discrete,
    brake: Discrete,
    max_accel: f64,
    max_decel: f64,
    dt: f64,
    /// Velocity and its rate of change.
    state: Vector2<f64>,
}

impl Channel {
    pub fn new(c: &ChannelConfig, dt: f64) -> Self {
        Channel {
            accelerate: Discrete::new(c.accelerate, dt),
            brake: Discrete::new(c.brake, dt),
            max_accel: c.max_accel,
            max_decel: c.max_decel,
            dt,
            state: Vector2::zeros(),
        }
    }

    pub fn velocity(&self) -> f64 {
        self.state.x
    }

    /// Stops the channel dead (a bumper contact).
    pub fn halt(&mut self) {
        self.state = Vector2::zeros();
    }

    /// Advances one tick with `command` held; returns the new velocity.
    pub fn step(&mut self, command: f64) -> f64 {
        let u = if command.is_finite() { command } else { 0.0 };
        let braking = is_braking(self.state.x, u);
        let d = if braking {
            &self.brake
        } else {
            &self.accelerate
        };
        let mut next = d.phi * self.state + d.gamma * u;
        let cap = if braking {
            self.max_decel
        } else {
            self.max_accel
        };
        let a = (next.x - self.state.x) / self.dt;
        if a.abs() > cap {
            let a = a.clamp(-cap, cap);
            next = Vector2::new(self.state.x + a * self.dt, a);
        }
        next.y = next.y.clamp(-cap, cap);
        self.state = next;
        next.x
    }
}

/// Both channels: commanded (v, w) in, actual (v, w) out.
#[derive(Clone, Copy, Debug)]
pub struct Drive {
    pub linear: Channel,
    pub angular: Channel,
}

impl Drive {
    pub fn new(c: &MotionConfig, dt: f64) -> Self {
        Drive {
            linear: Channel::new(&c.linear, dt),
            angular: Channel::new(&c.angular, dt),
        }
    }

    pub fn velocity(&self) -> (f64, f64) {
        (self.linear.velocity(), self.angular.velocity())
    }

    /// Advances one tick; returns the (v, w) at the start and at the end of the tick.
    pub fn step(&mut self, v: f64, w: f64) -> [(f64, f64); 2] {
        let before = self.velocity();
        self.linear.step(v);
        self.angular.step(w);
        [before, self.velocity()]
    }
}

/// The pose after driving at the tick's mean (v, w) for `dt` from `pose`: an exact arc of a
/// unicycle.
pub fn integrate(pose: &Isometry2<f64>, v: f64, w: f64, dt: f64) -> Isometry2<f64> {
    let dtheta = w * dt;
    let delta = if dtheta.abs() < 1e-9 {
        Vector2::new(v * dt, 0.0)
    } else {
        let r = v / w;
        Vector2::new(r * dtheta.sin(), r * (1.0 - dtheta.cos()))
    };
    pose * Isometry2::new(delta, dtheta)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1.0 / 30.0;

    /// The analytic unit-step response from rest.
    fn analytic(r: Response, t: f64) -> f64 {
        let (w, z) = (r.natural_freq, r.damping);
        if (z - 1.0).abs() < 1e-12 {
            1.0 - (-w * t).exp() * (1.0 + w * t)
        } else if z < 1.0 {
            let wd = w * (1.0 - z * z).sqrt();
            1.0 - (-z * w * t).exp() * ((wd * t).cos() + z / (1.0 - z * z).sqrt() * (wd * t).sin())
        } else {
            let s = (z * z - 1.0).sqrt();
            let (p1, p2) = (-w * (z - s), -w * (z + s));
            1.0 + (p2 * (p1 * t).exp() - p1 * (p2 * t).exp()) / (p1 - p2)
        }
    }

    fn uncapped(accelerate: Response, brake: Response) -> ChannelConfig {
        ChannelConfig {
            accelerate,
            brake,
            max_accel: f64::INFINITY,
            max_decel: f64::INFINITY,
        }
    }

    #[test]
    fn step_response_matches_the_analytic_one_at_every_tick() {
        for r in [
            Response {
                natural_freq: 9.0,
                damping: 0.9,
            },
            Response {
                natural_freq: 13.0,
                damping: 1.0,
            },
            Response {
                natural_freq: 5.0,
                damping: 0.4,
            },
            Response {
                natural_freq: 6.0,
                damping: 1.7,
            },
        ] {
            let mut c = Channel::new(&uncapped(r, r), DT);
            for k in 1..=90 {
                let v = c.step(0.7);
                let want = 0.7 * analytic(r, k as f64 * DT);
                assert!((v - want).abs() < 1e-9, "{r:?} tick {k}: {v} vs {want}");
            }
        }
    }

    #[test]
    fn braking_uses_its_own_response() {
        let cfg = MotionConfig::default().linear;
        let mut c = Channel::new(&uncapped(cfg.accelerate, cfg.brake), DT);
        for _ in 0..120 {
            c.step(0.7);
        }
        assert!((c.velocity() - 0.7).abs() < 1e-6);
        // Release from a settled 0.7 m/s: the brake response, mirrored.
        for k in 1..=30 {
            let v = c.step(0.0);
            let want = 0.7 * (1.0 - analytic(cfg.brake, k as f64 * DT));
            assert!((v - want).abs() < 1e-6, "tick {k}: {v} vs {want}");
        }
    }

    fn ticks_to(c: &mut Channel, command: f64, done: impl Fn(f64) -> bool) -> usize {
        (1..1000).find(|_| done(c.step(command))).unwrap_or(1000)
    }

    #[test]
    fn default_robot_brakes_faster_than_it_speeds_up_with_realistic_rise_times() {
        let m = MotionConfig::default();
        let mut c = Channel::new(&m.linear, DT);
        let rise = ticks_to(&mut c, 0.7, |v| v >= 0.9 * 0.7);
        for _ in 0..60 {
            c.step(0.7);
        }
        let fall = ticks_to(&mut c, 0.0, |v| v <= 0.1 * 0.7);
        let (rise, fall) = (rise as f64 * DT, fall as f64 * DT);
        assert!((0.25..=0.6).contains(&rise), "rise {rise}");
        assert!(fall < rise, "fall {fall} rise {rise}");
    }

    #[test]
    fn acceleration_caps_bind() {
        let m = MotionConfig::default();
        let mut c = Channel::new(&m.linear, DT);
        let mut last = 0.0;
        for _ in 0..60 {
            let v = c.step(0.7);
            assert!((v - last) / DT <= m.linear.max_accel + 1e-9);
            last = v;
        }
        for _ in 0..60 {
            let v = c.step(-0.7);
            assert!((last - v) / DT <= m.linear.max_decel + 1e-9);
            last = v;
        }
        assert!(c.step(f64::NAN).is_finite());
    }

    #[test]
    fn arcs_close_on_a_full_turn() {
        let mut p = Isometry2::identity();
        for _ in 0..30 {
            p = integrate(&p, 0.5, std::f64::consts::TAU, DT);
        }
        assert!(p.translation.vector.norm() < 1e-9);
        let straight = integrate(&Isometry2::identity(), 0.6, 0.0, 0.5);
        assert!((straight.translation.vector.x - 0.3).abs() < 1e-12);
    }
}
