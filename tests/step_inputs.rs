//! Streaming is exact, and bad step inputs are refused with the episode left unchanged.

mod common;

use common::{buffers, step_config as config, STREAMING};
use policy_core::{
    AlignedBuf, Config, Episode, Features, Model, Odometry, PolarGoal, Projector, StepError,
};
use proptest::prelude::*;
use test_support::{random_blob, random_frame, Init, Rng};

fn f16_bytes(v: &[f32]) -> (Vec<f32>, Vec<u8>) {
    let rounded: Vec<f32> = v.iter().map(|x| half::f16::from_f32(*x).to_f32()).collect();
    let bytes = v
        .iter()
        .flat_map(|x| half::f16::from_f32(*x).to_le_bytes())
        .collect();
    (rounded, bytes)
}

proptest! {
    /// Tokens pushed in any chunking give the very same step as the whole frame at once, and
    /// f16 bytes give the same step as their f32 values.
    #[test]
    fn chunked_f16_stream_equals_whole_frame(which in 0usize..5, cuts in prop::collection::vec(1usize..4, 1..10), seed in any::<u64>()) {
        let c = config(STREAMING[which]);
        let blob = AlignedBuf::from_bytes(&random_blob(&c, seed, &Init::FAN_IN));
        let model = Model::from_bytes(blob.as_bytes()).unwrap();
        let (frame, bytes) = f16_bytes(&random_frame(&c, seed ^ 3));
        let odom = Odometry { x: 0.3, y: 0.1, theta: 0.2, v: 0.4, w: 1.0 };
        let run = |stream: bool| {
            let (mut scratch, mut hidden) = buffers(&model);
            let mut ep = Episode::new(&c, &mut hidden).unwrap();
            ep.start(PolarGoal { r: 6.0, phi: -0.4 }).unwrap();
            let out = if stream {
                let mut f = model.begin_frame(&mut scratch).unwrap();
                let mut at = 0;
                for n in cuts.iter().cycle() {
                    if at == c.tokens { break; }
                    let n = (*n).min(c.tokens - at);
                    f.push(Features::F16Le(&bytes[2 * at * c.embed_dim..2 * (at + n) * c.embed_dim])).unwrap();
                    at += n;
                }
                f.step(&mut ep, &odom).unwrap()
            } else {
                model.step(&mut scratch, &mut ep, Features::F32(&frame), &odom).unwrap()
            };
            (out, ep.hidden().to_vec())
        };
        prop_assert_eq!(run(true), run(false));
    }
}

fn setup(c: &Config) -> (AlignedBuf, Vec<f32>) {
    (
        AlignedBuf::from_bytes(&random_blob(c, 1, &Init::FAN_IN)),
        random_frame(c, 2),
    )
}

#[test]
fn nan_feature_is_refused_and_changes_nothing() {
    let c = config(STREAMING[1]);
    let (blob, mut frame) = setup(&c);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&model);
    let mut ep = Episode::new(&c, &mut hidden).unwrap();
    ep.start(PolarGoal { r: 6.0, phi: 0.0 }).unwrap();
    let odom = Odometry::default();
    model
        .step(&mut scratch, &mut ep, Features::F32(&frame), &odom)
        .unwrap();
    let before = (ep.hidden().to_vec(), ep.previous_action());
    frame[5 * c.embed_dim + 3] = f32::NAN;
    assert_eq!(
        model.step(&mut scratch, &mut ep, Features::F32(&frame), &odom),
        Err(StepError::NonFiniteFeature { token: 5 })
    );
    assert_eq!((ep.hidden().to_vec(), ep.previous_action()), before);
    // A chunk with an Inf is refused whole; the frame keeps what it had.
    let mut f = model.begin_frame(&mut scratch).unwrap();
    let good = &frame[..c.embed_dim];
    f.push(Features::F32(good)).unwrap();
    let mut bad = frame[..2 * c.embed_dim].to_vec();
    bad[c.embed_dim + 1] = f32::INFINITY;
    assert_eq!(
        f.push(Features::F32(&bad)),
        Err(StepError::NonFiniteFeature { token: 2 })
    );
    assert_eq!(f.tokens(), 1);
}

#[test]
fn bad_counts_odometry_and_buffers_are_refused() {
    let c = config(STREAMING[0]);
    let (blob, frame) = setup(&c);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&model);
    let mut ep = Episode::new(&c, &mut hidden).unwrap();
    let odom = Odometry::default();
    assert_eq!(
        model.step(&mut scratch, &mut ep, Features::F32(&frame), &odom),
        Err(StepError::EpisodeNotStarted)
    );
    ep.start(PolarGoal { r: 6.0, phi: 0.0 }).unwrap();
    let short = &frame[..frame.len() - c.embed_dim];
    assert_eq!(
        model.step(&mut scratch, &mut ep, Features::F32(short), &odom),
        Err(StepError::MissingTokens {
            got: c.tokens - 1,
            expected: c.tokens
        })
    );
    assert_eq!(
        model.step(&mut scratch, &mut ep, Features::F32(&frame[..7]), &odom),
        Err(StepError::RaggedTokens {
            len: 7,
            embed_dim: c.embed_dim
        })
    );
    let nan_odom = Odometry {
        theta: f32::NAN,
        ..odom
    };
    assert_eq!(
        model.step(&mut scratch, &mut ep, Features::F32(&frame), &nan_odom),
        Err(StepError::NonFiniteInput { input: "odometry" })
    );
    assert!(
        ep.hidden().iter().all(|h| *h == 0.0),
        "a refused step changed the hidden state"
    );
    let mut small = vec![0f32; model.requirements().scratch_f32 - 1];
    assert!(matches!(
        model.step(&mut small, &mut ep, Features::F32(&frame), &odom),
        Err(StepError::BufferTooSmall { .. })
    ));
    let mut f = model.begin_frame(&mut scratch).unwrap();
    f.push(Features::F32(&frame)).unwrap();
    assert_eq!(
        f.push(Features::F32(&frame[..c.embed_dim])),
        Err(StepError::TooManyTokens { tokens: c.tokens })
    );
    assert!(ep.set_previous_action(Some(c.num_actions + 1)).is_err());
    assert!(ep.set_previous_action(Some(c.num_actions)).is_err());
    let mut tiny = vec![0f32; 3];
    assert!(Episode::new(&c, &mut tiny).is_err());
}

#[test]
fn sap_refuses_to_stream_but_steps_whole_frames() {
    let c = config(Projector::SelfAttention {
        qk_dim: 8,
        value_dim: 4,
    });
    let (blob, frame) = setup(&c);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    assert!(matches!(
        model.begin_frame(&mut scratch),
        Err(StepError::NeedsWholeFrame)
    ));
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut ep = Episode::new(&c, &mut hidden).unwrap();
    ep.start(PolarGoal { r: 6.0, phi: 0.0 }).unwrap();
    assert!(model
        .step(
            &mut scratch,
            &mut ep,
            Features::F32(&frame),
            &Odometry::default()
        )
        .is_ok());
}

#[test]
fn host_bottleneck_equals_controller_projection() {
    // The split deployment: the host computes the PAP maps, the controller runs the rest.
    let c = config(STREAMING[1]);
    let (blob, frame) = setup(&c);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let maps = model
        .project(&mut scratch, Features::F32(&frame))
        .unwrap()
        .bottleneck()
        .to_vec();
    for m in maps.chunks(c.tokens) {
        assert!(
            (m.iter().sum::<f32>() - 1.0).abs() < 1e-5,
            "a PAP map is a distribution"
        );
    }
    let odom = Odometry {
        x: 0.1,
        ..Odometry::default()
    };
    let mut rng = Rng::new(4);
    let goal = PolarGoal {
        r: 5.0 + rng.uniform(),
        phi: 0.0,
    };
    let mut h1 = vec![0f32; req.hidden_f32];
    let mut h2 = vec![0f32; req.hidden_f32];
    let (mut e1, mut e2) = (
        Episode::new(&c, &mut h1).unwrap(),
        Episode::new(&c, &mut h2).unwrap(),
    );
    e1.start(goal).unwrap();
    e2.start(goal).unwrap();
    let a = model
        .step(&mut scratch, &mut e1, Features::F32(&frame), &odom)
        .unwrap();
    let b = model
        .step_bottleneck(&mut scratch, &mut e2, &maps, &odom)
        .unwrap();
    assert_eq!(a, b);
    assert!(matches!(
        model.step_bottleneck(&mut scratch, &mut e2, &maps[1..], &odom),
        Err(StepError::WrongBottleneck { .. })
    ));
}
