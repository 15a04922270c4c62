//! A step split over two cores (`Model::hidden_products` on a second thread while the first
//! projects the frame, then `Projected::step_with`) is bit-identical to the one-core step, for
//! every projector kind and every weight precision, across starts and the reset near the goal.

mod common;

use common::{buffers, step_config, KINDS};
use policy_core::blob::{expected_tensors, Dtype, TensorData, TensorId};
use policy_core::{
    AlignedBuf, Config, Episode, Features, HiddenProducts, Model, Odometry, PolarGoal, Projector,
    StepError, StepOutput,
};
use test_support::{random_frame, Rng, PAPER_ACTIONS};

/// [`step_config`] with a wider GRU.
fn config(projector: Projector) -> Config {
    Config {
        hidden_size: 24,
        ..step_config(projector)
    }
}

/// A random blob whose weight matrices (f16 by default) are all stored as `dtype`.
fn blob_as(c: &Config, dtype: Dtype, seed: u64) -> AlignedBuf {
    let mut rng = Rng::new(seed);
    let tensors: Vec<(TensorId, TensorData)> = expected_tensors(c)
        .as_slice()
        .iter()
        .map(|s| {
            let (rows, cols) = (s.rows, s.cols);
            let bound = 1.0 / (cols.max(1) as f32).sqrt();
            let mut draw = |n: usize| (0..n).map(|_| rng.symmetric(bound)).collect::<Vec<_>>();
            let data = match (s.id, s.dtype, dtype) {
                (TensorId::ACTIONS, _, _) => TensorData::F32 {
                    rows,
                    cols,
                    values: (0..rows).flat_map(|a| PAPER_ACTIONS[a % 28]).collect(),
                },
                (_, Dtype::F16, Dtype::I8) => TensorData::I8 {
                    rows,
                    cols,
                    values: draw(rows * cols)
                        .iter()
                        .map(|v| (v / bound * 127.0) as i8)
                        .collect(),
                    scales: vec![bound / 127.0; rows],
                },
                (_, Dtype::F16, Dtype::F16) => TensorData::F16 {
                    rows,
                    cols,
                    values: draw(rows * cols)
                        .into_iter()
                        .map(half::f16::from_f32)
                        .collect(),
                },
                _ => TensorData::F32 {
                    rows,
                    cols,
                    values: draw(rows * cols),
                },
            };
            (s.id, data)
        })
        .collect();
    AlignedBuf::from_bytes(&policy_core::blob::write(c, &tensors).unwrap())
}

/// Odometry driving straight at the goal point, into the reset radius by the last steps.
fn drive(goal: PolarGoal, steps: usize) -> Vec<Odometry> {
    (0..steps)
        .map(|t| {
            let k = t as f32 / steps as f32;
            Odometry {
                x: k * goal.r * goal.phi.cos(),
                y: k * goal.r * goal.phi.sin(),
                theta: goal.phi,
                v: 0.4,
                w: 0.1 * t as f32,
            }
        })
        .collect()
}

/// Bit patterns of everything a step returns, and of the hidden state after it.
fn bits(out: &StepOutput, hidden: &[f32]) -> (usize, bool, Vec<u32>, Vec<u32>) {
    let numbers = out
        .logits()
        .iter()
        .chain(&out.aux_goal)
        .chain(out.value.as_ref())
        .map(|v| v.to_bits())
        .collect();
    let hidden = hidden.iter().map(|v| v.to_bits()).collect();
    (out.action, out.reset, numbers, hidden)
}

type Trace = Vec<(usize, bool, Vec<u32>, Vec<u32>)>;

/// Two episodes (a second start halfway), each step on one core or split over two threads.
fn run(model: &Model<'_>, frames: &[Vec<f32>], odometry: &[Odometry], split: bool) -> Trace {
    let (mut scratch, mut hidden) = buffers(model);
    let mut products = vec![f32::NAN; model.requirements().products_f32];
    let mut episode = Episode::new(model.config(), &mut hidden).unwrap();
    let mut trace = Vec::new();
    for (t, odom) in odometry.iter().enumerate() {
        if t % 8 == 0 {
            episode.start(GOAL).unwrap();
        }
        let frame = Features::F32(&frames[t % frames.len()]);
        let out = if split {
            let episode_now = &episode;
            let (hh, projected) = std::thread::scope(|s| {
                let second = s.spawn(|| model.hidden_products(episode_now, odom, &mut products));
                let projected = model.project(&mut scratch, frame);
                (second.join().unwrap(), projected)
            });
            projected
                .unwrap()
                .step_with(&mut episode, odom, &hh.unwrap())
                .unwrap()
        } else {
            model.step(&mut scratch, &mut episode, frame, odom).unwrap()
        };
        trace.push(bits(&out, episode.hidden()));
    }
    trace
}

const GOAL: PolarGoal = PolarGoal { r: 2.6, phi: 0.4 };

#[test]
fn two_core_steps_are_bit_identical_for_every_kind_and_precision() {
    for (k, projector) in KINDS.into_iter().enumerate() {
        let c = config(projector);
        let frames: Vec<_> = (0..3).map(|i| random_frame(&c, 40 + i)).collect();
        let odometry = drive(GOAL, 16);
        for dtype in [Dtype::F16, Dtype::I8, Dtype::F32] {
            let blob = blob_as(&c, dtype, 7 + k as u64);
            let model = Model::from_bytes(blob.as_bytes()).unwrap();
            let want = run(&model, &frames, &odometry, false);
            assert!(
                want.iter().filter(|s| s.1).count() >= 1,
                "{projector:?}: the drive resets"
            );
            assert_eq!(
                run(&model, &frames, &odometry, true),
                want,
                "{projector:?} {dtype:?}"
            );
        }
    }
}

#[test]
fn products_of_another_state_are_recomputed_not_used() {
    let c = config(KINDS[0]);
    let blob = blob_as(&c, Dtype::F16, 3);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let frame = random_frame(&c, 1);
    let odom = Odometry::default();
    let (mut scratch, mut h1) = buffers(&model);
    let mut h2 = h1.clone();
    let mut products = vec![0f32; model.requirements().products_f32];
    let mut split = Episode::new(&c, &mut h1).unwrap();
    let mut plain = Episode::new(&c, &mut h2).unwrap();
    split.start(GOAL).unwrap();
    plain.start(GOAL).unwrap();
    // Products of the state before the first step, kept and offered at the second: stale.
    let stale: HiddenProducts<'_> = model.hidden_products(&split, &odom, &mut products).unwrap();
    for _ in 0..2 {
        let a = model
            .project(&mut scratch, Features::F32(&frame))
            .unwrap()
            .step_with(&mut split, &odom, &stale)
            .unwrap();
        let b = model
            .step(&mut scratch, &mut plain, Features::F32(&frame), &odom)
            .unwrap();
        assert_eq!(bits(&a, split.hidden()), bits(&b, plain.hidden()));
    }
}

#[test]
fn hidden_products_refuse_what_the_step_refuses() {
    let c = config(KINDS[4]);
    let blob = blob_as(&c, Dtype::F16, 3);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let req = model.requirements();
    assert_eq!(req.products_f32, 2 * 3 * 24);
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut products = vec![0f32; req.products_f32];
    let mut episode = Episode::new(&c, &mut hidden).unwrap();
    let odom = Odometry::default();
    assert_eq!(
        model
            .hidden_products(&episode, &odom, &mut products)
            .unwrap_err(),
        StepError::EpisodeNotStarted
    );
    episode.start(GOAL).unwrap();
    let short = req.products_f32 - 1;
    assert_eq!(
        model
            .hidden_products(&episode, &odom, &mut products[..short])
            .unwrap_err(),
        StepError::BufferTooSmall {
            buffer: "hidden products",
            needed: req.products_f32,
            got: short,
        }
    );
    let nan = Odometry {
        v: f32::NAN,
        ..odom
    };
    assert_eq!(
        model
            .hidden_products(&episode, &nan, &mut products)
            .unwrap_err(),
        StepError::NonFiniteInput { input: "odometry" }
    );
}
