//! A limit is a limit: whatever the targets, limits and timing, no command the limiter gives
//! is past a velocity limit, compared bit for bit (no tolerance).

use firmware_bridge::supervisor::{Limiter, Limits};
use firmware_bridge::Instant;
use proptest::prelude::*;

fn within(l: &Limits, (v, w): (f32, f32)) -> bool {
    v <= l.v_max && v >= -l.v_reverse_max && w <= l.w_max && w >= -l.w_max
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
        for (tv, tw, dt) in targets {
            let clamped = l.clamp_velocity(tv, tw);
            prop_assert!(within(&limits, clamped), "clamp_velocity({tv}, {tw}) = {clamped:?}");
            t += dt;
            let out = l.step((tv, tw), Instant::from_millis(t));
            prop_assert!(within(&limits, out), "step({tv}, {tw}) at {t} ms = {out:?}");
            prop_assert!(out.0.is_finite() && out.1.is_finite());
        }
    }
}
