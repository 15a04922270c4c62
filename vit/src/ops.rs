//! Fused CPU kernels for the elementwise steps that candle spreads over several passes or runs
//! through scalar libm calls: LayerNorm (two-pass statistics, PyTorch's numerics), erf GELU
//! and the attention softmax (vectorisable erf and exp).

use candle_core::backend::BackendStorage;
use candle_core::{
    CpuStorage, CustomOp3, InplaceOp1, InplaceOp2, InplaceOp3, Layout, Shape, Tensor,
};
use half::f16;

use crate::error::{Context, Result};

fn contiguous<'a, T>(data: &'a [T], layout: &Layout, what: &str) -> candle_core::Result<&'a [T]> {
    match layout.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("{what} must be contiguous"),
    }
}

/// Rows of the last dimension: `(x - mean) / sqrt(var + eps) * w + b`, mean and biased
/// variance in two passes with f64 accumulators; f32 or f16 input, f32 affine parameters.
struct LayerNormOp {
    eps: f64,
}

fn layer_norm_rows(src: &[f32], w: &[f32], b: &[f32], eps: f64) -> Vec<f32> {
    let n = w.len();
    let mut out = Vec::with_capacity(src.len());
    for row in src.chunks_exact(n) {
        // Two passes, eight f32 lanes each (PyTorch accumulates f32 too).
        let mean = lanes(row, 0.0, |a, b| a + b) / n as f32;
        let mut sq = [0f32; 8];
        let chunks = row.chunks_exact(8);
        let mut var = chunks
            .remainder()
            .iter()
            .map(|&v| (v - mean) * (v - mean))
            .sum::<f32>();
        for c in chunks {
            for i in 0..8 {
                sq[i] += (c[i] - mean) * (c[i] - mean);
            }
        }
        var = (var + sq.iter().sum::<f32>()) / n as f32;
        let rstd = (1.0 / (var as f64 + eps).sqrt()) as f32;
        out.extend(
            row.iter()
                .zip(w)
                .zip(b)
                .map(|((&x, &g), &bb)| (x - mean) * rstd * g + bb),
        );
    }
    out
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "vit-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (CpuStorage::F32(w), CpuStorage::F32(b)) = (s2, s3) else {
            candle_core::bail!("layer norm weight and bias must be f32");
        };
        let w = contiguous(w, l2, "layer norm weight")?;
        let b = contiguous(b, l3, "layer norm bias")?;
        let n = w.len();
        if b.len() != n || l1.dims().last() != Some(&n) {
            candle_core::bail!(
                "layer norm: input {:?}, weight {}, bias {}",
                l1.dims(),
                n,
                b.len()
            );
        }
        let shape = l1.shape().clone();
        match s1 {
            CpuStorage::F32(x) => {
                let x = contiguous(x, l1, "layer norm input")?;
                Ok((CpuStorage::F32(layer_norm_rows(x, w, b, self.eps)), shape))
            }
            CpuStorage::F16(x) => {
                let x: Vec<f32> = contiguous(x, l1, "layer norm input")?
                    .iter()
                    .map(|v| v.to_f32())
                    .collect();
                let out = layer_norm_rows(&x, w, b, self.eps);
                Ok((
                    CpuStorage::F16(out.into_iter().map(f16::from_f32).collect()),
                    shape,
                ))
            }
            other => candle_core::bail!("layer norm: unsupported dtype {:?}", other.dtype()),
        }
    }
}

pub fn layer_norm(x: &Tensor, w: &Tensor, b: &Tensor, eps: f64) -> Result<Tensor> {
    x.contiguous()
        .and_then(|x| x.apply_op3_no_bwd(w, b, &LayerNormOp { eps }))
        .ctx("layer norm")
}

/// erf for f32 as a clamped odd/even rational function (the form Eigen and XLA use), which
/// the compiler vectorises; max abs error about 1e-7 against libm (see the test).
#[inline(always)]
pub fn erf_f32(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = x2 * -2.726_142e-10 + 2.770_681_4e-8;
    p = x2 * p + -2.101_024e-6;
    p = x2 * p + -5.692_506_4e-5;
    p = x2 * p + -7.349_906_3e-4;
    p = x2 * p + -2.954_6e-3;
    p = x2 * p + -1.609_603_3e-2;
    let p = x * p;
    let mut q = x2 * -1.456_607_2e-5 + -2.133_740_6e-4;
    q = x2 * q + -1.682_827e-3;
    q = x2 * q + -7.373_329e-3;
    q = x2 * q + -1.426_474e-2;
    p / q
}

/// erf GELU in place on a fresh fc1 output.
struct GeluErfOp;

#[inline(always)]
fn gelu(v: f32) -> f32 {
    0.5 * v * (1.0 + erf_f32(v * std::f32::consts::FRAC_1_SQRT_2))
}

impl InplaceOp1 for GeluErfOp {
    fn name(&self) -> &'static str {
        "vit-gelu-erf"
    }

    fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> candle_core::Result<()> {
        match s {
            CpuStorage::F32(x) => gelu_in_place(contiguous_mut(x, l, "gelu input")?),
            CpuStorage::F16(x) => gelu_in_place(contiguous_mut(x, l, "gelu input")?),
            other => candle_core::bail!("gelu: unsupported dtype {:?}", other.dtype()),
        }
    }
}

/// `nn.GELU()` (the erf form, not the tanh approximation), reusing `x`'s storage when `x` is
/// contiguous (callers pass tensors nobody else holds, such as a matmul output).
pub fn gelu_erf(x: Tensor) -> Result<Tensor> {
    let x = x.contiguous().ctx("gelu")?;
    x.inplace_op1(&GeluErfOp).ctx("gelu")?;
    Ok(x)
}

/// `exp` for f32, Cephes' `expf`: `2^n * e^r` with `|r| <= ln 2 / 2` and a degree-7 polynomial,
/// written so that the compiler vectorises it even for baseline SSE2 (no `floor` call: the
/// nearest integer comes from adding and removing 1.5 * 2^23). Inputs are clamped to [-87, 88].
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let n = (x * std::f32::consts::LOG2_E + ROUND) - ROUND;
    let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let z = r * r;
    let mut p = 1.987_569_1e-4_f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let y = p * z + r + 1.0;
    y * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

fn contiguous_mut<'a, T>(
    data: &'a mut [T],
    layout: &Layout,
    what: &str,
) -> candle_core::Result<&'a mut [T]> {
    match layout.contiguous_offsets() {
        Some((a, b)) => Ok(&mut data[a..b]),
        None => candle_core::bail!("{what} must be contiguous"),
    }
}

/// An element type the in-place ops take: computed on in f32, an f16 rounded once when stored.
trait Elem: Copy {
    fn get(self) -> f32;
    fn put(v: f32) -> Self;
}

impl Elem for f32 {
    fn get(self) -> f32 {
        self
    }
    fn put(v: f32) -> Self {
        v
    }
}

impl Elem for f16 {
    fn get(self) -> f32 {
        self.to_f32()
    }
    fn put(v: f32) -> Self {
        f16::from_f32(v)
    }
}

fn gelu_in_place<T: Elem>(x: &mut [T]) -> candle_core::Result<()> {
    for v in x {
        *v = T::put(gelu(v.get()));
    }
    Ok(())
}

fn add_bias_rows<T: Elem>(
    y: &mut [T],
    ly: &Layout,
    b: &[T],
    lb: &Layout,
) -> candle_core::Result<()> {
    let y = contiguous_mut(y, ly, "bias-add output")?;
    let b = contiguous(b, lb, "bias")?;
    for row in y.chunks_exact_mut(b.len()) {
        for (v, &bb) in row.iter_mut().zip(b) {
            *v = T::put(v.get() + bb.get());
        }
    }
    Ok(())
}

fn residual_rows<T: Elem>(
    h: &mut [T],
    lh: &Layout,
    x: &[T],
    lx: &Layout,
    g: &[T],
    lg: &Layout,
) -> candle_core::Result<()> {
    let h = contiguous_mut(h, lh, "residual branch")?;
    let x = contiguous(x, lx, "residual stream")?;
    let g = contiguous(g, lg, "layer scale")?;
    for (hr, xr) in h.chunks_exact_mut(g.len()).zip(x.chunks_exact(g.len())) {
        for ((hv, &xv), &gv) in hr.iter_mut().zip(xr).zip(g) {
            *hv = T::put(xv.get() + gv.get() * hv.get());
        }
    }
    Ok(())
}

/// `y += b` row by row, in place on a linear layer's fresh output.
struct BiasAddOp;

impl InplaceOp2 for BiasAddOp {
    fn name(&self) -> &'static str {
        "vit-bias-add"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<()> {
        match (s1, s2) {
            (CpuStorage::F32(y), CpuStorage::F32(b)) => add_bias_rows(y, l1, b, l2),
            (CpuStorage::F16(y), CpuStorage::F16(b)) => add_bias_rows(y, l1, b, l2),
            (a, b) => candle_core::bail!("bias-add: dtypes {:?} and {:?}", a.dtype(), b.dtype()),
        }
    }
}

/// Adds `b` (`(n)`) to every row of `y` (`(.., n)`, contiguous), in place. `y` must not be
/// shared (the output of a matmul is not).
pub fn add_bias_inplace(y: &Tensor, b: &Tensor) -> Result<()> {
    if y.dims().last() != b.dims().last() || b.rank() != 1 || !y.is_contiguous() {
        return Err(super::error::VitError::Shape {
            name: "bias".into(),
            expected: format!(
                "({:?}) for a contiguous output {:?}",
                y.dims().last(),
                y.dims()
            ),
            got: b.dims().to_vec(),
        });
    }
    y.inplace_op2(b, &BiasAddOp).ctx("bias add")
}

/// `h = x + gamma * h` (LayerScale and the residual in one pass), in place on `h`.
struct ResidualOp;

impl InplaceOp3 for ResidualOp {
    fn name(&self) -> &'static str {
        "vit-residual"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<()> {
        match (s1, s2, s3) {
            (CpuStorage::F32(h), CpuStorage::F32(x), CpuStorage::F32(g)) => {
                residual_rows(h, l1, x, l2, g, l3)
            }
            (CpuStorage::F16(h), CpuStorage::F16(x), CpuStorage::F16(g)) => {
                residual_rows(h, l1, x, l2, g, l3)
            }
            (a, _, _) => candle_core::bail!("residual: unsupported dtype {:?}", a.dtype()),
        }
    }
}

/// Returns `x + gamma * h` (`gamma` ones when `None`), reusing `h`'s storage.
pub fn residual(x: &Tensor, h: Tensor, gamma: &Tensor) -> Result<Tensor> {
    if x.dims() != h.dims() || !h.is_contiguous() || gamma.dims().last() != x.dims().last() {
        return Err(super::error::VitError::Shape {
            name: "residual branch".into(),
            expected: format!("{:?}, contiguous", x.dims()),
            got: h.dims().to_vec(),
        });
    }
    let x = x.contiguous().ctx("residual stream")?;
    h.inplace_op3(&x, gamma, &ResidualOp).ctx("residual")?;
    Ok(h)
}

/// A reduction over 8 independent lanes, so that it vectorises (a single running accumulator
/// cannot be reordered by the compiler).
#[inline(always)]
fn lanes(v: &[f32], init: f32, f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut acc = [init; 8];
    let chunks = v.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for i in 0..8 {
            acc[i] = f(acc[i], c[i]);
        }
    }
    let mut r = rest.iter().fold(init, |a, &b| f(a, b));
    for a in acc {
        r = f(r, a);
    }
    r
}

/// Row softmax of `scale * x` over the last dimension (attention scores), f32, in place.
struct ScaledSoftmaxOp {
    scale: f32,
}

impl InplaceOp1 for ScaledSoftmaxOp {
    fn name(&self) -> &'static str {
        "vit-scaled-softmax"
    }

    fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> candle_core::Result<()> {
        let n = *l.dims().last().unwrap_or(&1);
        let CpuStorage::F32(x) = s else {
            candle_core::bail!("softmax: expected f32 scores, got {:?}", s.dtype());
        };
        for row in contiguous_mut(x, l, "softmax input")?.chunks_exact_mut(n) {
            let max = lanes(row, f32::NEG_INFINITY, f32::max);
            for v in row.iter_mut() {
                *v = exp_f32((*v - max) * self.scale);
            }
            let inv = 1.0 / lanes(row, 0.0, |a, b| a + b);
            for v in row.iter_mut() {
                *v *= inv;
            }
        }
        Ok(())
    }
}

/// `softmax(scale * x, dim=-1)` for f32 scores (`scale > 0`), reusing `x`'s storage.
pub fn scaled_softmax(x: Tensor, scale: f32) -> Result<Tensor> {
    let x = x.contiguous().ctx("softmax")?;
    x.inplace_op1(&ScaledSoftmaxOp { scale }).ctx("softmax")?;
    Ok(x)
}

#[cfg(test)]
mod tests {
    #[test]
    fn fast_exp_matches_std() {
        let mut worst = 0f32;
        for i in -870_000..=10_000 {
            let x = i as f32 * 1e-4;
            let rel =
                ((super::exp_f32(x) as f64 - (x as f64).exp()) / (x as f64).exp()).abs() as f32;
            worst = worst.max(rel);
        }
        assert!(worst < 3e-7, "max rel error {worst:e}");
    }

    use super::*;
    use candle_core::{DType, Device};

    #[test]
    fn fast_erf_matches_libm() {
        let mut worst = 0f64;
        for i in -60_000..=60_000 {
            let x = i as f32 * 1e-4;
            let err = (erf_f32(x) as f64 - libm_erf(x as f64)).abs();
            worst = worst.max(err);
        }
        assert!(worst < 5e-7, "max abs error {worst:e}");
    }

    /// erf in f64 through candle's reference implementation.
    fn libm_erf(x: f64) -> f64 {
        candle_core::cpu::erf::erf_f64(x)
    }

    #[test]
    fn layer_norm_survives_a_large_mean() {
        // One-pass E[x^2] - E[x]^2 in f32 loses the unit variance under a mean of 1e4.
        let n = 768;
        let vals: Vec<f32> = (0..n)
            .map(|i| 1e4 + if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let x = Tensor::from_vec(vals, (1, n), &Device::Cpu).unwrap();
        let w = Tensor::ones(n, DType::F32, &Device::Cpu).unwrap();
        let b = Tensor::zeros(n, DType::F32, &Device::Cpu).unwrap();
        let y = layer_norm(&x, &w, &b, 1e-6)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        assert!(
            (y[0][0] - 1.0).abs() < 1e-4 && (y[0][1] + 1.0).abs() < 1e-4,
            "{:?}",
            &y[0][..2]
        );
    }
}
