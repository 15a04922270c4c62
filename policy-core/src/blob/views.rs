//! Typed, borrowed views of a validated blob's tensors (zero-copy), and [`Tensors`], the
//! located tensors they are cut from.

use half::f16;

use super::layout::MAX_TENSORS;
use super::tensor_id::TensorId;
use super::tensors::{Dtype, TensorList, TensorSpec};
use crate::error::BlobError;
use crate::kernels::{self, Matrix};

/// A row-major f16 matrix borrowed from the blob.
pub(crate) type MatF16<'a> = Matrix<'a, f16>;
/// A row-major f32 matrix borrowed from the blob.
pub(crate) type MatF32<'a> = Matrix<'a, f32>;
/// A row-major int8 matrix with one f32 scale per row, borrowed from the blob.
pub(crate) type MatI8<'a> = Matrix<'a, i8>;

/// A weight matrix at the dtype its blob chose. The match costs one branch per product, not
/// per element, so the f16 path keeps its speed.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Mat<'a> {
    F16(MatF16<'a>),
    F32(MatF32<'a>),
    I8(MatI8<'a>),
    /// int8q: the same matrix, its products over integer activations.
    I8Q(MatI8<'a>),
}

impl<'a> Mat<'a> {
    pub const EMPTY: Self = Mat::F16(Matrix::EMPTY);

    pub fn rows(&self) -> usize {
        match self {
            Mat::F16(m) => m.rows,
            Mat::F32(m) => m.rows,
            Mat::I8(m) | Mat::I8Q(m) => m.rows,
        }
    }

    pub fn cols(&self) -> usize {
        match self {
            Mat::F16(m) => m.cols,
            Mat::F32(m) => m.cols,
            Mat::I8(m) | Mat::I8Q(m) => m.cols,
        }
    }

    /// Rows `start..start + n` as a matrix of their own (in range: the caller's shapes come
    /// from the validated config).
    pub fn rows_slice(&self, start: usize, n: usize) -> Mat<'a> {
        match self {
            Mat::F16(m) => Mat::F16(m.rows_slice(start, n)),
            Mat::F32(m) => Mat::F32(m.rows_slice(start, n)),
            Mat::I8(m) => Mat::I8(m.rows_slice(start, n)),
            Mat::I8Q(m) => Mat::I8Q(m.rows_slice(start, n)),
        }
    }

    /// Row `r` widened to f32 into `out` (as far as both reach).
    pub fn row_into(&self, r: usize, out: &mut [f32]) {
        match self {
            Mat::F16(m) => out
                .iter_mut()
                .zip(m.row(r))
                .for_each(|(o, v)| *o = v.to_f32()),
            Mat::F32(m) => out.iter_mut().zip(m.row(r)).for_each(|(o, v)| *o = *v),
            Mat::I8(m) | Mat::I8Q(m) => {
                let s = m.scales[r];
                out.iter_mut()
                    .zip(m.row(r))
                    .for_each(|(o, &q)| *o = s * q as f32);
            }
        }
    }

    /// `y = W x + bias` (an empty `bias` means zero).
    #[inline]
    pub fn gemv(&self, x: &[f32], bias: &[f32], y: &mut [f32]) {
        match self {
            Mat::F16(m) => kernels::gemv(m, x, bias, y),
            Mat::F32(m) => kernels::gemv(m, x, bias, y),
            Mat::I8(m) => kernels::gemv(m, x, bias, y),
            Mat::I8Q(m) => kernels::gemv_q15(m, x, bias, y),
        }
    }

    /// `y[v * ldy + r] = bias[r] + W_r . x_v` for the `n` vectors laid one after the other in
    /// `x`.
    #[inline]
    pub fn gemm(&self, x: &[f32], n: usize, bias: &[f32], y: &mut [f32], ldy: usize) {
        match self {
            Mat::F16(m) => kernels::gemm(m, x, n, bias, y, ldy),
            Mat::F32(m) => kernels::gemm(m, x, n, bias, y, ldy),
            Mat::I8(m) => kernels::gemm(m, x, n, bias, y, ldy),
            Mat::I8Q(m) => kernels::gemm_q15(m, x, n, bias, y, ldy),
        }
    }
}

/// `y = W x + b`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Linear<'a> {
    pub weight: Mat<'a>,
    pub bias: &'a [f32],
}

#[derive(Clone, Copy, Debug)]
pub(crate) struct GruLayer<'a> {
    pub w_ih: Mat<'a>,
    pub w_hh: Mat<'a>,
    pub b_ih: &'a [f32],
    pub b_hh: &'a [f32],
}

impl GruLayer<'_> {
    pub const EMPTY: Self = GruLayer {
        w_ih: Mat::EMPTY,
        w_hh: Mat::EMPTY,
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

    /// The tensors at their stored dtypes.
    pub fn list(&self) -> TensorList {
        self.expected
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

    fn mat_f16(&self, id: TensorId) -> Result<MatF16<'a>, BlobError> {
        let (spec, bytes) = self.get(id, Dtype::F16)?;
        // Alignment was checked (4-aligned base, 64-aligned offsets), so the cast cannot fail;
        // the error path only guards against a bug, it is not reachable from input.
        let data: &[f16] =
            bytemuck::try_cast_slice(bytes).map_err(|_| BlobError::MisalignedBase)?;
        Ok(Matrix::new(data, spec.rows, spec.cols))
    }

    /// An int8 or int8q matrix (`dtype`: which one the caller read in the list).
    fn mat_i8(&self, id: TensorId, dtype: Dtype) -> Result<MatI8<'a>, BlobError> {
        let (spec, bytes) = self.get(id, dtype)?;
        let n = spec.rows * spec.cols;
        let at = Dtype::i8_scales_at(n);
        let (values, scales) = (bytes.get(..n), bytes.get(at..));
        let (Some(values), Some(scales)) = (values, scales) else {
            return Err(BlobError::WrongLength {
                tensor: id,
                expected: spec.bytes(),
                found: bytes.len(),
            });
        };
        Ok(Matrix::scaled(
            bytemuck::cast_slice(values),
            bytemuck::try_cast_slice(scales).map_err(|_| BlobError::MisalignedBase)?,
            spec.rows,
            spec.cols,
        ))
    }

    /// A weight matrix at whatever dtype the blob stores it.
    pub fn mat(&self, id: TensorId) -> Result<Mat<'a>, BlobError> {
        let slot = self
            .expected
            .position(id)
            .ok_or(BlobError::MissingTensor(id))?;
        Ok(match self.expected.as_slice()[slot].dtype {
            Dtype::F16 => Mat::F16(self.mat_f16(id)?),
            Dtype::F32 => Mat::F32(self.mat_f32(id)?),
            Dtype::I8 => Mat::I8(self.mat_i8(id, Dtype::I8)?),
            Dtype::I8Q => Mat::I8Q(self.mat_i8(id, Dtype::I8Q)?),
        })
    }

    pub fn mat_f32(&self, id: TensorId) -> Result<MatF32<'a>, BlobError> {
        let (spec, bytes) = self.get(id, Dtype::F32)?;
        let data: &[f32] =
            bytemuck::try_cast_slice(bytes).map_err(|_| BlobError::MisalignedBase)?;
        Ok(Matrix::new(data, spec.rows, spec.cols))
    }

    pub fn bias(&self, id: TensorId) -> Result<&'a [f32], BlobError> {
        Ok(self.mat_f32(id)?.data)
    }

    pub fn linear(&self, weight: TensorId, bias: TensorId) -> Result<Linear<'a>, BlobError> {
        Ok(Linear {
            weight: self.mat(weight)?,
            bias: self.bias(bias)?,
        })
    }
}
