//! Portable int8-weight kernels: `y[r] = bias[r] + scale[r] * sum_c q[r, c] x[c]`, the
//! activations f32, the sum in f32 and the row scale applied once, after it.
//!
//! Written for the Cortex-M too: `chunks_exact` so the inner loop has no bounds checks, four
//! independent accumulators (the FPU's add latency, and the same association as the SIMD
//! lanes), each int8 widened exactly to f32 (`vcvt` from an integer register), no allocation.

/// `sum_c q[c] x[c]` in f32, four accumulators, the tail added last.
pub fn dot_i8(q: &[i8], x: &[f32]) -> f32 {
    let n = q.len().min(x.len());
    let (q, x) = (&q[..n], &x[..n]);
    let mut acc = [0f32; 4];
    let mut qc = q.chunks_exact(4);
    let mut xc = x.chunks_exact(4);
    for (a, b) in (&mut qc).zip(&mut xc) {
        for l in 0..4 {
            acc[l] += f32::from(a[l]) * b[l];
        }
    }
    let mut sum = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (a, b) in qc.remainder().iter().zip(xc.remainder()) {
        sum += f32::from(*a) * b;
    }
    sum
}

/// One row's output: the scaled sum plus the bias (a missing bias is 0; a missing scale, which
/// a validated blob never has, also 0).
#[inline]
pub fn finish(sum: f32, r: usize, scales: &[f32], bias: &[f32]) -> f32 {
    scales.get(r).copied().unwrap_or(0.0) * sum + bias.get(r).copied().unwrap_or(0.0)
}

/// `y[r] = bias[r] + scales[r] * q_r . x` for a `rows x cols` int8 matrix (an empty `bias`
/// means zero), as far as `y` reaches.
pub fn gemv_i8(
    q: &[i8],
    scales: &[f32],
    rows: usize,
    cols: usize,
    x: &[f32],
    bias: &[f32],
    y: &mut [f32],
) {
    let rows = rows.min(y.len());
    if cols == 0 {
        for (r, out) in y.iter_mut().enumerate().take(rows) {
            *out = finish(0.0, r, scales, bias);
        }
        return;
    }
    for (r, (row, out)) in q
        .chunks_exact(cols)
        .zip(y.iter_mut())
        .enumerate()
        .take(rows)
    {
        *out = finish(dot_i8(row, x), r, scales, bias);
    }
}

/// `y[v * ldy + r] = bias[r] + scales[r] * q_r . x_v` for the `n` vectors `x_v` (each `cols`
/// long, one after the other in `x`), as far as `y` reaches. Row-outer, so each row is read
/// from (slow) memory once for all the vectors.
#[allow(clippy::too_many_arguments)]
pub fn gemm_i8(
    q: &[i8],
    scales: &[f32],
    rows: usize,
    cols: usize,
    x: &[f32],
    n: usize,
    bias: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
    if cols == 0 {
        return;
    }
    for (r, row) in q.chunks_exact(cols).take(rows).enumerate() {
        for (v, xv) in x.chunks_exact(cols).take(n).enumerate() {
            if let Some(o) = y.get_mut(v * ldy + r) {
                *o = finish(dot_i8(row, xv), r, scales, bias);
            }
        }
    }
}
