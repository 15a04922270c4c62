//! What the blob-refusal tests share: a small model, re-sealing an edited blob so the checksum
//! passes and deeper checks are reached, and loading one.

use policy_core::blob::{expected_tensors, Dtype, TensorData, TensorId, CHECKSUM_START};
use policy_core::checksum::crc32;
use policy_core::{AlignedBuf, AttentionScore, BlobError, Config, Model, Projector};
use proptest::prelude::*;
use test_support::{random_blob, Init};

/// A small agent of `projector`: 6 tokens of 8, 12 visual values, a GRU of 5.
pub fn small_config(projector: Projector) -> Config {
    Config {
        tokens: 6,
        embed_dim: 8,
        visual_dim: 12,
        odom_dim: 4,
        action_embed_dim: 3,
        goal_dim: 4,
        hidden_size: 5,
        ..Config::paper(projector)
    }
}

/// [`small_config`] of a dot-score PAP with two queries.
pub fn small_pap_config() -> Config {
    small_config(Projector::PureAttention {
        queries: 2,
        score: AttentionScore::Dot,
    })
}

/// A random blob of [`small_pap_config`].
pub fn small_pap_blob() -> Vec<u8> {
    random_blob(&small_pap_config(), 3, &Init::FAN_IN)
}

/// Writes the checksum of an edited blob.
pub fn reseal_checksum(b: &mut [u8]) {
    let crc = crc32(&b[CHECKSUM_START..]);
    b[16..20].copy_from_slice(&crc.to_le_bytes());
}

/// What a resealed edit must keep: `b` with `edits` (offset from the checksum's start, byte)
/// written where they fall inside it and re-sealed, if it still loads, has a config that
/// validates; then `then` may ask more of the model.
pub fn edit_loads_consistently(
    mut b: Vec<u8>,
    edits: &[(usize, u8)],
    then: impl FnOnce(&Model<'_>),
) -> Result<(), TestCaseError> {
    for &(at, v) in edits {
        if let Some(byte) = b.get_mut(CHECKSUM_START + at) {
            *byte = v;
        }
    }
    reseal_checksum(&mut b);
    let aligned = AlignedBuf::from_bytes(&b);
    if let Ok(model) = Model::from_bytes(aligned.as_bytes()) {
        prop_assert!(model.config().validate().is_ok());
        then(&model);
    }
    Ok(())
}

/// Loads `b` from an aligned copy; what the reader says of it.
pub fn load(b: &[u8]) -> Result<(), BlobError> {
    load_config(b).map(|_| ())
}

/// Loads `b` from an aligned copy: the config it holds, or what the reader says of it.
pub fn load_config(b: &[u8]) -> Result<Config, BlobError> {
    let aligned = AlignedBuf::from_bytes(b);
    Model::from_bytes(aligned.as_bytes()).map(|m| *m.config())
}

/// Where an int8 blob's values come from, drawn in blob order: per weight matrix its codes,
/// then its row scales; per other tensor its values.
pub trait Int8Values {
    fn code(&mut self) -> i8;
    fn scale(&mut self) -> f32;
    fn wide(&mut self) -> f32;
}

/// Every weight matrix (f16 in the default plan) as int8 with per-row scales, every other
/// tensor f32, with the values `v` gives.
pub fn int8_tensors(config: &Config, v: &mut impl Int8Values) -> Vec<(TensorId, TensorData)> {
    expected_tensors(config)
        .as_slice()
        .iter()
        .map(|s| {
            let (rows, cols) = (s.rows, s.cols);
            let data = match s.dtype {
                Dtype::F16 => TensorData::I8 {
                    rows,
                    cols,
                    values: (0..rows * cols).map(|_| v.code()).collect(),
                    scales: (0..rows).map(|_| v.scale()).collect(),
                },
                _ => TensorData::F32 {
                    rows,
                    cols,
                    values: (0..rows * cols).map(|_| v.wide()).collect(),
                },
            };
            (s.id, data)
        })
        .collect()
}

/// Every weight matrix as int8 (per-row scales), the rest f32, from `seed`.
pub fn int8_everywhere(config: &Config, seed: u64) -> Vec<(TensorId, TensorData)> {
    struct Drawn(test_support::Rng);
    impl Int8Values for Drawn {
        fn code(&mut self) -> i8 {
            (self.0.below(255) as i32 - 127) as i8
        }
        fn scale(&mut self) -> f32 {
            0.002 + 0.01 * self.0.uniform().abs()
        }
        fn wide(&mut self) -> f32 {
            0.1 * self.0.uniform()
        }
    }
    int8_tensors(config, &mut Drawn(test_support::Rng::new(seed)))
}
