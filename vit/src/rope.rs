//! DINOv3's 2D rotary position embedding: patch centres normalised to [-1, 1] per axis
//! ("separate" normalisation), D/4 frequencies per axis, rotate-half pairing, patches only.

use candle_core::{DType, Device, Tensor};

use crate::error::{Context, Result};

/// `(cos, sin)`, each `(h * w, head_dim)` f32.
pub struct RopeTables {
    pub cos: Tensor,
    pub sin: Tensor,
}

/// Periods `base ** (4 i / head_dim)`, i < head_dim / 4, as dinov3 stores them.
pub fn periods(base: f64, head_dim: usize) -> Vec<f32> {
    let step = 4.0f32 / head_dim as f32;
    (0..head_dim / 4)
        .map(|i| (base as f32).powf(i as f32 * step))
        .collect()
}

pub fn tables(grid: (usize, usize), periods: &[f32], device: &Device) -> Result<RopeTables> {
    let (h, w) = grid;
    let q = periods.len();
    let d = 4 * q;
    let coord = |i: usize, n: usize| 2.0 * ((i as f32 + 0.5) / n as f32) - 1.0;
    let two_pi = 2.0 * std::f32::consts::PI;
    let mut cos = Vec::with_capacity(h * w * d);
    let mut sin = Vec::with_capacity(h * w * d);
    for y in 0..h {
        for x in 0..w {
            let (cy, cx) = (coord(y, h), coord(x, w));
            // [y-frequencies, x-frequencies], then the whole half repeated (`tile(2)`).
            let half: Vec<f32> = periods
                .iter()
                .map(|p| two_pi * cy / p)
                .chain(periods.iter().map(|p| two_pi * cx / p))
                .collect();
            for _ in 0..2 {
                cos.extend(half.iter().map(|a| a.cos()));
                sin.extend(half.iter().map(|a| a.sin()));
            }
        }
    }
    let cos = Tensor::from_vec(cos, (h * w, d), device).ctx("rope cos")?;
    let sin = Tensor::from_vec(sin, (h * w, d), device).ctx("rope sin")?;
    Ok(RopeTables { cos, sin })
}

/// Rotates `(B, H, T, D)` queries or keys; the first `num_prefix` tokens are left alone.
pub fn apply(x: &Tensor, tables: &RopeTables, num_prefix: usize) -> Result<Tensor> {
    let (_, _, t, d) = x.dims4().ctx("rope input")?;
    let dtype = x.dtype();
    let prefix = x.narrow(2, 0, num_prefix).ctx("rope prefix")?;
    let patches = x
        .narrow(2, num_prefix, t - num_prefix)
        .ctx("rope patches")?
        .to_dtype(DType::F32)
        .ctx("rope f32")?;
    let x1 = patches.narrow(3, 0, d / 2).ctx("rope x1")?;
    let x2 = patches.narrow(3, d / 2, d / 2).ctx("rope x2")?;
    let rotated = Tensor::cat(&[&x2.neg().ctx("rope -x2")?, &x1], 3).ctx("rotate_half")?;
    let out = (patches.broadcast_mul(&tables.cos).ctx("x cos")?
        + rotated.broadcast_mul(&tables.sin).ctx("rot sin")?)
    .ctx("rope sum")?
    .to_dtype(dtype)
    .ctx("rope dtype")?;
    Tensor::cat(&[&prefix, &out], 2).ctx("rope cat")
}
