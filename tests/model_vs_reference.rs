//! policy-core against the plain f64 reference (tests/common/reference.rs) over random configs,
//! weights and inputs: every projector's bottleneck, and whole multi-step episodes (encoders,
//! GRU, heads, resets).
//!
//! Tolerances. The checkpoints are f16-exact, so for PAP, LPR, PCA, SAP and everything after
//! the projector the blob holds the reference's own weights; what separates the two is f32
//! against f64 arithmetic (relative 1e-7 per operation, growing with the dot-product length and
//! the softmax's amplification of score errors: 1e-4 relative is a wide margin).
//! CAP's `fc . W_o` fold is rounded to f16 (relative 2^-11 per weight), which bounds the visual
//! vector's error by about 5e-4 of the sum of |terms|; through the GRU that stays below 1e-2 of
//! the output scale, the same bound `policy-tools verify` holds the trainer's outputs to.

mod common;

use common::reference::{Reference, ReferenceEpisode};
use common::{config_from, random_checkpoint, spec_for, vit_like_frame};
use policy_core::{AlignedBuf, Episode, Features, Model, Odometry, PolarGoal, Projector};
use proptest::prelude::*;
use quantize::quantize;
use test_support::Rng;

fn max_err(ours: &[f32], reference: &[f64]) -> (f64, f64) {
    let err = ours
        .iter()
        .zip(reference)
        .map(|(a, b)| (*a as f64 - b).abs())
        .fold(0.0, f64::max);
    let scale = reference.iter().map(|b| b.abs()).fold(0.0, f64::max);
    (err, scale)
}

fn to_f64_frame(frame: &[f32], e: usize) -> Vec<Vec<f64>> {
    frame
        .chunks_exact(e)
        .map(|t| t.iter().map(|&x| x as f64).collect())
        .collect()
}

fn arb_config() -> impl Strategy<Value = policy_core::Config> {
    (
        0u8..7,
        prop::sample::select(vec![8usize, 16, 24]),
        1usize..13,
        1usize..5,
        3usize..20,
        1usize..4,
        0u8..4,
        any::<bool>(),
    )
        .prop_map(config_from)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn projector_bottleneck_matches_reference(config in arb_config(), seed in any::<u64>()) {
        let spec = spec_for(config);
        let ckpt = random_checkpoint(&spec, seed);
        let blob = AlignedBuf::from_bytes(&quantize(&spec, &ckpt).unwrap().blob);
        let model = Model::from_bytes(blob.as_bytes()).unwrap();
        let mut scratch = vec![0f32; model.requirements().scratch_f32];
        let mut rng = Rng::new(seed ^ 1);
        let frame = vit_like_frame(&config, &mut rng);
        let expected = Reference::new(&spec, &ckpt).bottleneck(&to_f64_frame(&frame, config.embed_dim));
        let projected = model.project(&mut scratch, Features::F32(&frame)).unwrap();
        let (err, scale) = max_err(projected.bottleneck(), &expected);
        prop_assert!(err <= 1e-4 * (1.0 + scale), "{:?}: bottleneck error {err:e} at scale {scale}", config.projector);
    }

    #[test]
    fn episode_matches_reference(config in arb_config(), seed in any::<u64>(), steps in 1usize..9) {
        let spec = spec_for(config);
        let ckpt = random_checkpoint(&spec, seed);
        let blob = AlignedBuf::from_bytes(&quantize(&spec, &ckpt).unwrap().blob);
        let model = Model::from_bytes(blob.as_bytes()).unwrap();
        let reference = Reference::new(&spec, &ckpt);
        let req = model.requirements();
        let mut scratch = vec![0f32; req.scratch_f32];
        let mut hidden = vec![0f32; req.hidden_f32];
        let mut episode = Episode::new(&config, &mut hidden).unwrap();
        let mut rng = Rng::new(seed ^ 2);
        // A goal ahead; the robot drives at it in 0.7 m steps, so longer runs cross the radius.
        let (r, phi) = (2.5 + 3.0 * rng.uniform().abs(), 0.3 * rng.uniform());
        episode.start(PolarGoal { r, phi }).unwrap();
        let mut ref_episode = ReferenceEpisode::start(r as f64, phi as f64, 2.0);
        let mut ref_hidden = vec![vec![0.0; config.hidden_size]; config.num_layers];
        let mut ref_prev = config.num_actions;
        let cap = matches!(config.projector, Projector::CrossAttention { .. });
        let tol = if cap { 1e-2 } else { 1e-4 };
        let (mut x, mut y, mut theta) = (0f32, 0f32, 0f32);
        for t in 0..steps {
            let frame = vit_like_frame(&config, &mut rng);
            let (v, w) = (0.7, 0.2 * rng.uniform());
            let odom = Odometry { x, y, theta, v, w };
            let out = model.step(&mut scratch, &mut episode, Features::F32(&frame), &odom).unwrap();
            let (reset, odom_in) = ref_episode.advance(x as f64, y as f64, theta as f64, v as f64, w as f64);
            prop_assert_eq!(out.reset, reset, "reset decision at step {}", t);
            if reset {
                ref_hidden.iter_mut().for_each(|h| h.fill(0.0));
                ref_prev = config.num_actions;
            }
            let expected = reference.step(&to_f64_frame(&frame, config.embed_dim), &odom_in, ref_prev, &ref_episode.goal_input, &ref_hidden);
            let (err, scale) = max_err(out.logits(), &expected.logits);
            prop_assert!(err <= tol * (1.0 + scale), "step {t}: logits error {err:e} (scale {scale})");
            let (err, scale) = max_err(&out.aux_goal, &expected.aux);
            prop_assert!(err <= tol * (1.0 + scale), "step {t}: aux error {err:e}");
            if let Some(v) = expected.value {
                let ours = out.value.unwrap();
                prop_assert!((ours as f64 - v).abs() <= tol * (1.0 + v.abs()), "step {t}: value {ours} vs {v}");
            }
            for (l, h) in expected.hidden.iter().enumerate() {
                let ours = &episode.hidden()[l * config.hidden_size..(l + 1) * config.hidden_size];
                let (err, _) = max_err(ours, h);
                prop_assert!(err <= tol, "step {t}: hidden layer {l} error {err:e}");
            }
            // The previous action fed next is the runtime's own argmax; the reference follows it.
            let best = expected.logits.iter().enumerate().fold(0, |b, (i, v)| if *v > expected.logits[b] { i } else { b });
            prop_assume!(best == out.action || cap);
            ref_prev = out.action;
            ref_hidden = expected.hidden;
            x += 0.7 * theta.cos();
            y += 0.7 * theta.sin();
            theta += w / 3.0;
        }
    }
}
