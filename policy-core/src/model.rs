//! The model: a blob validated once, its tensors exposed in place (zero-copy) as the typed
//! views the step reads. Its uses have files of their own: the step (`step.rs`), the
//! attention maps (`maps.rs`), the encoder probe (`probe.rs`) and the two-core split
//! (`two_core.rs`).

use core::fmt;

use crate::blob::layout::MAX_TENSORS;
use crate::blob::table::{locate, Header};
use crate::blob::tensor_id::TensorId;
use crate::blob::tensors::{expected_tensors, Dtype, TensorList};
use crate::blob::views::{GruLayer, Linear, Mat, MatF32, Tensors};
use crate::config::{Config, MAX_ACTIONS, MAX_LAYERS};
use crate::error::BlobError;
use crate::projector::ProjectorWeights;

/// A validated model: the config and borrowed views of every tensor.
#[derive(Clone, Copy)]
pub struct Model<'a> {
    pub(crate) config: Config,
    pub(crate) projector: ProjectorWeights<'a>,
    pub(crate) out: Linear<'a>,
    pub(crate) odom: Linear<'a>,
    pub(crate) action_embedding: Mat<'a>,
    pub(crate) goal: Linear<'a>,
    pub(crate) gru: [GruLayer<'a>; MAX_LAYERS],
    pub(crate) policy: Linear<'a>,
    pub(crate) aux: Linear<'a>,
    pub(crate) value: Option<Linear<'a>>,
    pub(crate) actions: MatF32<'a>,
    /// Bit `a` set: action `a` is a stop, `(0, 0)` in the action table. Decided once here,
    /// so the step never compares velocities.
    stop_actions: u64,
    checksum: u32,
    bytes: &'a [u8],
    version: u16,
    /// The stored dtype of each tensor, in [`expected_tensors`] order (48 bytes rather than
    /// a whole table: a model sits on an MCU's stack).
    dtypes: [Dtype; MAX_TENSORS],
}

impl<'a> Model<'a> {
    /// Validates `bytes` as a blob: magic, version, size, checksum, config, and every tensor's
    /// dtype, shape, offset, alignment and values. Only the canonical layout loads (table
    /// entries in the config's order, each tensor at the previous end rounded up to 64, every
    /// padding byte zero, nothing after the last tensor's padding; weights/README.md, section
    /// 5), so one model has one byte string and one hash. Nothing is read out of bounds and
    /// nothing panics, whatever the bytes.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, BlobError> {
        let header = Header::parse(bytes)?;
        let tensors = locate(bytes, &header)?;
        Self::from_tensors(header, &tensors, bytes)
    }

    /// The typed views of the located tensors.
    fn from_tensors(header: Header, t: &Tensors<'a>, bytes: &'a [u8]) -> Result<Self, BlobError> {
        let config = header.config;
        let mut dtypes = [Dtype::F32; MAX_TENSORS];
        for (d, spec) in dtypes.iter_mut().zip(t.list().as_slice()) {
            *d = spec.dtype;
        }
        let mut gru = [GruLayer::EMPTY; MAX_LAYERS];
        for (layer, g) in gru.iter_mut().enumerate().take(config.num_layers) {
            *g = GruLayer {
                w_ih: t.mat(TensorId::gru_w_ih(layer))?,
                w_hh: t.mat(TensorId::gru_w_hh(layer))?,
                b_ih: t.bias(TensorId::gru_b_ih(layer))?,
                b_hh: t.bias(TensorId::gru_b_hh(layer))?,
            };
        }
        let value = if config.has_value_head {
            Some(t.linear(TensorId::VALUE_HEAD_WEIGHT, TensorId::VALUE_HEAD_BIAS)?)
        } else {
            None
        };
        let actions = t.mat_f32(TensorId::ACTIONS)?;
        Ok(Model {
            config,
            projector: config.projector.weights(t)?,
            out: t.linear(TensorId::OUT_WEIGHT, TensorId::OUT_BIAS)?,
            odom: t.linear(TensorId::ODOM_WEIGHT, TensorId::ODOM_BIAS)?,
            action_embedding: t.mat(TensorId::ACTION_EMBEDDING)?,
            goal: t.linear(TensorId::GOAL_WEIGHT, TensorId::GOAL_BIAS)?,
            gru,
            policy: t.linear(TensorId::POLICY_WEIGHT, TensorId::POLICY_BIAS)?,
            aux: t.linear(TensorId::AUX_WEIGHT, TensorId::AUX_BIAS)?,
            value,
            stop_actions: stop_actions(&actions),
            actions,
            checksum: header.checksum,
            bytes,
            version: header.version,
            dtypes,
        })
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The blob's CRC-32, as stored (and verified) in its header.
    pub fn checksum(&self) -> u32 {
        self.checksum
    }

    /// The blob's format version (1 or 2).
    pub fn format_version(&self) -> u16 {
        self.version
    }

    /// Every tensor with its shape and stored dtype, in blob order.
    pub fn tensor_table(&self) -> TensorList {
        let mut table = expected_tensors(&self.config);
        for (slot, d) in self.dtypes.iter().enumerate().take(table.as_slice().len()) {
            table.set_dtype(slot, *d);
        }
        table
    }

    /// Bytes of the blob (what flash must hold).
    pub fn blob_size(&self) -> usize {
        self.bytes.len()
    }

    /// The whole blob as validated, for what identifies or signs it (a hash, a signature).
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// The (v, w) velocity pair of an action.
    pub fn action_velocity(&self, action: usize) -> Option<(f32, f32)> {
        (action < self.actions.rows).then(|| {
            let r = self.actions.row(action);
            (r[0], r[1])
        })
    }

    /// Whether `action` is a stop, `(0, 0)` in the blob's action table: the paper's end of an
    /// episode.
    pub fn is_stop(&self, action: usize) -> bool {
        action < MAX_ACTIONS && self.stop_actions & (1 << action) != 0
    }

    /// The first stop action of the table, if it has one.
    pub fn stop_action(&self) -> Option<usize> {
        (self.stop_actions != 0).then(|| self.stop_actions.trailing_zeros() as usize)
    }
}

// One bit per action.
const _: () = assert!(MAX_ACTIONS <= 64);

/// The stop actions of an action table (validated: at most `MAX_ACTIONS` rows).
fn stop_actions(actions: &MatF32<'_>) -> u64 {
    let mut mask = 0u64;
    for a in 0..actions.rows.min(MAX_ACTIONS) {
        if actions.row(a) == [0.0, 0.0] {
            mask |= 1 << a;
        }
    }
    mask
}

/// The config, the sizes and the checksum; never the weights.
impl fmt::Debug for Model<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Model")
            .field("config", &self.config)
            .field("blob_bytes", &self.bytes.len())
            .field("checksum", &format_args!("{:#010x}", self.checksum))
            .field("requirements", &self.requirements())
            .field("stop_action", &self.stop_action())
            .finish()
    }
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use std::format;
    use std::vec::Vec;

    use super::*;
    use crate::blob::{write, TensorData};
    use crate::config::{AttentionScore, Projector};

    /// A small PAP blob whose action table is `actions`, every weight 0.01; 4-aligned.
    fn blob(actions: &[[f32; 2]]) -> Vec<u32> {
        let config = Config {
            tokens: 6,
            embed_dim: 8,
            visual_dim: 12,
            odom_dim: 4,
            num_actions: actions.len(),
            action_embed_dim: 3,
            goal_dim: 4,
            hidden_size: 5,
            ..Config::paper(Projector::PureAttention {
                queries: 2,
                score: AttentionScore::Dot,
            })
        };
        let tensors: Vec<_> = expected_tensors(&config)
            .as_slice()
            .iter()
            .map(|s| {
                let (rows, cols, n) = (s.rows, s.cols, s.rows * s.cols);
                let data = match (s.id, s.dtype) {
                    (TensorId::ACTIONS, _) => TensorData::F32 {
                        rows,
                        cols,
                        values: actions.iter().flatten().copied().collect(),
                    },
                    (_, Dtype::F16) => TensorData::F16 {
                        rows,
                        cols,
                        values: std::vec![half::f16::from_f32(0.01); n],
                    },
                    (_, Dtype::F32) => TensorData::F32 {
                        rows,
                        cols,
                        values: std::vec![0.01; n],
                    },
                    (_, Dtype::I8 | Dtype::I8Q) => unreachable!("no default dtype is int8"),
                };
                (s.id, data)
            })
            .collect();
        let bytes = write(&config, &tensors).expect("a valid blob");
        bytes
            .chunks(4)
            .map(|c| {
                let mut w = [0u8; 4];
                w[..c.len()].copy_from_slice(c);
                u32::from_le_bytes(w)
            })
            .collect()
    }

    #[test]
    fn stop_actions_are_the_zero_rows_of_the_table() {
        let words = blob(&[[0.2, 1.0], [0.0, 1.0], [0.0, 0.0], [0.4, 0.0], [-0.0, 0.0]]);
        let model = Model::from_bytes(bytemuck::cast_slice(&words)).expect("loads");
        let stops: Vec<usize> = (0..6).filter(|&a| model.is_stop(a)).collect();
        assert_eq!(stops, [2, 4]);
        assert_eq!(model.stop_action(), Some(2));
        let words = blob(&[[0.2, 1.0], [0.0, 1.0]]);
        let model = Model::from_bytes(bytemuck::cast_slice(&words)).expect("loads");
        assert_eq!(model.stop_action(), None);
        assert!(!model.is_stop(usize::MAX));
    }

    #[test]
    fn debug_shows_the_config_and_checksum_not_the_weights() {
        let words = blob(&[[0.0, 0.0], [0.2, 1.0]]);
        let model = Model::from_bytes(bytemuck::cast_slice(&words)).expect("loads");
        let shown = format!("{model:?}");
        assert!(shown.contains("PureAttention"), "{shown}");
        assert!(
            shown.contains(&format!("{:#010x}", model.checksum())),
            "{shown}"
        );
        assert!(!shown.contains("0.01"), "weights printed: {shown}");
        assert!(shown.len() < 1000, "{} bytes: {shown}", shown.len());
    }
}
