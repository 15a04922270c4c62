//! Products with f32 weights: the tensors a precision plan keeps wide (SAP's query and key
//! projections, whose scores feed an exp). They are small, so one dispatching dot product per
//! row is enough.

use super::dot_f32;

/// `y[r] = bias[r] + w_r . x` for a `rows x cols` f32 matrix (an empty `bias` means zero).
pub fn gemv_f32(w: &[f32], rows: usize, cols: usize, x: &[f32], bias: &[f32], y: &mut [f32]) {
    let rows = rows.min(y.len());
    if cols == 0 {
        for (r, out) in y.iter_mut().enumerate().take(rows) {
            *out = bias.get(r).copied().unwrap_or(0.0);
        }
        return;
    }
    for (r, (row, out)) in w
        .chunks_exact(cols)
        .zip(y.iter_mut())
        .enumerate()
        .take(rows)
    {
        *out = dot_f32(row, x) + bias.get(r).copied().unwrap_or(0.0);
    }
}

/// `y[v * ldy + r] = bias[r] + w_r . x_v` for the `n` vectors laid one after the other in `x`.
#[allow(clippy::too_many_arguments)]
pub fn gemm_f32(
    w: &[f32],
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
    for (v, xv) in x.chunks_exact(cols).take(n).enumerate() {
        for (r, row) in w.chunks_exact(cols).take(rows).enumerate() {
            if let Some(o) = y.get_mut(v * ldy + r) {
                *o = dot_f32(row, xv) + bias.get(r).copied().unwrap_or(0.0);
            }
        }
    }
}
