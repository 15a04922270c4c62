//! Random models and inputs with fixed seeds, for benchmarks and tests that need a blob of a
//! given shape but not a trained one.

use half::f16;
use policy_core::blob::{expected_tensors, Dtype, TensorData, TensorId};
use policy_core::Config;

use crate::model_config::ModelSpec;

/// SplitMix64: small, seedable, good enough for test data.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [-1, 1).
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 23) as f32 - 1.0
    }
}

/// A blob for `config` with uniform weights scaled by 1/sqrt(fan-in), as a trainer's init
/// would give, and the paper's action table.
pub fn random_blob(config: &Config, seed: u64) -> Vec<u8> {
    let mut rng = Rng::new(seed);
    let actions = ModelSpec::paper_actions();
    let tensors: Vec<(TensorId, TensorData)> = expected_tensors(config)
        .as_slice()
        .iter()
        .map(|s| {
            let n = s.rows * s.cols;
            let scale = 1.0 / (s.cols.max(1) as f32).sqrt();
            let data = if s.id == TensorId::ACTIONS {
                let values = (0..s.rows)
                    .flat_map(|a| actions.get(a).copied().unwrap_or([0.0, 0.0]))
                    .collect();
                TensorData::F32 {
                    rows: s.rows,
                    cols: s.cols,
                    values,
                }
            } else {
                match s.dtype {
                    Dtype::F16 => TensorData::F16 {
                        rows: s.rows,
                        cols: s.cols,
                        values: (0..n)
                            .map(|_| f16::from_f32(rng.uniform() * scale))
                            .collect(),
                    },
                    Dtype::F32 => TensorData::F32 {
                        rows: s.rows,
                        cols: s.cols,
                        values: (0..n).map(|_| rng.uniform() * scale).collect(),
                    },
                }
            };
            (s.id, data)
        })
        .collect();
    policy_core::blob::write(config, &tensors)
        .expect("the tensor list comes from the config itself")
}

/// Random features for one frame (P x E), roughly ViT-like in scale.
pub fn random_frame(config: &Config, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    (0..config.tokens * config.embed_dim)
        .map(|_| rng.uniform() * 2.0)
        .collect()
}
