//! Random models and inputs of a given shape, for the benchmarks, `hil --paper` and the tests
//! that need a valid blob but not a trained one.

use half::f16;
use policy_core::blob::{expected_tensors, Dtype, TensorData, TensorId};
use policy_core::Config;

use crate::Rng;

/// The paper's 28 actions (v, w): v in {0, 0.2, 0.4, 0.7} m/s by w in {-3, ..., 3} rad/s,
/// v-major, as the trainer orders them.
pub const PAPER_ACTIONS: [[f32; 2]; 28] = {
    let v = [0.0, 0.2, 0.4, 0.7];
    let mut table = [[0.0; 2]; 28];
    let mut i = 0;
    while i < 28 {
        table[i] = [v[i / 7], (i % 7) as f32 - 3.0];
        i += 1;
    }
    table
};

/// Index of the stop, (0, 0), in [`PAPER_ACTIONS`].
pub const STOP_ACTION: usize = 3;

/// How [`random_blob`] draws a blob's values: every tensor uniform in a symmetric range, in
/// the blob's tensor order, one draw per value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Init {
    /// f16 tensors (the weight matrices): uniform in ±`f16_gain / sqrt(fan-in)`.
    pub f16_gain: f32,
    /// f32 tensors (biases, norms, the PCA mean): uniform in ±this, or by the f16 rule when
    /// `None`.
    pub f32_bound: Option<f32>,
    /// Added to the stop action's policy bias: negative makes a policy that rarely stops,
    /// large positive one that always does.
    pub stop_bias: f32,
}

impl Init {
    /// A trainer's initialisation: every tensor uniform in ±1/sqrt(fan-in).
    pub const FAN_IN: Init = Init {
        f16_gain: 1.0,
        f32_bound: None,
        stop_bias: 0.0,
    };

    /// A random policy that drives: larger weights than a trainer's, so its actions vary,
    /// and it rarely stops, so episodes run long enough to move.
    pub const DRIVING: Init = Init {
        f16_gain: 2.0,
        f32_bound: Some(0.5),
        stop_bias: -20.0,
    };

    fn bound(&self, dtype: Dtype, fan_in: usize) -> f32 {
        let fan_in_bound = 1.0 / (fan_in.max(1) as f32).sqrt();
        match (dtype, self.f32_bound) {
            (Dtype::F32, Some(b)) => b,
            (Dtype::F32, None) => fan_in_bound,
            // (No tensor's default dtype is int8.)
            (Dtype::F16 | Dtype::I8 | Dtype::I8Q, _) => self.f16_gain * fan_in_bound,
        }
    }
}

/// A valid blob for `config` with values drawn as `init` says from `seed`, and the paper's
/// action table ([`PAPER_ACTIONS`]; rows past its end are (0, 0)).
pub fn random_blob(config: &Config, seed: u64, init: &Init) -> Vec<u8> {
    let mut rng = Rng::new(seed);
    let tensors: Vec<(TensorId, TensorData)> = expected_tensors(config)
        .as_slice()
        .iter()
        .map(|s| {
            let n = s.rows * s.cols;
            let bound = init.bound(s.dtype, s.cols);
            let data = if s.id == TensorId::ACTIONS {
                let values = (0..s.rows)
                    .flat_map(|a| PAPER_ACTIONS.get(a).copied().unwrap_or([0.0, 0.0]))
                    .collect();
                TensorData::F32 {
                    rows: s.rows,
                    cols: s.cols,
                    values,
                }
            } else {
                match s.dtype {
                    Dtype::F16 | Dtype::I8 | Dtype::I8Q => TensorData::F16 {
                        rows: s.rows,
                        cols: s.cols,
                        values: (0..n)
                            .map(|_| f16::from_f32(rng.symmetric(bound)))
                            .collect(),
                    },
                    Dtype::F32 => {
                        let mut values: Vec<f32> = (0..n).map(|_| rng.symmetric(bound)).collect();
                        if s.id == TensorId::POLICY_BIAS && init.stop_bias != 0.0 {
                            if let Some(b) = values.get_mut(STOP_ACTION) {
                                *b += init.stop_bias;
                            }
                        }
                        TensorData::F32 {
                            rows: s.rows,
                            cols: s.cols,
                            values,
                        }
                    }
                }
            };
            (s.id, data)
        })
        .collect();
    policy_core::blob::write(config, &tensors)
        .expect("the tensor list comes from the config itself")
}

/// Random features for one frame (P x E, token-major), uniform in ±2: roughly ViT-like in
/// scale, without the outlier channels real ViTs have.
pub fn random_frame(config: &Config, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    (0..config.tokens * config.embed_dim)
        .map(|_| rng.symmetric(2.0))
        .collect()
}
