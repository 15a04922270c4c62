//! Portable kernels: plain Rust, four independent f32 accumulators per dot product (the same
//! association as the SIMD path's lanes, so results agree closely), any target.

use half::f16;

pub fn dot_f16(w: &[f16], x: &[f32]) -> f32 {
    let n = w.len().min(x.len());
    let (w, x) = (&w[..n], &x[..n]);
    let mut acc = [0f32; 4];
    let mut wc = w.chunks_exact(4);
    let mut xc = x.chunks_exact(4);
    for (a, b) in (&mut wc).zip(&mut xc) {
        for l in 0..4 {
            acc[l] += a[l].to_f32() * b[l];
        }
    }
    let mut sum = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (a, b) in wc.remainder().iter().zip(xc.remainder()) {
        sum += a.to_f32() * b;
    }
    sum
}

pub fn gemv(w: &[f16], rows: usize, cols: usize, x: &[f32], bias: &[f32], y: &mut [f32]) {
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
        *out = dot_f16(row, x) + bias.get(r).copied().unwrap_or(0.0);
    }
}

pub fn dot_f32(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0f32; 4];
    let mut ac = a.chunks_exact(4);
    let mut bc = b.chunks_exact(4);
    for (p, q) in (&mut ac).zip(&mut bc) {
        for l in 0..4 {
            acc[l] += p[l] * q[l];
        }
    }
    let mut sum = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (p, q) in ac.remainder().iter().zip(bc.remainder()) {
        sum += p * q;
    }
    sum
}

pub fn scale_add(y: &mut [f32], s: f32, a: f32, x: &[f32]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi = s * *yi + a * xi;
    }
}

pub fn f16_le_to_f32(src: &[u8], dst: &mut [f32]) {
    for (d, c) in dst.iter_mut().zip(src.chunks_exact(2)) {
        *d = f16::from_le_bytes([c[0], c[1]]).to_f32();
    }
}
