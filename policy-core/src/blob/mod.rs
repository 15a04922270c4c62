//! The firmware blob: format constants, tensor identities and the tensor list a config implies.
//! The byte layout is specified in `weights/README.md`; the reader and the writer both derive
//! what they expect from [`expected_tensors`], so the two cannot disagree.

mod reader;
#[cfg(feature = "std")]
mod writer;

pub use reader::Model;
pub(crate) use reader::{GruLayer, Linear, MatF16, MatF32, ProjectorWeights};
#[cfg(feature = "std")]
pub use writer::{write, TensorData};

use core::fmt;

use crate::config::{Config, Projector, AUX_OUTPUTS, GOAL_INPUTS, MAX_LAYERS, ODOM_INPUTS};

pub const MAGIC: [u8; 8] = *b"NAVPOLB\0";
pub const FORMAT_VERSION: u16 = 1;
/// Bytes covered by the checksum start here (everything after the checksum field).
pub const CHECKSUM_START: usize = 20;
pub const CONFIG_OFFSET: usize = 20;
pub const CONFIG_SIZE: usize = 64;
pub const TABLE_OFFSET: usize = CONFIG_OFFSET + CONFIG_SIZE;
pub const ENTRY_SIZE: usize = 20;
/// Every tensor starts on a cache line, which also satisfies f16/f32 alignment.
pub const TENSOR_ALIGN: usize = 64;
/// The most tensors any config implies.
pub const MAX_TENSORS: usize = 48;

/// Element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    F16 = 1,
    F32 = 2,
}

impl Dtype {
    pub const fn size(self) -> usize {
        match self {
            Dtype::F16 => 2,
            Dtype::F32 => 4,
        }
    }
}

/// A tensor's identity in the blob (`weights/README.md`, table of tensors).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct TensorId(pub u16);

impl TensorId {
    pub const SCORE_VECTORS: Self = Self(0x0001);
    pub const VALUE_WEIGHT: Self = Self(0x0002);
    pub const OUT_WEIGHT: Self = Self(0x0004);
    pub const OUT_BIAS: Self = Self(0x0005);
    pub const REDUCE_WEIGHT: Self = Self(0x0006);
    pub const REDUCE_BIAS: Self = Self(0x0007);
    pub const SAP_QUERY_WEIGHT: Self = Self(0x000A);
    pub const SAP_QUERY_BIAS: Self = Self(0x000B);
    pub const SAP_KEY_WEIGHT: Self = Self(0x000C);
    pub const SAP_KEY_BIAS: Self = Self(0x000D);
    pub const SAP_VALUE_WEIGHT: Self = Self(0x000E);
    pub const SAP_VALUE_BIAS: Self = Self(0x000F);
    pub const ODOM_WEIGHT: Self = Self(0x0010);
    pub const ODOM_BIAS: Self = Self(0x0011);
    pub const ACTION_EMBEDDING: Self = Self(0x0012);
    pub const GOAL_WEIGHT: Self = Self(0x0013);
    pub const GOAL_BIAS: Self = Self(0x0014);
    pub const POLICY_WEIGHT: Self = Self(0x0020);
    pub const POLICY_BIAS: Self = Self(0x0021);
    pub const AUX_WEIGHT: Self = Self(0x0022);
    pub const AUX_BIAS: Self = Self(0x0023);
    pub const VALUE_HEAD_WEIGHT: Self = Self(0x0024);
    pub const VALUE_HEAD_BIAS: Self = Self(0x0025);
    pub const ACTIONS: Self = Self(0x0026);

    pub const fn gru_w_ih(layer: usize) -> Self {
        Self(0x0100 + 4 * layer as u16)
    }
    pub const fn gru_w_hh(layer: usize) -> Self {
        Self(0x0101 + 4 * layer as u16)
    }
    pub const fn gru_b_ih(layer: usize) -> Self {
        Self(0x0102 + 4 * layer as u16)
    }
    pub const fn gru_b_hh(layer: usize) -> Self {
        Self(0x0103 + 4 * layer as u16)
    }

    /// The GRU layer of a GRU tensor.
    pub const fn gru_layer(self) -> Option<usize> {
        if self.0 >= 0x0100 && self.0 < 0x0100 + 4 * MAX_LAYERS as u16 {
            Some(((self.0 - 0x0100) / 4) as usize)
        } else {
            None
        }
    }

    /// The tensor's name in `weights/README.md` (GRU names without their layer).
    pub const fn name(self) -> &'static str {
        if self.gru_layer().is_some() {
            return match self.0 % 4 {
                0 => "gru.w_ih",
                1 => "gru.w_hh",
                2 => "gru.b_ih",
                _ => "gru.b_hh",
            };
        }
        match self.0 {
            0x0001 => "proj.score_vectors",
            0x0002 => "proj.value_weight",
            0x0004 => "proj.out_weight",
            0x0005 => "proj.out_bias",
            0x0006 => "proj.reduce_weight",
            0x0007 => "proj.reduce_bias",
            0x000A => "sap.query_weight",
            0x000B => "sap.query_bias",
            0x000C => "sap.key_weight",
            0x000D => "sap.key_bias",
            0x000E => "sap.value_weight",
            0x000F => "sap.value_bias",
            0x0010 => "odom.weight",
            0x0011 => "odom.bias",
            0x0012 => "action.embedding",
            0x0013 => "goal.weight",
            0x0014 => "goal.bias",
            0x0020 => "policy.weight",
            0x0021 => "policy.bias",
            0x0022 => "aux.weight",
            0x0023 => "aux.bias",
            0x0024 => "value.weight",
            0x0025 => "value.bias",
            0x0026 => "actions",
            _ => "unknown",
        }
    }
}

impl fmt::Display for TensorId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.gru_layer() {
            Some(layer) => write!(f, "`{}` of layer {layer} ({:#06x})", self.name(), self.0),
            None => write!(f, "`{}` ({:#06x})", self.name(), self.0),
        }
    }
}

/// What the config says one tensor must be.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorSpec {
    pub id: TensorId,
    pub dtype: Dtype,
    pub rows: usize,
    pub cols: usize,
}

impl TensorSpec {
    pub const fn bytes(&self) -> usize {
        self.rows * self.cols * self.dtype.size()
    }
}

/// The tensors a config implies, in blob order, without allocating.
#[derive(Clone, Copy, Debug)]
pub struct TensorList {
    items: [TensorSpec; MAX_TENSORS],
    len: usize,
}

impl TensorList {
    pub fn as_slice(&self) -> &[TensorSpec] {
        &self.items[..self.len]
    }

    pub fn position(&self, id: TensorId) -> Option<usize> {
        self.as_slice().iter().position(|s| s.id == id)
    }

    fn push(&mut self, id: TensorId, dtype: Dtype, rows: usize, cols: usize) {
        // MAX_TENSORS bounds every config (at most 8 projector + 11 fixed + 4 per layer).
        if let Some(slot) = self.items.get_mut(self.len) {
            *slot = TensorSpec {
                id,
                dtype,
                rows,
                cols,
            };
            self.len += 1;
        }
    }
}

/// Every tensor the config implies, with dtype and shape. Matrices are f16; biases, the folded
/// score vectors and the action table are f32 (small, and the score vectors feed an exp).
pub fn expected_tensors(c: &Config) -> TensorList {
    use Dtype::{F16, F32};
    let blank = TensorSpec {
        id: TensorId(0),
        dtype: F32,
        rows: 0,
        cols: 0,
    };
    let mut t = TensorList {
        items: [blank; MAX_TENSORS],
        len: 0,
    };
    let e = c.embed_dim;
    match c.projector {
        Projector::CrossAttention { queries, heads } => {
            t.push(TensorId::SCORE_VECTORS, F32, queries * heads, e);
            t.push(TensorId::VALUE_WEIGHT, F16, e, e);
        }
        Projector::PureAttention { queries, .. } => {
            t.push(TensorId::SCORE_VECTORS, F32, queries, e)
        }
        Projector::LinearPatchwise { dim: d } | Projector::Pca { components: d } => {
            t.push(TensorId::REDUCE_WEIGHT, F16, d, e);
            t.push(TensorId::REDUCE_BIAS, F32, 1, d);
        }
        Projector::SelfAttention { qk_dim, value_dim } => {
            t.push(TensorId::SAP_QUERY_WEIGHT, F16, qk_dim, e);
            t.push(TensorId::SAP_QUERY_BIAS, F32, 1, qk_dim);
            t.push(TensorId::SAP_KEY_WEIGHT, F16, qk_dim, e);
            t.push(TensorId::SAP_KEY_BIAS, F32, 1, qk_dim);
            t.push(TensorId::SAP_VALUE_WEIGHT, F16, value_dim, e);
            t.push(TensorId::SAP_VALUE_BIAS, F32, 1, value_dim);
        }
    }
    t.push(TensorId::OUT_WEIGHT, F16, c.visual_dim, c.bottleneck());
    t.push(TensorId::OUT_BIAS, F32, 1, c.visual_dim);
    t.push(TensorId::ODOM_WEIGHT, F16, c.odom_dim, ODOM_INPUTS);
    t.push(TensorId::ODOM_BIAS, F32, 1, c.odom_dim);
    t.push(
        TensorId::ACTION_EMBEDDING,
        F16,
        c.num_actions + 1,
        c.action_embed_dim,
    );
    t.push(TensorId::GOAL_WEIGHT, F16, c.goal_dim, GOAL_INPUTS);
    t.push(TensorId::GOAL_BIAS, F32, 1, c.goal_dim);
    let h = c.hidden_size;
    for layer in 0..c.num_layers {
        let input = if layer == 0 { c.gru_input() } else { h };
        t.push(TensorId::gru_w_ih(layer), F16, 3 * h, input);
        t.push(TensorId::gru_w_hh(layer), F16, 3 * h, h);
        t.push(TensorId::gru_b_ih(layer), F32, 1, 3 * h);
        t.push(TensorId::gru_b_hh(layer), F32, 1, 3 * h);
    }
    t.push(TensorId::POLICY_WEIGHT, F16, c.num_actions, h);
    t.push(TensorId::POLICY_BIAS, F32, 1, c.num_actions);
    t.push(TensorId::AUX_WEIGHT, F16, AUX_OUTPUTS, h);
    t.push(TensorId::AUX_BIAS, F32, 1, AUX_OUTPUTS);
    if c.has_value_head {
        t.push(TensorId::VALUE_HEAD_WEIGHT, F16, 1, h);
        t.push(TensorId::VALUE_HEAD_BIAS, F32, 1, 1);
    }
    t.push(TensorId::ACTIONS, F32, c.num_actions, 2);
    t
}

/// Rounds up to the tensor alignment.
pub const fn align_up(x: usize) -> usize {
    x.div_ceil(TENSOR_ALIGN) * TENSOR_ALIGN
}

/// Header bytes (up to the end of the tensor table) for `count` tensors.
pub const fn header_size(count: usize) -> usize {
    TABLE_OFFSET + 4 + ENTRY_SIZE * count
}

/// Total blob size for a config, in the canonical layout the writer produces. Checked so that
/// a config too large for u32 offsets is an error, not a wrap.
pub fn blob_size(c: &Config) -> Option<usize> {
    let list = expected_tensors(c);
    let mut end = align_up(header_size(list.as_slice().len()));
    for spec in list.as_slice() {
        let bytes = spec
            .rows
            .checked_mul(spec.cols)?
            .checked_mul(spec.dtype.size())?;
        end = align_up(end.checked_add(bytes)?);
    }
    (end <= u32::MAX as usize).then_some(end)
}

/// Encodes the 64-byte config record.
pub fn encode_config(c: &Config) -> [u8; CONFIG_SIZE] {
    let mut out = [0u8; CONFIG_SIZE];
    let (readouts, heads, qk_dim, proj_flags) = match c.projector {
        Projector::CrossAttention { queries, heads } => (queries, heads, 0, 0),
        Projector::PureAttention { queries, score } => (
            queries,
            1,
            0,
            u8::from(score == crate::config::AttentionScore::Cosine),
        ),
        Projector::LinearPatchwise { dim } => (dim, 1, 0, 0),
        Projector::Pca { components } => (components, 1, 0, 0),
        Projector::SelfAttention { qk_dim, value_dim } => (value_dim, 1, qk_dim, 0),
    };
    out[0] = c.projector.code();
    out[1] = proj_flags;
    out[2] = c.activation.code();
    out[3] = u8::from(c.has_value_head);
    let fields = [
        c.tokens,
        c.embed_dim,
        readouts,
        heads,
        qk_dim,
        c.visual_dim,
        c.odom_dim,
        c.num_actions,
        c.action_embed_dim,
        c.goal_dim,
        c.hidden_size,
        c.num_layers,
    ];
    for (i, v) in fields.iter().enumerate() {
        let at = 4 + 4 * i;
        out[at..at + 4].copy_from_slice(&(*v as u32).to_le_bytes());
    }
    out[52..56].copy_from_slice(&c.reset_radius.to_le_bytes());
    out
}

/// Decodes and validates the 64-byte config record.
pub fn decode_config(b: &[u8; CONFIG_SIZE]) -> Result<Config, crate::error::BlobError> {
    use crate::config::{Activation, AttentionScore};
    use crate::error::{BlobError, ConfigError};
    let u32_at = |at: usize| u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]) as usize;
    let field = |i: usize| u32_at(4 + 4 * i);
    let (readouts, heads, qk_dim) = (field(2), field(3), field(4));
    let proj_flags = b[1];
    let allowed_flags = if b[0] == 2 { 1 } else { 0 };
    if proj_flags & !allowed_flags != 0 {
        return Err(ConfigError::UnknownFlags {
            field: "projector flags",
            value: proj_flags,
        }
        .into());
    }
    if b[3] & !1 != 0 {
        return Err(ConfigError::UnknownFlags {
            field: "flags",
            value: b[3],
        }
        .into());
    }
    let expect_one = |name: &'static str, v: usize| {
        if v == 1 {
            Ok(())
        } else {
            Err(BlobError::Config(ConfigError::OutOfRange {
                field: name,
                value: v,
                max: 1,
            }))
        }
    };
    let projector = match b[0] {
        1 => Projector::CrossAttention {
            queries: readouts,
            heads,
        },
        2 => {
            expect_one("heads", heads)?;
            let score = if proj_flags & 1 != 0 {
                AttentionScore::Cosine
            } else {
                AttentionScore::Dot
            };
            Projector::PureAttention {
                queries: readouts,
                score,
            }
        }
        3 => {
            expect_one("heads", heads)?;
            Projector::LinearPatchwise { dim: readouts }
        }
        4 => {
            expect_one("heads", heads)?;
            Projector::Pca {
                components: readouts,
            }
        }
        5 => {
            expect_one("heads", heads)?;
            Projector::SelfAttention {
                qk_dim,
                value_dim: readouts,
            }
        }
        other => return Err(ConfigError::UnknownProjector(other).into()),
    };
    if b[0] != 5 && qk_dim != 0 {
        return Err(ConfigError::OutOfRange {
            field: "qk_dim",
            value: qk_dim,
            max: 0,
        }
        .into());
    }
    let activation = Activation::from_code(b[2]).ok_or(ConfigError::UnknownActivation(b[2]))?;
    let config = Config {
        projector,
        tokens: field(0),
        embed_dim: field(1),
        visual_dim: field(5),
        odom_dim: field(6),
        num_actions: field(7),
        action_embed_dim: field(8),
        goal_dim: field(9),
        hidden_size: field(10),
        num_layers: field(11),
        activation,
        has_value_head: b[3] & 1 != 0,
        reset_radius: f32::from_le_bytes([b[52], b[53], b[54], b[55]]),
    };
    if let Some(offset) = (56..CONFIG_SIZE).find(|&i| b[i] != 0) {
        return Err(BlobError::NonZeroReserved {
            offset: CONFIG_OFFSET + offset,
        });
    }
    config.validate()?;
    if blob_size(&config).is_none() {
        return Err(ConfigError::TooLarge.into());
    }
    Ok(config)
}
