//! Absolute odometry (weights/README.md section 3): an episode started at an arbitrary pose with
//! `Episode::start_at`, fed the robot's absolute odometry, steps as one started at zero with
//! the same motion as relative odometry: bit for bit where the frame change is exact, within
//! f32 rounding of the re-anchoring elsewhere.

mod common;

use common::{buffers, step_config};
use policy_core::{
    AlignedBuf, Config, Episode, Features, Model, Odometry, PolarGoal, Pose, Projector, StepError,
    StepOutput,
};
use proptest::prelude::*;
use test_support::{random_blob, random_frame, Init};

/// [`step_config`] of a PCA over 6 tokens.
fn config() -> Config {
    Config {
        tokens: 6,
        ..step_config(Projector::Pca { components: 4 })
    }
}

/// One episode's outputs and final hidden state, started relative (`None`) or at a pose.
fn run(
    model: &Model<'_>,
    frames: &[Vec<f32>],
    goal: PolarGoal,
    start: Option<Pose>,
    odometry: &[Odometry],
) -> (Vec<StepOutput>, Vec<f32>) {
    let (mut scratch, mut hidden) = buffers(model);
    let mut episode = Episode::new(model.config(), &mut hidden).unwrap();
    match start {
        Some(pose) => episode.start_at(goal, pose).unwrap(),
        None => episode.start(goal).unwrap(),
    }
    let outputs = odometry
        .iter()
        .zip(frames.iter().cycle())
        .map(|(odom, frame)| {
            model
                .step(&mut scratch, &mut episode, Features::F32(frame), odom)
                .unwrap()
        })
        .collect();
    (outputs, episode.hidden().to_vec())
}

/// `rel` (a pose relative to `start`) in the frame `start` is given in, rounded once to f32.
fn compose(start: (f64, f64, f64), rel: &Odometry) -> Odometry {
    let (x0, y0, t0) = start;
    let (s, c) = t0.sin_cos();
    let (rx, ry) = (f64::from(rel.x), f64::from(rel.y));
    Odometry {
        x: (x0 + c * rx - s * ry) as f32,
        y: (y0 + s * rx + c * ry) as f32,
        theta: (t0 + f64::from(rel.theta)) as f32,
        v: rel.v,
        w: rel.w,
    }
}

/// A drive towards the goal point, `steps` poses relative to the start, on a grid of 1/1024 m
/// and 1/1024 rad so that adding a coarse-grid offset to it is exact in f32.
fn drive(goal: PolarGoal, steps: usize, wiggle: &[f32]) -> Vec<Odometry> {
    let (gx, gy) = (goal.r * goal.phi.cos(), goal.r * goal.phi.sin());
    let grid = |v: f32| (v * 1024.0).round() / 1024.0;
    (0..steps)
        .map(|t| {
            let k = t as f32 / steps as f32;
            let n = wiggle[t % wiggle.len()];
            Odometry {
                x: grid(k * gx + n),
                y: grid(k * gy - n),
                theta: grid(goal.phi + 3.0 * n),
                v: 0.4,
                w: n,
            }
        })
        .collect()
}

fn setup(seed: u64) -> (AlignedBuf, Vec<Vec<f32>>) {
    let c = config();
    let blob = AlignedBuf::from_bytes(&random_blob(&c, seed, &Init::FAN_IN));
    let frames = (0..3).map(|i| random_frame(&c, seed ^ i)).collect();
    (blob, frames)
}

/// A random agent's seed, a goal 2.5 to 4.5 m out in any direction, and the wiggle of the
/// drive towards it.
fn drives() -> impl Strategy<Value = (u64, PolarGoal, Vec<f32>)> {
    let wiggle = prop::collection::vec(-0.2f32..0.2, 1..5);
    (any::<u64>(), 2.5f32..4.5, -3.1f32..3.1, wiggle)
        .prop_map(|(seed, r, phi, wiggle)| (seed, PolarGoal { r, phi }, wiggle))
}

proptest! {
    /// A pure translation by a coarse-grid offset is exact in f32 both ways: the episode
    /// started there gives the very same outputs, resets and hidden state.
    #[test]
    fn translated_start_steps_bit_for_bit(
        (seed, goal, wiggle) in drives(),
        (ox, oy) in (-4096i32..4096, -4096i32..4096),
    ) {
        let (blob, frames) = setup(seed);
        let model = Model::from_bytes(blob.as_bytes()).unwrap();
        let relative = drive(goal, 12, &wiggle);
        let (x0, y0) = (ox as f32 / 64.0, oy as f32 / 64.0);
        let absolute: Vec<Odometry> = relative
            .iter()
            .map(|o| Odometry { x: o.x + x0, y: o.y + y0, ..*o })
            .collect();
        let start = Pose { x: x0, y: y0, theta: 0.0 };
        let expected = run(&model, &frames, goal, None, &relative);
        prop_assert!(expected.0.iter().any(|o| o.reset), "the drive reaches the radius");
        prop_assert_eq!(run(&model, &frames, goal, Some(start), &absolute), expected);
    }

    /// Any start pose, rotation included: the same resets and actions, and logits and hidden
    /// state within the f32 rounding of re-anchoring poses some hundred metres out.
    #[test]
    fn rotated_start_steps_alike(
        (seed, goal, wiggle) in drives(),
        start in (-300.0f64..300.0, -300.0f64..300.0, -20.0f64..20.0),
    ) {
        let (blob, frames) = setup(seed);
        let model = Model::from_bytes(blob.as_bytes()).unwrap();
        let relative = drive(goal, 12, &wiggle);
        // Re-anchoring moves a pose by ~1e-5 m: keep clear of the reset radius by more.
        let (gx, gy) = (goal.r * goal.phi.cos(), goal.r * goal.phi.sin());
        prop_assume!(relative
            .iter()
            .all(|o| ((gx - o.x).hypot(gy - o.y) - 2.0).abs() > 1e-3));
        let absolute: Vec<Odometry> = relative.iter().map(|o| compose(start, o)).collect();
        let pose = Pose { x: start.0 as f32, y: start.1 as f32, theta: start.2 as f32 };
        let (want, want_hidden) = run(&model, &frames, goal, None, &relative);
        let (got, got_hidden) = run(&model, &frames, goal, Some(pose), &absolute);
        let close = |a: f32, b: f32| (a - b).abs() <= 1e-3 * (1.0 + a.abs());
        for (t, (a, b)) in want.iter().zip(&got).enumerate() {
            prop_assert_eq!(a.reset, b.reset, "step {}", t);
            prop_assert_eq!(a.action, b.action, "step {}: {:?} vs {:?}", t, a.logits(), b.logits());
            for (x, y) in a.logits().iter().zip(b.logits()) {
                prop_assert!(close(*x, *y), "step {}: logit {} vs {}", t, x, y);
            }
        }
        for (x, y) in want_hidden.iter().zip(&got_hidden) {
            prop_assert!(close(*x, *y), "hidden {} vs {}", x, y);
        }
    }
}

#[test]
fn started_at_the_zero_pose_it_is_the_relative_episode() {
    let (blob, frames) = setup(5);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let goal = PolarGoal { r: 3.0, phi: 0.7 };
    let odometry = drive(goal, 10, &[0.05, -0.1, 0.15]);
    assert_eq!(
        run(&model, &frames, goal, Some(Pose::default()), &odometry),
        run(&model, &frames, goal, None, &odometry)
    );
}

#[test]
fn non_finite_start_pose_or_overflowing_odometry_is_refused() {
    let (blob, frames) = setup(6);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&model);
    let mut episode = Episode::new(model.config(), &mut hidden).unwrap();
    let goal = PolarGoal { r: 3.0, phi: 0.0 };
    let bad = Pose {
        theta: f32::NAN,
        ..Pose::default()
    };
    assert_eq!(
        episode.start_at(goal, bad),
        Err(StepError::NonFiniteInput {
            input: "start pose"
        })
    );
    assert!(!episode.is_started());
    let far = Pose {
        x: -3e38,
        ..Pose::default()
    };
    episode.start_at(goal, far).unwrap();
    let odom = Odometry {
        x: 3e38,
        ..Odometry::default()
    };
    assert_eq!(
        model.step(&mut scratch, &mut episode, Features::F32(&frames[0]), &odom),
        Err(StepError::NonFiniteInput {
            input: "odometry relative to the start pose"
        })
    );
    assert!(episode.previous_action().is_none());
}
