//! Writes a blob (host side, `std` feature). The reader's own tensor list decides what must be
//! present, so a blob the writer accepts is one the reader accepts.

extern crate std;
use std::vec::Vec;

use half::f16;

use super::layout::field::{self, entry};
use super::layout::{
    align_up, entry_offset, header_size, put, CHECKSUM_START, FORMAT_VERSION, MAGIC,
};
use super::record::encode_config;
use super::tensor_id::TensorId;
use super::tensors::{blob_size_of, expected_tensors, written_version, Dtype};
use crate::checksum::crc32;
use crate::config::Config;
use crate::error::{BlobError, ConfigError};

/// One tensor's values, already folded, with its shape.
#[derive(Clone, Debug, PartialEq)]
pub enum TensorData {
    F16 {
        rows: usize,
        cols: usize,
        values: Vec<f16>,
    },
    F32 {
        rows: usize,
        cols: usize,
        values: Vec<f32>,
    },
    /// `w[r, c] = scales[r] * values[r * cols + c]`.
    I8 {
        rows: usize,
        cols: usize,
        values: Vec<i8>,
        scales: Vec<f32>,
    },
    /// The same values stored as int8q: products over integer activations.
    I8Q {
        rows: usize,
        cols: usize,
        values: Vec<i8>,
        scales: Vec<f32>,
    },
}

impl TensorData {
    fn dtype(&self) -> Dtype {
        match self {
            TensorData::F16 { .. } => Dtype::F16,
            TensorData::F32 { .. } => Dtype::F32,
            TensorData::I8 { .. } => Dtype::I8,
            TensorData::I8Q { .. } => Dtype::I8Q,
        }
    }

    fn shape(&self) -> (usize, usize) {
        match self {
            TensorData::F16 { rows, cols, .. }
            | TensorData::F32 { rows, cols, .. }
            | TensorData::I8 { rows, cols, .. }
            | TensorData::I8Q { rows, cols, .. } => (*rows, *cols),
        }
    }

    /// Whether the values (and, for int8, the scales) fill the shape.
    fn fills_shape(&self) -> bool {
        let (rows, cols) = self.shape();
        let n = rows * cols;
        match self {
            TensorData::F16 { values, .. } => values.len() == n,
            TensorData::F32 { values, .. } => values.len() == n,
            TensorData::I8 { values, scales, .. } | TensorData::I8Q { values, scales, .. } => {
                values.len() == n && scales.len() == rows
            }
        }
    }

    /// Bytes the values given take at the tensor's dtype (what a wrong-length error reports).
    fn given_bytes(&self) -> usize {
        match self {
            TensorData::F16 { values, .. } => 2 * values.len(),
            TensorData::F32 { values, .. } => 4 * values.len(),
            TensorData::I8 { values, scales, .. } | TensorData::I8Q { values, scales, .. } => {
                Dtype::i8_scales_at(values.len()) + 4 * scales.len()
            }
        }
    }
}

/// Serialises `tensors` for `config`. Every tensor the config implies must be given exactly
/// once with its shape, at a dtype its spec accepts (weight matrices: f16, f32 or int8 with
/// codes in -127..=127; the rest f32); the errors name the offending tensor.
pub fn write(config: &Config, tensors: &[(TensorId, TensorData)]) -> Result<Vec<u8>, BlobError> {
    config.validate()?;
    let mut stored = expected_tensors(config);
    let defaults = stored;
    let expected = defaults.as_slice();
    for (id, _) in tensors {
        if !expected.iter().any(|s| s.id == *id) {
            return Err(BlobError::UnknownTensor { id: id.0 });
        }
        if tensors.iter().filter(|(other, _)| other == id).count() > 1 {
            return Err(BlobError::DuplicateTensor(*id));
        }
    }
    let mut chosen = Vec::with_capacity(expected.len());
    for (slot, spec) in expected.iter().enumerate() {
        let data = tensors
            .iter()
            .find(|(id, _)| *id == spec.id)
            .map(|(_, d)| d)
            .ok_or(BlobError::MissingTensor(spec.id))?;
        if !spec.accepts(data.dtype(), FORMAT_VERSION) {
            return Err(BlobError::WrongDtype {
                tensor: spec.id,
                expected: spec.dtype as u8,
                found: data.dtype() as u8,
            });
        }
        if data.shape() != (spec.rows, spec.cols) {
            return Err(BlobError::WrongShape {
                tensor: spec.id,
                expected: (spec.rows, spec.cols),
                found: data.shape(),
            });
        }
        let spec = spec.with_dtype(data.dtype());
        if !data.fills_shape() {
            return Err(BlobError::WrongLength {
                tensor: spec.id,
                expected: spec.bytes(),
                found: data.given_bytes(),
            });
        }
        if let TensorData::I8 { values, .. } | TensorData::I8Q { values, .. } = data {
            if let Some(index) = values.iter().position(|&q| q == i8::MIN) {
                return Err(BlobError::Int8OutOfRange {
                    tensor: spec.id,
                    index,
                });
            }
        }
        stored.set_dtype(slot, spec.dtype);
        chosen.push((spec, data));
    }
    let total = blob_size_of(stored.as_slice()).ok_or(BlobError::Config(ConfigError::TooLarge))?;
    let mut out = std::vec![0u8; total];
    let header = header_size(expected.len());
    put(&mut out, field::MAGIC, &MAGIC);
    let version = written_version(chosen.iter().map(|(s, _)| s.dtype));
    put(&mut out, field::VERSION, &version.to_le_bytes());
    put(&mut out, field::HEADER_SIZE, &(header as u16).to_le_bytes());
    put(&mut out, field::TOTAL_SIZE, &(total as u32).to_le_bytes());
    put(&mut out, field::CONFIG, &encode_config(config));
    let count = expected.len() as u32;
    put(&mut out, field::TENSOR_COUNT, &count.to_le_bytes());
    let mut offset = align_up(header);
    for (i, (spec, data)) in chosen.iter().enumerate() {
        let at = entry_offset(i);
        let range = |r: core::ops::Range<usize>| at + r.start..at + r.end;
        put(&mut out, range(entry::ID), &spec.id.0.to_le_bytes());
        out[at + entry::DTYPE] = spec.dtype as u8;
        put(
            &mut out,
            range(entry::ROWS),
            &(spec.rows as u32).to_le_bytes(),
        );
        put(
            &mut out,
            range(entry::COLS),
            &(spec.cols as u32).to_le_bytes(),
        );
        put(
            &mut out,
            range(entry::OFFSET),
            &(offset as u32).to_le_bytes(),
        );
        let len = spec.bytes() as u32;
        put(&mut out, range(entry::LENGTH), &len.to_le_bytes());
        let dst = &mut out[offset..offset + spec.bytes()];
        match data {
            TensorData::F16 { values, .. } => {
                for (chunk, v) in dst.chunks_exact_mut(2).zip(values) {
                    chunk.copy_from_slice(&v.to_le_bytes());
                }
            }
            TensorData::F32 { values, .. } => {
                for (chunk, v) in dst.chunks_exact_mut(4).zip(values) {
                    chunk.copy_from_slice(&v.to_le_bytes());
                }
            }
            TensorData::I8 { values, scales, .. } | TensorData::I8Q { values, scales, .. } => {
                let (q, s) = dst.split_at_mut(Dtype::i8_scales_at(values.len()));
                for (b, v) in q.iter_mut().zip(values) {
                    *b = *v as u8;
                }
                for (chunk, v) in s.chunks_exact_mut(4).zip(scales) {
                    chunk.copy_from_slice(&v.to_le_bytes());
                }
            }
        }
        offset = align_up(offset + spec.bytes());
    }
    let crc = crc32(&out[CHECKSUM_START..]);
    put(&mut out, field::CHECKSUM, &crc.to_le_bytes());
    Ok(out)
}
