//! The weight matrices the kernels multiply, generic over the weight type: f16, f32, or int8
//! with one f32 scale per row. What differs between the types outside the SIMD inner loops
//! is here, once: the portable dot product, and how a row's sum becomes its output.

use half::f16;

use super::portable;

/// A row-major `rows x cols` matrix of `W` borrowed from the blob, with one f32 scale per
/// row for int8 (empty for f16 and f32).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Matrix<'a, W> {
    pub data: &'a [W],
    pub scales: &'a [f32],
    pub rows: usize,
    pub cols: usize,
}

impl<'a, W> Matrix<'a, W> {
    pub const EMPTY: Self = Matrix::new(&[], 0, 0);

    /// An unscaled matrix (f16, f32).
    pub const fn new(data: &'a [W], rows: usize, cols: usize) -> Self {
        Matrix {
            data,
            scales: &[],
            rows,
            cols,
        }
    }

    /// A matrix with per-row scales (int8).
    pub const fn scaled(data: &'a [W], scales: &'a [f32], rows: usize, cols: usize) -> Self {
        Matrix {
            data,
            scales,
            rows,
            cols,
        }
    }

    /// Row `r` (in range: the callers' shapes come from the validated config).
    pub fn row(&self, r: usize) -> &'a [W] {
        &self.data[r * self.cols..(r + 1) * self.cols]
    }

    /// Rows `start..start + n` as a matrix of their own, their scales with them.
    pub fn rows_slice(&self, start: usize, n: usize) -> Self {
        Matrix {
            data: &self.data[start * self.cols..(start + n) * self.cols],
            scales: self.scales.get(start..start + n).unwrap_or(&[]),
            rows: n,
            cols: self.cols,
        }
    }

    /// Whether `data` holds every row (`rows * cols` values, no overflow): what the SIMD
    /// kernels' pointer arithmetic relies on.
    pub(super) fn holds_rows(&self) -> bool {
        self.rows
            .checked_mul(self.cols)
            .is_some_and(|n| n <= self.data.len())
    }
}

/// A weight type the kernels multiply.
pub(crate) trait Weight: Copy + 'static {
    /// `sum_c w[c] x[c]` in f32 over the common length, the portable way: four independent
    /// accumulators (the SIMD lanes' association), then the tail.
    fn dot(w: &[Self], x: &[f32]) -> f32;

    /// Row `r`'s output from its sum: `sum + bias[r]`, and for int8 `scale[r] * sum +
    /// bias[r]` (a missing bias is 0; a missing scale, which a validated blob never has, 0).
    fn finish(m: &Matrix<'_, Self>, r: usize, sum: f32, bias: &[f32]) -> f32;

    /// The sum an empty row (`cols == 0`) is finished from: the one whose output is what
    /// these products have always given (the bias itself for f16 and f32, whatever its sign).
    const EMPTY_SUM: f32;
}

fn bias_of(bias: &[f32], r: usize) -> f32 {
    bias.get(r).copied().unwrap_or(0.0)
}

impl Weight for f16 {
    fn dot(w: &[f16], x: &[f32]) -> f32 {
        portable::dot_f16(w, x)
    }

    #[inline(always)]
    fn finish(_: &Matrix<'_, f16>, r: usize, sum: f32, bias: &[f32]) -> f32 {
        sum + bias_of(bias, r)
    }

    const EMPTY_SUM: f32 = -0.0;
}

impl Weight for f32 {
    fn dot(w: &[f32], x: &[f32]) -> f32 {
        portable::dot_f32(w, x)
    }

    #[inline(always)]
    fn finish(_: &Matrix<'_, f32>, r: usize, sum: f32, bias: &[f32]) -> f32 {
        sum + bias_of(bias, r)
    }

    const EMPTY_SUM: f32 = -0.0;
}

impl Weight for i8 {
    fn dot(q: &[i8], x: &[f32]) -> f32 {
        portable::dot_i8(q, x)
    }

    #[inline(always)]
    fn finish(m: &Matrix<'_, i8>, r: usize, sum: f32, bias: &[f32]) -> f32 {
        m.scales.get(r).copied().unwrap_or(0.0) * sum + bias_of(bias, r)
    }

    const EMPTY_SUM: f32 = 0.0;
}
