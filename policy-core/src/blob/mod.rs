//! The firmware blob: format constants, tensor identities and the tensor list a config implies.
//! The byte layout is specified in `weights/README.md`; the reader and the writer both derive
//! what they expect from [`expected_tensors`], so the two cannot disagree.

mod reader;
mod record;
mod table;
mod views;
#[cfg(feature = "std")]
mod writer;

pub use reader::Model;
pub use record::{decode_config, encode_config};
pub(crate) use views::{GruLayer, Linear, Mat, MatF32, Tensors};
#[cfg(feature = "std")]
pub use writer::{write, TensorData};

use core::fmt;

use crate::config::{Config, AUX_OUTPUTS, GOAL_INPUTS, MAX_CONV_LAYERS, MAX_LAYERS, ODOM_INPUTS};

/// Byte ranges of the header fields (weights/README.md, section 5), little-endian.
pub mod field {
    use core::ops::Range;

    pub const MAGIC: Range<usize> = 0..8;
    pub const VERSION: Range<usize> = 8..10;
    /// Bytes from 0 to the end of the tensor table.
    pub const HEADER_SIZE: Range<usize> = 10..12;
    pub const TOTAL_SIZE: Range<usize> = 12..16;
    /// CRC-32 of every byte after this field.
    pub const CHECKSUM: Range<usize> = 16..20;
    pub const CONFIG: Range<usize> = 20..84;
    pub const TENSOR_COUNT: Range<usize> = 84..88;
    /// The first tensor-table entry; entries follow each other, [`super::ENTRY_SIZE`] bytes
    /// each (their fields in [`entry`]).
    pub const TABLE: usize = 88;

    /// Byte ranges inside one tensor-table entry.
    pub mod entry {
        use core::ops::Range;

        pub const ID: Range<usize> = 0..2;
        pub const DTYPE: usize = 2;
        pub const RESERVED: usize = 3;
        pub const ROWS: Range<usize> = 4..8;
        pub const COLS: Range<usize> = 8..12;
        /// From the start of the blob.
        pub const OFFSET: Range<usize> = 12..16;
        pub const LENGTH: Range<usize> = 16..20;
    }

    /// Byte ranges inside the config record (from its start, [`CONFIG`]`.start`).
    pub mod record {
        use core::ops::Range;

        pub const PROJECTOR: usize = 0;
        pub const PROJECTOR_FLAGS: usize = 1;
        pub const ACTIVATION: usize = 2;
        pub const FLAGS: usize = 3;
        pub const TOKENS: Range<usize> = 4..8;
        pub const EMBED_DIM: Range<usize> = 8..12;
        pub const READOUTS: Range<usize> = 12..16;
        pub const HEADS: Range<usize> = 16..20;
        pub const QK_DIM: Range<usize> = 20..24;
        pub const VISUAL_DIM: Range<usize> = 24..28;
        pub const ODOM_DIM: Range<usize> = 28..32;
        pub const NUM_ACTIONS: Range<usize> = 32..36;
        pub const ACTION_EMBED_DIM: Range<usize> = 36..40;
        pub const GOAL_DIM: Range<usize> = 40..44;
        pub const HIDDEN_SIZE: Range<usize> = 44..48;
        pub const NUM_LAYERS: Range<usize> = 48..52;
        pub const RESET_RADIUS: Range<usize> = 52..56;
        pub const RESERVED: Range<usize> = 56..64;
    }
}

pub const MAGIC: [u8; 8] = *b"NAVPOLB\0";
/// Version 2 lets every weight matrix choose its dtype (f16, f32, or int8 with per-row
/// scales); version 1 fixed each tensor's dtype by its id and had no int8. A version-1 blob
/// is a version-2 blob with every tensor at its default dtype, so the reader takes both.
pub const FORMAT_VERSION: u16 = 2;
/// The oldest format version the reader still takes.
pub const OLDEST_READABLE_VERSION: u16 = 1;
/// Bytes covered by the checksum start here (everything after the checksum field).
pub const CHECKSUM_START: usize = field::CHECKSUM.end;
pub const CONFIG_OFFSET: usize = field::CONFIG.start;
pub const CONFIG_SIZE: usize = field::CONFIG.end - field::CONFIG.start;
pub const TABLE_OFFSET: usize = field::TENSOR_COUNT.start;
pub const ENTRY_SIZE: usize = field::entry::LENGTH.end;
/// Every tensor starts on a cache line, which also satisfies f16/f32 alignment.
pub const TENSOR_ALIGN: usize = 64;
/// The most tensors any config implies.
pub const MAX_TENSORS: usize = 48;

/// Element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Dtype {
    F16 = 1,
    F32 = 2,
    /// Symmetric int8 with one f32 scale per row: `w[r, c] = scale[r] * q[r, c]`. The
    /// `rows x cols` bytes come first, zero-padded to a multiple of 4, then `rows` f32 scales.
    I8 = 3,
}

impl Dtype {
    pub const fn from_u8(b: u8) -> Option<Self> {
        match b {
            1 => Some(Dtype::F16),
            2 => Some(Dtype::F32),
            3 => Some(Dtype::I8),
            _ => None,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            Dtype::F16 => "f16",
            Dtype::F32 => "f32",
            Dtype::I8 => "int8",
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
            Dtype::I8 => match (n.checked_add(3), rows.checked_mul(4)) {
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

    /// The lidar encoder's conv `layer`: weight (c_out, c_in k), bias (1, c_out).
    pub const fn lidar_conv_weight(layer: usize) -> Self {
        Self(0x0040 + 2 * layer as u16)
    }
    pub const fn lidar_conv_bias(layer: usize) -> Self {
        Self(0x0041 + 2 * layer as u16)
    }

    /// The conv layer of a lidar encoder tensor.
    pub const fn lidar_layer(self) -> Option<usize> {
        if self.0 >= 0x0040 && self.0 < 0x0040 + 2 * MAX_CONV_LAYERS as u16 {
            Some(((self.0 - 0x0040) / 2) as usize)
        } else {
            None
        }
    }

    /// The layer a per-layer tensor (GRU, lidar conv) belongs to.
    pub const fn layer(self) -> Option<usize> {
        match self.gru_layer() {
            Some(l) => Some(l),
            None => self.lidar_layer(),
        }
    }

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
        if self.lidar_layer().is_some() {
            return if self.0.is_multiple_of(2) {
                "lidar.conv_weight"
            } else {
                "lidar.conv_bias"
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
        match self.layer() {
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
    /// Bytes at the spec's dtype (the reader checked it fits a u32 before building one).
    pub const fn bytes(&self) -> usize {
        match self.dtype.bytes(self.rows, self.cols) {
            Some(n) => n,
            None => usize::MAX,
        }
    }

    /// Whether the tensor may be stored as `dtype` in a blob of format `version`. Weight
    /// matrices (default f16) choose f16, f32 or int8 from version 2; biases, the folded
    /// score vectors and the action table stay f32 (small, and exact where it matters).
    pub const fn accepts(&self, dtype: Dtype, version: u16) -> bool {
        match (self.dtype, dtype) {
            (Dtype::F16, Dtype::F16) | (Dtype::F32, Dtype::F32) => true,
            (Dtype::F16, Dtype::F32 | Dtype::I8) => version >= 2,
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

/// Rounds up to the tensor alignment.
pub const fn align_up(x: usize) -> usize {
    x.div_ceil(TENSOR_ALIGN) * TENSOR_ALIGN
}

/// Header bytes (up to the end of the tensor table) for `count` tensors.
pub const fn header_size(count: usize) -> usize {
    field::TABLE + ENTRY_SIZE * count
}

/// Where entry `i` of the tensor table starts.
pub const fn entry_offset(i: usize) -> usize {
    field::TABLE + ENTRY_SIZE * i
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

/// The little-endian u16 at `at` in `b`. Callers check the length first; a range past the end
/// reads as 0 rather than panicking.
pub(crate) fn read_u16(b: &[u8], at: core::ops::Range<usize>) -> u16 {
    b.get(at)
        .and_then(|s| s.try_into().ok())
        .map_or(0, u16::from_le_bytes)
}

/// The little-endian u32 at `at` in `b`, widened; as [`read_u16`].
pub(crate) fn read_u32(b: &[u8], at: core::ops::Range<usize>) -> usize {
    b.get(at)
        .and_then(|s| s.try_into().ok())
        .map_or(0, u32::from_le_bytes) as usize
}

/// Writes `v` little-endian at `at` in `out` (the writer sized `out`).
pub(crate) fn put(out: &mut [u8], at: core::ops::Range<usize>, v: &[u8]) {
    if let Some(dst) = out.get_mut(at) {
        dst.copy_from_slice(v);
    }
}

#[cfg(test)]
mod tests {
    use super::field::{self, entry, record};
    use super::*;

    /// The named ranges tile their structure with no gap or overlap, as weights/README.md
    /// lays it out.
    #[test]
    fn field_ranges_tile_the_header_the_entry_and_the_record() {
        let header = [
            field::MAGIC,
            field::VERSION,
            field::HEADER_SIZE,
            field::TOTAL_SIZE,
            field::CHECKSUM,
            field::CONFIG,
            field::TENSOR_COUNT,
        ];
        let entry = [
            entry::ID,
            entry::DTYPE..entry::DTYPE + 1,
            entry::RESERVED..entry::RESERVED + 1,
            entry::ROWS,
            entry::COLS,
            entry::OFFSET,
            entry::LENGTH,
        ];
        let record = [
            record::PROJECTOR..record::PROJECTOR + 1,
            record::PROJECTOR_FLAGS..record::PROJECTOR_FLAGS + 1,
            record::ACTIVATION..record::ACTIVATION + 1,
            record::FLAGS..record::FLAGS + 1,
            record::TOKENS,
            record::EMBED_DIM,
            record::READOUTS,
            record::HEADS,
            record::QK_DIM,
            record::VISUAL_DIM,
            record::ODOM_DIM,
            record::NUM_ACTIONS,
            record::ACTION_EMBED_DIM,
            record::GOAL_DIM,
            record::HIDDEN_SIZE,
            record::NUM_LAYERS,
            record::RESET_RADIUS,
            record::RESERVED,
        ];
        for (ranges, end) in [
            (&header[..], field::TABLE),
            (&entry[..], ENTRY_SIZE),
            (&record[..], CONFIG_SIZE),
        ] {
            let mut at = 0;
            for r in ranges {
                assert_eq!(r.start, at, "{r:?}");
                at = r.end;
            }
            assert_eq!(at, end);
        }
        assert_eq!((CONFIG_OFFSET, CONFIG_SIZE, TABLE_OFFSET), (20, 64, 84));
        assert_eq!((CHECKSUM_START, ENTRY_SIZE, header_size(2)), (20, 20, 128));
    }
}
