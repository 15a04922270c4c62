//! A trainer trace replayed through policy-core, step by step with its episode starts, the
//! trainer's previous actions (teacher-forced) and its raw odometry: the one loop `verify`,
//! the stage bisection and `quantize --precision auto` share.

use policy_core::{EncoderInputs, Episode, Features, Model, Odometry, PolarGoal, StepOutput};

use crate::error::ParityError;
use crate::trace::Trace;

/// What one replayed step shows of its stages.
pub struct StepView<'a> {
    pub t: usize,
    pub out: &'a StepOutput,
    /// The encoder inputs policy-core computed for this step from the raw odometry.
    pub inputs: EncoderInputs,
    /// The projector's output (`visual_dim`).
    pub visual: &'a [f32],
    /// Every GRU layer's new hidden state, layers x H.
    pub hidden: &'a [f32],
}

/// Replays `trace` through `model`, calling `each` after every step.
pub fn replay(
    model: &Model<'_>,
    trace: &Trace,
    mut each: impl FnMut(StepView<'_>),
) -> Result<(), ParityError> {
    let c = *model.config();
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut episode = Episode::new(&c, &mut hidden)?;
    let frame_bytes = 2 * c.tokens * c.embed_dim;
    for t in 0..trace.steps {
        let step_err = |error| ParityError::Step {
            step: Some(t),
            error,
        };
        if trace.episode_start[t] {
            let [r0, phi] = trace.goal[t];
            episode.start(PolarGoal { r: r0, phi }).map_err(step_err)?;
        }
        // The trainer's "none" is the embedding's extra row, index num_actions.
        let prev = trace.prev_action[t];
        episode
            .set_previous_action((prev != c.num_actions).then_some(prev))
            .map_err(step_err)?;
        let [x, y, theta, v, w] = trace.odometry[t];
        let odom = Odometry { x, y, theta, v, w };
        let inputs = episode.encoder_inputs(&odom).map_err(step_err)?;
        let features = Features::F16Le(&trace.features[t * frame_bytes..(t + 1) * frame_bytes]);
        let out = model
            .step(&mut scratch, &mut episode, features, &odom)
            .map_err(step_err)?;
        each(StepView {
            t,
            out: &out,
            inputs,
            visual: model.last_visual(&scratch).unwrap_or(&[]),
            hidden: episode.hidden(),
        });
    }
    Ok(())
}

/// Every step's stage outputs of one replay, kept to compare two replays.
#[derive(Clone, Debug, Default)]
pub struct Recording {
    pub steps: usize,
    /// T x visual_dim.
    pub visual: Vec<f32>,
    /// T x L x H.
    pub hidden: Vec<f32>,
    /// T x A.
    pub logits: Vec<f32>,
}

/// Replays `trace` and keeps every step's projector output, hidden state and logits.
pub fn record(model: &Model<'_>, trace: &Trace) -> Result<Recording, ParityError> {
    let mut r = Recording::default();
    replay(model, trace, |s| {
        r.steps += 1;
        r.visual.extend_from_slice(s.visual);
        r.hidden.extend_from_slice(s.hidden);
        r.logits.extend_from_slice(s.out.logits());
    })?;
    Ok(r)
}

/// `|a - b| / |b|` of two equally long vectors (0 when both are zero).
pub fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    let (mut num, mut den) = (0f64, 0f64);
    for (&x, &y) in a.iter().zip(b) {
        num += ((x - y) as f64).powi(2);
        den += (y as f64).powi(2);
    }
    if den > 0.0 {
        (num / den).sqrt()
    } else if num > 0.0 {
        f64::INFINITY
    } else {
        0.0
    }
}

/// Largest `|a - b|`.
pub fn max_abs(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .fold(0f64, |m, (&x, &y)| m.max((x as f64 - y as f64).abs()))
}
