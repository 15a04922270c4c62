//! Writes a blob (host side, `std` feature). The reader's own tensor list decides what must be
//! present, so a blob the writer accepts is one the reader accepts.

extern crate std;
use std::vec::Vec;

use half::f16;

use super::{
    align_up, encode_config, expected_tensors, header_size, Dtype, TensorId, CHECKSUM_START,
    CONFIG_OFFSET, CONFIG_SIZE, ENTRY_SIZE, FORMAT_VERSION, MAGIC, TABLE_OFFSET,
};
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
}

impl TensorData {
    fn dtype(&self) -> Dtype {
        match self {
            TensorData::F16 { .. } => Dtype::F16,
            TensorData::F32 { .. } => Dtype::F32,
        }
    }

    fn shape(&self) -> (usize, usize) {
        match self {
            TensorData::F16 { rows, cols, .. } | TensorData::F32 { rows, cols, .. } => {
                (*rows, *cols)
            }
        }
    }

    fn len(&self) -> usize {
        match self {
            TensorData::F16 { values, .. } => values.len(),
            TensorData::F32 { values, .. } => values.len(),
        }
    }
}

/// Serialises `tensors` for `config`. Every tensor the config implies must be given exactly
/// once with its dtype and shape; the errors name the offending tensor.
pub fn write(config: &Config, tensors: &[(TensorId, TensorData)]) -> Result<Vec<u8>, BlobError> {
    config.validate()?;
    let total = super::blob_size(config).ok_or(BlobError::Config(ConfigError::TooLarge))?;
    let expected = expected_tensors(config);
    let expected = expected.as_slice();
    for (id, _) in tensors {
        if !expected.iter().any(|s| s.id == *id) {
            return Err(BlobError::UnknownTensor { id: id.0 });
        }
        if tensors.iter().filter(|(other, _)| other == id).count() > 1 {
            return Err(BlobError::DuplicateTensor(*id));
        }
    }
    let mut out = std::vec![0u8; total];
    let header = header_size(expected.len());
    out[..8].copy_from_slice(&MAGIC);
    out[8..10].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    out[10..12].copy_from_slice(&(header as u16).to_le_bytes());
    out[12..16].copy_from_slice(&(total as u32).to_le_bytes());
    let record: [u8; CONFIG_SIZE] = encode_config(config);
    out[CONFIG_OFFSET..CONFIG_OFFSET + CONFIG_SIZE].copy_from_slice(&record);
    out[TABLE_OFFSET..TABLE_OFFSET + 4].copy_from_slice(&(expected.len() as u32).to_le_bytes());
    let mut offset = align_up(header);
    for (i, spec) in expected.iter().enumerate() {
        let data = tensors
            .iter()
            .find(|(id, _)| *id == spec.id)
            .map(|(_, d)| d)
            .ok_or(BlobError::MissingTensor(spec.id))?;
        if data.dtype() != spec.dtype {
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
        if data.len() != spec.rows * spec.cols {
            let size = spec.dtype.size();
            return Err(BlobError::WrongLength {
                tensor: spec.id,
                expected: spec.bytes(),
                found: data.len() * size,
            });
        }
        let at = TABLE_OFFSET + 4 + ENTRY_SIZE * i;
        out[at..at + 2].copy_from_slice(&spec.id.0.to_le_bytes());
        out[at + 2] = spec.dtype as u8;
        out[at + 4..at + 8].copy_from_slice(&(spec.rows as u32).to_le_bytes());
        out[at + 8..at + 12].copy_from_slice(&(spec.cols as u32).to_le_bytes());
        out[at + 12..at + 16].copy_from_slice(&(offset as u32).to_le_bytes());
        out[at + 16..at + 20].copy_from_slice(&(spec.bytes() as u32).to_le_bytes());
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
        }
        offset = align_up(offset + spec.bytes());
    }
    let crc = crc32(&out[CHECKSUM_START..]);
    out[16..20].copy_from_slice(&crc.to_le_bytes());
    Ok(out)
}
