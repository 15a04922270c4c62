//! The blob's byte layout (weights/README.md, section 5): field ranges, format constants, the
//! alignment rule, and the little-endian accessors the reader, the record and the writer
//! share.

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
/// The newest format version, the reader's upper bound. Version 3 added int8q (dtype 4: int8
/// weights with integer activations); version 2 let every weight matrix choose its dtype
/// (f16, f32, or int8 with per-row scales); version 1 fixed each tensor's dtype by its id and
/// had no int8. An older blob is a newer one with fewer dtypes in use, so the reader takes
/// all three, and the writer marks each blob with the oldest version that holds its dtypes
/// (`tensors::written_version`): a blob without int8q is byte for byte what it was before version 3.
pub const FORMAT_VERSION: u16 = 3;
/// The version a blob with no int8q tensor is written at.
pub const BASE_VERSION: u16 = 2;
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
