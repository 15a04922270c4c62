//! The first two stages of reading a blob: the fixed header (magic, version, size, checksum,
//! config record) and the tensor table, which locates every tensor the config implies and
//! checks it against its spec and against the canonical layout. Nothing is read out of
//! bounds and nothing panics, whatever the bytes.
//!
//! **One canonical byte string per model.** A model is identified by a hash of its blob's
//! bytes, so the reader takes exactly the layout the writer produces and nothing else: table
//! entries in the config's tensor order, each tensor at the previous one's end (the table's,
//! for the first) rounded up to 64, every padding byte zero (also inside an int8 tensor,
//! between its values and its scales), and the blob ending at the last tensor's end rounded
//! up to 64. Version-1 blobs are held to the same rules: their writer produced this layout.

use super::layout::field::{self, entry};
use super::layout::{
    align_up, entry_offset, header_size, read_u16, read_u32, CHECKSUM_START, CONFIG_SIZE,
    FORMAT_VERSION, MAGIC, MAX_TENSORS, OLDEST_READABLE_VERSION, TENSOR_ALIGN,
};
use super::record::decode_config;
use super::tensor_id::TensorId;
use super::tensors::{expected_tensors, Dtype, TensorSpec};
use super::views::Tensors;
use crate::checksum::crc32;
use crate::config::Config;
use crate::error::BlobError;

/// What the fixed header says, once it checked out.
pub(crate) struct Header {
    pub config: Config,
    pub checksum: u32,
    pub version: u16,
}

impl Header {
    /// Magic, version, declared size, checksum, base alignment and the config record.
    pub fn parse(bytes: &[u8]) -> Result<Self, BlobError> {
        if cfg!(target_endian = "big") {
            return Err(BlobError::BigEndianTarget);
        }
        let min = header_size(0);
        if bytes.len() < min {
            return Err(BlobError::TooShort {
                needed: min,
                got: bytes.len(),
            });
        }
        if bytes[field::MAGIC] != MAGIC {
            return Err(BlobError::BadMagic);
        }
        let version = read_u16(bytes, field::VERSION);
        if !(OLDEST_READABLE_VERSION..=FORMAT_VERSION).contains(&version) {
            return Err(BlobError::UnsupportedVersion(version));
        }
        let declared = read_u32(bytes, field::TOTAL_SIZE);
        if declared != bytes.len() {
            return Err(BlobError::SizeMismatch {
                declared,
                actual: bytes.len(),
            });
        }
        let stored = read_u32(bytes, field::CHECKSUM) as u32;
        let computed = crc32(&bytes[CHECKSUM_START..]);
        if stored != computed {
            return Err(BlobError::ChecksumMismatch { stored, computed });
        }
        if !(bytes.as_ptr() as usize).is_multiple_of(4) {
            return Err(BlobError::MisalignedBase);
        }
        let mut record = [0u8; CONFIG_SIZE];
        record.copy_from_slice(&bytes[field::CONFIG]);
        Ok(Header {
            config: decode_config(&record)?,
            checksum: stored,
            version,
        })
    }
}

/// One table entry, as stored.
struct Entry {
    id: TensorId,
    dtype: u8,
    rows: usize,
    cols: usize,
    offset: usize,
    len: usize,
}

impl Entry {
    /// Entry `i`; the caller checked the table lies inside `bytes`.
    fn read(bytes: &[u8], i: usize) -> Result<Self, BlobError> {
        let at = entry_offset(i);
        let range = |r: core::ops::Range<usize>| at + r.start..at + r.end;
        if bytes.get(at + entry::RESERVED) != Some(&0) {
            return Err(BlobError::NonZeroReserved {
                offset: at + entry::RESERVED,
            });
        }
        Ok(Entry {
            id: TensorId(read_u16(bytes, range(entry::ID))),
            dtype: bytes.get(at + entry::DTYPE).copied().unwrap_or(0),
            rows: read_u32(bytes, range(entry::ROWS)),
            cols: read_u32(bytes, range(entry::COLS)),
            offset: read_u32(bytes, range(entry::OFFSET)),
            len: read_u32(bytes, range(entry::LENGTH)),
        })
    }

    /// Checks the entry against its spec (at the default dtype) and returns the spec at the
    /// stored dtype and the tensor's bytes; `prev_end` is where the previous tensor (or the
    /// header) ended.
    fn check<'a>(
        &self,
        spec: &TensorSpec,
        version: u16,
        bytes: &'a [u8],
        prev_end: usize,
    ) -> Result<(TensorSpec, &'a [u8]), BlobError> {
        let id = self.id;
        let spec = match Dtype::from_u8(self.dtype) {
            Some(d) if spec.accepts(d, version) => spec.with_dtype(d),
            _ => {
                return Err(BlobError::WrongDtype {
                    tensor: id,
                    expected: spec.dtype as u8,
                    found: self.dtype,
                })
            }
        };
        if (self.rows, self.cols) != (spec.rows, spec.cols) {
            return Err(BlobError::WrongShape {
                tensor: id,
                expected: (spec.rows, spec.cols),
                found: (self.rows, self.cols),
            });
        }
        if self.len != spec.bytes() {
            return Err(BlobError::WrongLength {
                tensor: id,
                expected: spec.bytes(),
                found: self.len,
            });
        }
        if !self.offset.is_multiple_of(TENSOR_ALIGN) {
            return Err(BlobError::MisalignedTensor {
                tensor: id,
                offset: self.offset,
            });
        }
        if self.offset < prev_end {
            return Err(BlobError::Overlap { tensor: id });
        }
        let tensor = match self.offset.checked_add(self.len) {
            Some(end) if end <= bytes.len() => &bytes[self.offset..end],
            _ => {
                return Err(BlobError::OutOfBounds {
                    tensor: id,
                    end: self.offset.saturating_add(self.len),
                    size: bytes.len(),
                })
            }
        };
        // Aligned and not before `prev_end`, so at or past the canonical offset.
        let expected = align_up(prev_end);
        if self.offset != expected {
            return Err(BlobError::Gap {
                tensor: id,
                offset: self.offset,
                expected,
            });
        }
        if spec.dtype.is_int8() {
            let values = spec.rows * spec.cols;
            let padding = values..Dtype::i8_scales_at(values);
            if let Some(at) = first_non_zero(tensor, padding) {
                return Err(BlobError::NonZeroScalePadding {
                    tensor: id,
                    offset: self.offset + at,
                });
            }
        }
        Ok((spec, tensor))
    }
}

/// The first index in `range` whose byte is not zero (a range past the end reads as zero).
fn first_non_zero(bytes: &[u8], range: core::ops::Range<usize>) -> Option<usize> {
    let start = range.start;
    bytes
        .get(range)
        .and_then(|s| s.iter().position(|&b| b != 0))
        .map(|i| start + i)
}

/// Reads the tensor table: every tensor `config` implies exactly once, each checked against
/// its spec and for its values (finite; int8 codes in -127..=127).
pub(crate) fn locate<'a>(bytes: &'a [u8], head: &Header) -> Result<Tensors<'a>, BlobError> {
    let mut expected = expected_tensors(&head.config);
    let defaults = expected;
    let specs = defaults.as_slice();
    let count = read_u32(bytes, field::TENSOR_COUNT);
    if count > MAX_TENSORS {
        return Err(BlobError::BadHeaderSize {
            declared: count,
            expected: specs.len(),
        });
    }
    let header = header_size(count);
    let declared_header = read_u16(bytes, field::HEADER_SIZE) as usize;
    if declared_header != header {
        return Err(BlobError::BadHeaderSize {
            declared: declared_header,
            expected: header,
        });
    }
    if bytes.len() < header {
        return Err(BlobError::TooShort {
            needed: header,
            got: bytes.len(),
        });
    }
    let mut found: [&'a [u8]; MAX_TENSORS] = [&[]; MAX_TENSORS];
    let mut seen = 0u64;
    let mut prev_end = header;
    let mut prev: Option<(usize, TensorId)> = None;
    for i in 0..count {
        let e = Entry::read(bytes, i)?;
        let Some(slot) = expected.position(e.id) else {
            return Err(BlobError::UnknownTensor { id: e.id.0 });
        };
        if seen & (1 << slot) != 0 {
            return Err(BlobError::DuplicateTensor(e.id));
        }
        seen |= 1 << slot;
        // Slots only increase; with every tensor present (checked below) that is the
        // config's order exactly.
        if let Some((_, after)) = prev.filter(|&(s, _)| s > slot) {
            return Err(BlobError::OutOfOrder {
                tensor: e.id,
                entry: i,
                after,
            });
        }
        let padding_after = prev.map(|(_, id)| id);
        prev = Some((slot, e.id));
        let (stored, tensor) = e.check(&specs[slot], head.version, bytes, prev_end)?;
        if let Some(offset) = first_non_zero(bytes, prev_end..e.offset) {
            return Err(BlobError::NonZeroPadding {
                offset,
                after: padding_after,
            });
        }
        expected.set_dtype(slot, stored.dtype);
        prev_end = e.offset + e.len;
        found[slot] = tensor;
    }
    if let Some(missing) = specs.iter().enumerate().find(|(i, _)| seen & (1 << i) == 0) {
        return Err(BlobError::MissingTensor(missing.1.id));
    }
    let end = align_up(prev_end);
    if let Some(offset) = first_non_zero(bytes, prev_end..end.min(bytes.len())) {
        return Err(BlobError::NonZeroPadding {
            offset,
            after: prev.map(|(_, id)| id),
        });
    }
    if bytes.len() != end {
        return Err(BlobError::NonCanonicalSize {
            size: bytes.len(),
            expected: end,
        });
    }
    for (spec, bytes) in expected.as_slice().iter().zip(&found) {
        check_values(spec, bytes)?;
    }
    Ok(Tensors::new(expected, found))
}

fn check_values(spec: &TensorSpec, bytes: &[u8]) -> Result<(), BlobError> {
    let bad = match spec.dtype {
        // An f16 is Inf or NaN when all five exponent bits are set.
        Dtype::F16 => bytes.chunks_exact(2).position(|c| c[1] & 0x7C == 0x7C),
        Dtype::F32 => bytes
            .chunks_exact(4)
            .position(|c| !f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite()),
        // Int8 values are always finite but must be codes (-127..=127); each row's scale must
        // be finite.
        Dtype::I8 | Dtype::I8Q => {
            let values = (spec.rows * spec.cols).min(bytes.len());
            if let Some(index) = bytes[..values].iter().position(|&b| b == i8::MIN as u8) {
                return Err(BlobError::Int8OutOfRange {
                    tensor: spec.id,
                    index,
                });
            }
            let at = Dtype::i8_scales_at(spec.rows * spec.cols).min(bytes.len());
            let bad_row = bytes[at..]
                .chunks_exact(4)
                .position(|c| !f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite());
            if let Some(row) = bad_row {
                return Err(BlobError::NonFiniteScale {
                    tensor: spec.id,
                    row,
                });
            }
            None
        }
    };
    match bad {
        Some(index) => Err(BlobError::NonFinite {
            tensor: spec.id,
            index,
        }),
        None => Ok(()),
    }
}
