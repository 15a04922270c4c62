//! Velocity and acceleration limits, as nav2's velocity smoother applies them: the target is
//! first scaled into the velocity limits (both axes by one factor, so the path's curvature
//! v/w is kept), then the step from the current command towards it is shortened, again by one
//! factor for both axes, until no axis exceeds its acceleration (or, when slowing, its
//! deceleration) limit. Non-finite targets are read as zero, so NaN or Inf never reaches the
//! wheels.
//!
//! Both bounds hold exactly, not within rounding: every command is inside the velocity
//! limits bit for bit, and its change from the previous command is at most `rate * dt` in
//! exact arithmetic (`rate` the axis's acceleration limit when speeding up away from zero,
//! its deceleration limit otherwise; `dt` the elapsed [`Duration::as_secs_f32`]).

#[cfg(doc)]
use crate::time::Duration;
use crate::time::Instant;

/// Limits per axis; `v` is linear (m/s), `w` angular (rad/s). Acceleration limits are
/// magnitudes (m/s^2, rad/s^2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    pub v_max: f32,
    /// Fastest reverse speed, as a magnitude (the policy never reverses: 0).
    pub v_reverse_max: f32,
    pub w_max: f32,
    pub v_accel: f32,
    pub v_decel: f32,
    pub w_accel: f32,
    pub w_decel: f32,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            v_max: 0.7,
            v_reverse_max: 0.0,
            w_max: 3.0,
            v_accel: 1.5,
            v_decel: 2.5,
            w_accel: 8.0,
            w_decel: 12.0,
        }
    }
}

impl Limits {
    /// Worst-case time from any permitted command to standstill.
    pub fn stop_time_secs(&self) -> f32 {
        let v = self.v_max.max(self.v_reverse_max) / self.v_decel;
        let w = self.w_max / self.w_decel;
        v.max(w)
    }

    /// Replaces non-finite or negative values by zero, so a bad config only freezes motion.
    pub fn sanitized(self) -> Self {
        let s = |x: f32| if x.is_finite() && x > 0.0 { x } else { 0.0 };
        Limits {
            v_max: s(self.v_max),
            v_reverse_max: s(self.v_reverse_max),
            w_max: s(self.w_max),
            v_accel: s(self.v_accel),
            v_decel: s(self.v_decel),
            w_accel: s(self.w_accel),
            w_decel: s(self.w_decel),
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Limiter {
    limits: Limits,
    v: f32,
    w: f32,
    last: Option<Instant>,
}

fn finite_or_zero(x: f32) -> f32 {
    if x.is_finite() {
        x
    } else {
        0.0
    }
}

/// The velocity change an axis may make in `dt`: accelerating away from zero, or decelerating
/// (towards zero or through it). In f64, where the product of two f32 is exact.
fn allowed_change(current: f32, target: f32, accel: f32, decel: f32, dt: f32) -> f64 {
    let speeding_up = target.abs() >= current.abs() && current * target >= 0.0;
    let rate = if speeding_up { accel } else { decel };
    f64::from(rate) * f64::from(dt)
}

/// Whether `|to - from| <= max` in exact arithmetic. `to - from` is computed in f64 with its
/// rounding error (Knuth's TwoSum: `s + e` is the exact difference), so a difference that
/// rounds onto `max` is judged by the part rounding dropped.
fn change_within(from: f32, to: f32, max: f64) -> bool {
    let (a, b) = (f64::from(to), -f64::from(from));
    let s = a + b;
    let a_part = s - b;
    let e = (a - a_part) + (b - (s - a_part));
    let (s, e) = if s < 0.0 { (-s, -e) } else { (s, e) };
    s < max || (s == max && e <= 0.0)
}

/// `proposed`, or the value nearest it whose change from `current` is within `max` exactly.
/// `current + k * d` rounds (by up to half an ulp of the result), and so does the snap to the
/// target: either can land just past `max`. The result lies between `current` and
/// `proposed`, so it keeps every bound both of them keep (the velocity limits).
fn within_change(current: f32, proposed: f32, max: f64) -> f32 {
    if change_within(current, proposed, max) {
        return proposed;
    }
    let c = f64::from(current);
    let mut v = f64::from(proposed).max(c - max).min(c + max) as f32;
    // The f64 bounds and the cast to f32 round too, by less than an ulp of `v`: one step
    // towards `current` absorbs that. `current` itself is always within (a change of zero).
    for _ in 0..2 {
        if change_within(current, v, max) {
            return v;
        }
        v = if v > current {
            v.next_down()
        } else {
            v.next_up()
        };
    }
    current
}

impl Limiter {
    pub fn new(limits: Limits) -> Self {
        Limiter {
            limits: limits.sanitized(),
            v: 0.0,
            w: 0.0,
            last: None,
        }
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The current command.
    pub fn current(&self) -> (f32, f32) {
        (self.v, self.w)
    }

    /// Scales `(v, w)` into the velocity limits by one common factor. The scaled product can
    /// round one ulp past a limit (`v * (v_max / v)`), so each axis is clamped last.
    pub fn clamp_velocity(&self, v: f32, w: f32) -> (f32, f32) {
        let (v, w) = (finite_or_zero(v), finite_or_zero(w));
        let l = &self.limits;
        let v_bound = if v >= 0.0 { l.v_max } else { l.v_reverse_max };
        let mut scale = 1.0f32;
        if v.abs() > v_bound {
            scale = scale.min(v_bound / v.abs());
        }
        if w.abs() > l.w_max {
            scale = scale.min(l.w_max / w.abs());
        }
        self.within_limits(v * scale, w * scale)
    }

    /// The last word on every output: inside the velocity limits, bit for bit.
    fn within_limits(&self, v: f32, w: f32) -> (f32, f32) {
        let l = &self.limits;
        (
            finite_or_zero(v).clamp(-l.v_reverse_max, l.v_max),
            finite_or_zero(w).clamp(-l.w_max, l.w_max),
        )
    }

    /// Moves the command towards `target` as far as the limits allow by `now`.
    pub fn step(&mut self, target: (f32, f32), now: Instant) -> (f32, f32) {
        let dt = self.last.map_or(0.0, |t| now.since(t).as_secs_f32());
        self.last = Some(now);
        let (tv, tw) = self.clamp_velocity(target.0, target.1);
        let l = self.limits;
        let (dv, dw) = (tv - self.v, tw - self.w);
        let max_dv = allowed_change(self.v, tv, l.v_accel, l.v_decel, dt);
        let max_dw = allowed_change(self.w, tw, l.w_accel, l.w_decel, dt);
        let mut k = 1.0f64;
        if f64::from(dv.abs()) > max_dv {
            k = k.min(max_dv / f64::from(dv.abs()));
        }
        if f64::from(dw.abs()) > max_dw {
            k = k.min(max_dw / f64::from(dw.abs()));
        }
        // The common factor keeps the direction of the change.
        let k = k as f32;
        let (v, w) = (self.v + k * dv, self.w + k * dw);
        // Snap to the target when within rounding, so a stop ends at exactly zero.
        let v = if (v - tv).abs() <= f32::EPSILON {
            tv
        } else {
            v
        };
        let w = if (w - tw).abs() <= f32::EPSILON {
            tw
        } else {
            w
        };
        // Inside the velocity limits, then within the change allowed: each moves the value
        // towards the previous command, which keeps both bounds, so neither undoes the other.
        let (v, w) = self.within_limits(v, w);
        self.v = within_change(self.v, v, max_dv);
        self.w = within_change(self.w, w, max_dw);
        (self.v, self.w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time::Instant;

    fn ms(t: u64) -> Instant {
        Instant::from_millis(t)
    }

    #[test]
    fn ramps_up_at_the_acceleration_limit_and_keeps_the_curvature() {
        let mut l = Limiter::new(Limits::default());
        l.step((0.0, 0.0), ms(0));
        let mut prev = (0.0f32, 0.0f32);
        for i in 1..=100 {
            let (v, w) = l.step((0.7, 2.0), ms(10 * i));
            assert!(
                v - prev.0 <= 1.5 * 0.01 + 1e-6,
                "step {i}: dv {}",
                v - prev.0
            );
            assert!((w - prev.1).abs() <= 8.0 * 0.01 + 1e-6);
            if v > 0.0 && v < 0.7 {
                // Linear accel binds (0.7/1.5 s > 2.0/8 s), angular follows in proportion.
                assert!((w / v - 2.0 / 0.7).abs() < 1e-3, "curvature {}", w / v);
            }
            prev = (v, w);
        }
        assert_eq!(prev, (0.7, 2.0));
    }

    #[test]
    fn decelerates_at_the_deceleration_limit_to_exactly_zero() {
        let mut l = Limiter::new(Limits::default());
        l.step((0.7, 3.0), ms(0));
        l.step((0.7, 3.0), ms(10_000));
        assert_eq!(l.current(), (0.7, 3.0));
        let mut t = 10_000;
        let mut prev = l.current();
        while l.current() != (0.0, 0.0) {
            t += 10;
            let (v, w) = l.step((0.0, 0.0), ms(t));
            assert!(prev.0 - v <= 2.5 * 0.01 + 1e-6);
            assert!(prev.1 - w <= 12.0 * 0.01 + 1e-6);
            prev = (v, w);
            assert!(t < 11_000);
        }
        let took = (t - 10_000) as f32 / 1000.0;
        assert!(took <= Limits::default().stop_time_secs() + 0.011, "{took}");
    }

    #[test]
    fn velocity_limits_scale_both_axes_and_nan_reads_as_zero() {
        let l = Limiter::new(Limits::default());
        let (v, w) = l.clamp_velocity(1.4, 2.0);
        assert!((v - 0.7).abs() < 1e-6 && (w - 1.0).abs() < 1e-6);
        let (v, w) = l.clamp_velocity(0.35, 6.0);
        assert!((v - 0.175).abs() < 1e-6 && (w - 3.0).abs() < 1e-6);
        assert_eq!(l.clamp_velocity(-0.3, 1.0), (0.0, 0.0));
        assert_eq!(l.clamp_velocity(f32::NAN, 1.0), (0.0, 1.0));
        let mut l = Limiter::new(Limits::default());
        l.step((f32::INFINITY, f32::NAN), ms(0));
        assert_eq!(l.step((f32::INFINITY, f32::NAN), ms(1000)), (0.0, 0.0));
    }

    #[test]
    fn time_going_backwards_freezes_the_command() {
        let mut l = Limiter::new(Limits::default());
        l.step((0.7, 0.0), ms(100));
        l.step((0.7, 0.0), ms(200));
        let before = l.current();
        assert_eq!(l.step((0.0, 0.0), ms(50)), before);
    }
}
