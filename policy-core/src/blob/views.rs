//! Typed, borrowed views of a validated blob's tensors (zero-copy), and [`Tensors`], the
//! located tensors they are cut from.

use half::f16;

use super::{Dtype, TensorId, TensorList, TensorSpec, MAX_TENSORS};
use crate::error::BlobError;

/// A row-major f16 matrix borrowed from the blob.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MatF16<'a> {
    pub data: &'a [f16],
    pub rows: usize,
    pub cols: usize,
}

impl<'a> MatF16<'a> {
    pub const EMPTY: Self = MatF16 {
        data: &[],
        rows: 0,
        cols: 0,
    };

    pub fn row(&self, r: usize) -> &'a [f16] {
        &self.data[r * self.cols..(r + 1) * self.cols]
    }

    /// Rows `start..start + n` as a matrix of their own.
    pub fn rows_slice(&self, start: usize, n: usize) -> MatF16<'a> {
        MatF16 {
            data: &self.data[start * self.cols..(start + n) * self.cols],
            rows: n,
            cols: self.cols,
        }
    }
}

/// A row-major f32 matrix borrowed from the blob.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MatF32<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
}

impl<'a> MatF32<'a> {
    pub fn row(&self, r: usize) -> &'a [f32] {
        &self.data[r * self.cols..(r + 1) * self.cols]
    }
}

/// `y = W x + b`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Linear<'a> {
    pub weight: MatF16<'a>,
    pub bias: &'a [f32],
}

#[derive(Clone, Copy, Debug)]
pub(crate) struct GruLayer<'a> {
    pub w_ih: MatF16<'a>,
    pub w_hh: MatF16<'a>,
    pub b_ih: &'a [f32],
    pub b_hh: &'a [f32],
}

impl GruLayer<'_> {
    pub const EMPTY: Self = GruLayer {
        w_ih: MatF16::EMPTY,
        w_hh: MatF16::EMPTY,
        b_ih: &[],
        b_hh: &[],
    };
}

/// Every tensor the config implies, each with its bytes, checked against its spec (dtype,
/// shape, length, alignment, bounds, finite values).
pub(crate) struct Tensors<'a> {
    expected: TensorList,
    bytes: [&'a [u8]; MAX_TENSORS],
}

impl<'a> Tensors<'a> {
    /// `bytes[i]` holds the tensor `expected.as_slice()[i]`, already checked.
    pub(super) fn new(expected: TensorList, bytes: [&'a [u8]; MAX_TENSORS]) -> Self {
        Tensors { expected, bytes }
    }

    fn get(&self, id: TensorId, dtype: Dtype) -> Result<(TensorSpec, &'a [u8]), BlobError> {
        let slot = self
            .expected
            .position(id)
            .ok_or(BlobError::MissingTensor(id))?;
        let spec = self.expected.as_slice()[slot];
        if spec.dtype != dtype {
            return Err(BlobError::WrongDtype {
                tensor: id,
                expected: dtype as u8,
                found: spec.dtype as u8,
            });
        }
        Ok((spec, self.bytes[slot]))
    }

    pub fn mat_f16(&self, id: TensorId) -> Result<MatF16<'a>, BlobError> {
        let (spec, bytes) = self.get(id, Dtype::F16)?;
        // Alignment was checked (4-aligned base, 64-aligned offsets), so the cast cannot fail;
        // the error path only guards against a bug, it is not reachable from input.
        let data: &[f16] =
            bytemuck::try_cast_slice(bytes).map_err(|_| BlobError::MisalignedBase)?;
        Ok(MatF16 {
            data,
            rows: spec.rows,
            cols: spec.cols,
        })
    }

    pub fn mat_f32(&self, id: TensorId) -> Result<MatF32<'a>, BlobError> {
        let (spec, bytes) = self.get(id, Dtype::F32)?;
        let data: &[f32] =
            bytemuck::try_cast_slice(bytes).map_err(|_| BlobError::MisalignedBase)?;
        Ok(MatF32 {
            data,
            rows: spec.rows,
            cols: spec.cols,
        })
    }

    pub fn bias(&self, id: TensorId) -> Result<&'a [f32], BlobError> {
        Ok(self.mat_f32(id)?.data)
    }

    pub fn linear(&self, weight: TensorId, bias: TensorId) -> Result<Linear<'a>, BlobError> {
        Ok(Linear {
            weight: self.mat_f16(weight)?,
            bias: self.bias(bias)?,
        })
    }
}
