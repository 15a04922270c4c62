//! A limit is a limit: whatever the targets, limits and timing, no command the limiter gives
//! is past a velocity limit, compared bit for bit, and no change between two commands is past
//! its acceleration limit times the elapsed time, compared exactly (no tolerance).

use firmware_bridge::supervisor::{Limiter, Limits};
use firmware_bridge::{Duration, Instant};
use proptest::prelude::*;

fn within(l: &Limits, (v, w): (f32, f32)) -> bool {
    v <= l.v_max && v >= -l.v_reverse_max && w <= l.w_max && w >= -l.w_max
}

/// The change of one axis from `from` to `to` is within `rate * dt`, in exact arithmetic:
/// the difference of two f32 and the product of two f32 are computed in f64, where rounding
/// can only hide an excess below 1e-16 relative, never invent one.
fn change_within(from: f32, to: f32, rate: f32, dt: f32) -> bool {
    (f64::from(to) - f64::from(from)).abs() <= f64::from(rate) * f64::from(dt)
}

/// The rate that bounds a change towards `target` (nav2's velocity smoother): the
/// acceleration limit when speeding up away from zero on the same side, the deceleration
/// limit for every other change (slowing, or through zero).
fn rate(current: f32, target: f32, accel: f32, decel: f32) -> f32 {
    if target.abs() >= current.abs() && current * target >= 0.0 {
        accel
    } else {
        decel
    }
}

/// Steps `l` to `target` at `t_ms` after a previous command `prev` at `prev_ms` (`None`: the
/// first step, which may not move) and checks both bounds on the command it gives.
fn checked_step(
    l: &mut Limiter,
    prev: Option<((f32, f32), u64)>,
    target: (f32, f32),
    t_ms: u64,
) -> Result<(f32, f32), String> {
    let limits = *l.limits();
    let (cv, cw) = l.clamp_velocity(target.0, target.1);
    let out = l.step(target, Instant::from_millis(t_ms));
    if !within(&limits, out) {
        return Err(format!(
            "step({target:?}) at {t_ms} ms = {out:?}: past a velocity limit"
        ));
    }
    let ((pv, pw), dt) = match prev {
        Some((p, p_ms)) => (p, Duration::from_millis(t_ms - p_ms).as_secs_f32()),
        None => ((0.0, 0.0), 0.0),
    };
    let v_rate = rate(pv, cv, limits.v_accel, limits.v_decel);
    let w_rate = rate(pw, cw, limits.w_accel, limits.w_decel);
    if !change_within(pv, out.0, v_rate, dt) || !change_within(pw, out.1, w_rate, dt) {
        return Err(format!(
            "step({target:?}) from {:?} after {dt} s = {out:?}: a change of ({:e}, {:e}), \
             the limits allow ({:e}, {:e})",
            (pv, pw),
            f64::from(out.0) - f64::from(pv),
            f64::from(out.1) - f64::from(pw),
            f64::from(v_rate) * f64::from(dt),
            f64::from(w_rate) * f64::from(dt),
        ));
    }
    Ok(out)
}

/// The case: `v * (v_max / v)` rounded to 0.70000005 (0x3f333334).
#[test]
fn the_scaled_velocity_is_not_one_ulp_over_v_max() {
    let l = Limiter::new(Limits::default());
    let (v, w) = l.clamp_velocity(2.696353, -2.6311598);
    assert!(
        v.to_bits() <= 0.7f32.to_bits(),
        "v = {v} ({:#x})",
        v.to_bits()
    );
    assert!(w.abs() <= 3.0);
    let mut l = Limiter::new(Limits::default());
    for t in 0..200 {
        let out = l.step((2.696353, -2.6311598), Instant::from_millis(10 * t));
        assert!(within(l.limits(), out), "step {t}: {out:?}");
    }
    assert_eq!(l.current().0.to_bits(), 0.7f32.to_bits());
}

/// The shortest case the acceleration property found before the bound was exact: a turn
/// ramping at 8 rad/s^2 in 1 ms polls went from -0.024 to -0.032, a change of
/// 8.0000013e-3 against the 8.0000004e-3 that `8.0 * 0.001` allows.
#[test]
fn a_ramp_at_one_millisecond_polls_is_not_past_w_accel_times_dt() {
    let mut l = Limiter::new(Limits::default());
    let mut prev = None;
    for t in 1..=40 {
        let out = checked_step(&mut l, prev, (0.0, -0.835_878_55), t).unwrap();
        prev = Some((out, t));
    }
    // Still ramping at the limit, not held back: 39 polls of 8e-3 after the first.
    let w = l.current().1;
    assert!((w + 0.312).abs() < 1e-5, "{w}");
}

fn limit() -> impl Strategy<Value = f32> {
    prop_oneof![Just(0.0f32), 0.0f32..10.0, Just(0.7), Just(3.0)]
}

fn target() -> impl Strategy<Value = f32> {
    prop_oneof![
        -20.0f32..20.0,
        any::<f32>(),
        Just(f32::NAN),
        Just(f32::INFINITY),
        Just(0.7),
        Just(3.0),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn no_output_ever_exceeds_a_velocity_limit(
        (v_max, v_reverse_max, w_max) in (limit(), limit(), limit()),
        accel in (0.1f32..50.0, 0.1f32..50.0, 0.1f32..50.0, 0.1f32..50.0),
        targets in prop::collection::vec((target(), target(), 0u64..400), 1..60),
    ) {
        let limits = Limits {
            v_max,
            v_reverse_max,
            w_max,
            v_accel: accel.0,
            v_decel: accel.1,
            w_accel: accel.2,
            w_decel: accel.3,
        };
        let mut l = Limiter::new(limits);
        let mut t = 0u64;
        let mut prev = None;
        for (tv, tw, dt) in targets {
            let clamped = l.clamp_velocity(tv, tw);
            prop_assert!(within(&limits, clamped), "clamp_velocity({tv}, {tw}) = {clamped:?}");
            t += dt;
            let out = checked_step(&mut l, prev, (tv, tw), t).map_err(TestCaseError::fail)?;
            prop_assert!(out.0.is_finite() && out.1.is_finite());
            prev = Some((out, t));
        }
    }

    /// The ramps a robot drives: the default limits, targets from the action table's
    /// velocities, at the supervisor's 1-10 ms polls, where the rounding of `v + k dv` used to
    /// put a change up to 2.4e-7 past `accel * dt`.
    #[test]
    fn no_change_ever_exceeds_an_acceleration_limit(
        targets in prop::collection::vec(
            (
                prop_oneof![Just(0.0f32), Just(0.2), Just(0.4), Just(0.7), -1.0f32..1.0],
                prop_oneof![-3.0f32..3.0, Just(0.0), Just(3.0), Just(-3.0)],
                1u64..10,
                1usize..80,
            ),
            1..12,
        ),
    ) {
        let mut l = Limiter::new(Limits::default());
        let mut t = 0u64;
        let mut prev = None;
        for (tv, tw, dt, polls) in targets {
            for _ in 0..polls {
                t += dt;
                let out = checked_step(&mut l, prev, (tv, tw), t).map_err(TestCaseError::fail)?;
                prev = Some((out, t));
            }
        }
    }
}
