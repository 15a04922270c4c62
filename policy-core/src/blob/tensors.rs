//! What a config implies: each tensor's dtype and shape, in blob order ([`expected_tensors`]),
//! from which the reader and the writer both derive what they expect, so the two cannot
//! disagree; and the blob size those tensors take.

use core::fmt;

use super::layout::{align_up, header_size, BASE_VERSION, MAX_TENSORS};
use super::tensor_id::TensorId;
use crate::config::{Config, AUX_OUTPUTS, GOAL_INPUTS, ODOM_INPUTS};

/// Element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Dtype {
    F16 = 1,
    F32 = 2,
    /// Symmetric int8 with one f32 scale per row: `w[r, c] = scale[r] * q[r, c]`. The
    /// `rows x cols` bytes come first, zero-padded to a multiple of 4, then `rows` f32 scales.
    I8 = 3,
    /// The same bytes as [`Dtype::I8`], and a different product: `x` is quantised to 15-bit
    /// integers per vector (one scale, `kernels/int16_activations.rs`) and each row's sum
    /// is an exact integer, so every target (its SIMD kernel, or the portable integer twin)
    /// gives the same bits. [`Dtype::I8`] keeps f32 activations. From format version 3.
    I8Q = 4,
}

impl Dtype {
    pub const fn from_u8(b: u8) -> Option<Self> {
        match b {
            1 => Some(Dtype::F16),
            2 => Some(Dtype::F32),
            3 => Some(Dtype::I8),
            4 => Some(Dtype::I8Q),
            _ => None,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            Dtype::F16 => "f16",
            Dtype::F32 => "f32",
            Dtype::I8 => "int8",
            Dtype::I8Q => "int8q",
        }
    }

    /// Whether the tensor is stored as int8 values and row scales ([`Dtype::I8`] or
    /// [`Dtype::I8Q`]: they differ in the products, not in the bytes).
    pub const fn is_int8(self) -> bool {
        matches!(self, Dtype::I8 | Dtype::I8Q)
    }

    /// The oldest format version in which a weight matrix (default f16) may take this dtype.
    pub const fn since_version(self) -> u16 {
        match self {
            Dtype::F16 => 1,
            Dtype::F32 | Dtype::I8 => 2,
            Dtype::I8Q => 3,
        }
    }

    /// Bytes of a `rows x cols` tensor stored as `self`; `None` on overflow.
    pub const fn bytes(self, rows: usize, cols: usize) -> Option<usize> {
        let Some(n) = rows.checked_mul(cols) else {
            return None;
        };
        match self {
            Dtype::F16 => n.checked_mul(2),
            Dtype::F32 => n.checked_mul(4),
            Dtype::I8 | Dtype::I8Q => match (n.checked_add(3), rows.checked_mul(4)) {
                (Some(padded), Some(scales)) => (padded / 4 * 4).checked_add(scales),
                _ => None,
            },
        }
    }

    /// Where the scales of an int8 tensor of `elements` values start in its bytes.
    pub const fn i8_scales_at(elements: usize) -> usize {
        elements.div_ceil(4) * 4
    }
}

impl fmt::Display for Dtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The version the writer marks a blob holding these dtypes with: the oldest that holds them,
/// but never below [`BASE_VERSION`].
pub fn written_version(dtypes: impl IntoIterator<Item = Dtype>) -> u16 {
    dtypes
        .into_iter()
        .map(|d| d.since_version())
        .fold(BASE_VERSION, u16::max)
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
    /// Bytes at the spec's dtype (the reader checked it fits a u32 before building one).
    pub const fn bytes(&self) -> usize {
        match self.dtype.bytes(self.rows, self.cols) {
            Some(n) => n,
            None => usize::MAX,
        }
    }

    /// Whether the tensor may be stored as `dtype` in a blob of format `version`. Weight
    /// matrices (default f16) choose f16, f32 or int8 from version 2, int8 with integer
    /// activations (int8q) from version 3; biases, the folded score vectors and the action
    /// table stay f32 (small, and exact where it matters).
    pub const fn accepts(&self, dtype: Dtype, version: u16) -> bool {
        match (self.dtype, dtype) {
            (Dtype::F16, Dtype::F16) | (Dtype::F32, Dtype::F32) => true,
            (Dtype::F16, d) => version >= d.since_version(),
            _ => false,
        }
    }

    /// The same tensor stored as `dtype`.
    pub const fn with_dtype(self, dtype: Dtype) -> Self {
        TensorSpec { dtype, ..self }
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

    /// Changes the dtype of the tensor at `slot` (the reader records what the table says).
    pub(crate) fn set_dtype(&mut self, slot: usize, dtype: Dtype) {
        if let Some(spec) = self.items[..self.len].get_mut(slot) {
            spec.dtype = dtype;
        }
    }

    pub(crate) fn push(&mut self, id: TensorId, dtype: Dtype, rows: usize, cols: usize) {
        // MAX_TENSORS bounds every config (at most 10 projector + 11 fixed + 4 per layer).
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
    c.projector.push_tensors(c, &mut t);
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

/// Total blob size for a config, in the canonical layout the writer produces, every tensor at
/// its default dtype. Checked so that a config too large for u32 offsets is an error, not a
/// wrap.
pub fn blob_size(c: &Config) -> Option<usize> {
    blob_size_of(expected_tensors(c).as_slice())
}

/// Total blob size for these tensors at their dtypes, in the writer's layout.
pub fn blob_size_of(specs: &[TensorSpec]) -> Option<usize> {
    let mut end = align_up(header_size(specs.len()));
    for spec in specs {
        let bytes = spec.dtype.bytes(spec.rows, spec.cols)?;
        end = align_up(end.checked_add(bytes)?);
    }
    (end <= u32::MAX as usize).then_some(end)
}
