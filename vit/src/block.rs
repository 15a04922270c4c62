//! The pre-norm transformer block shared by all five families:
//! `x + ls1 * attn(norm1(x))`, then `x + ls2 * mlp(norm2(x))`, erf GELU.

use candle_core::{DType, Tensor};

use crate::error::{Context, Result};
use crate::ops;
use crate::params::BlockParams;
use crate::rope::{self, RopeTables};

/// `y = x W^T + b` for `(B, T, in)` inputs; `w_t` is `W^T` stored `(in, out)` row-major: gemm's
/// AVX-512 kernels pack a row-major rhs faster than the transposed view (54 against 44 GFLOPS
/// on the ViT-B MLP, `bench-vit --matmul`).
pub struct Linear {
    w_t: Tensor,
    b: Tensor,
}

impl Linear {
    pub fn new(w: Tensor, b: Tensor) -> Result<Self> {
        Ok(Self {
            w_t: w.t().and_then(|t| t.contiguous()).ctx("linear transpose")?,
            b,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (bsz, t, i) = x.dims3().ctx("linear input")?;
        let o = self.w_t.dim(1).ctx("linear weight")?;
        let y = x
            .reshape((bsz * t, i))
            .and_then(|x| x.matmul(&self.w_t))
            .ctx("linear")?;
        ops::add_bias_inplace(&y, &self.b)?;
        y.reshape((bsz, t, o)).ctx("linear")
    }
}

/// PyTorch's `nn.LayerNorm`: two-pass mean and biased variance in f32 (a one-pass
/// `E[x^2] - E[x]^2` loses digits on the large-mean residual streams of trained ViTs).
pub struct LayerNorm {
    w: Tensor,
    b: Tensor,
    eps: f64,
}

impl LayerNorm {
    pub fn new(w: Tensor, b: Tensor, eps: f64) -> Result<Self> {
        let w = w.to_dtype(DType::F32).ctx("layernorm weight")?;
        let b = b.to_dtype(DType::F32).ctx("layernorm bias")?;
        Ok(Self { w, b, eps })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        ops::layer_norm(x, &self.w, &self.b, self.eps)
    }
}

pub struct Block {
    norm1: LayerNorm,
    qkv: Linear,
    proj: Linear,
    /// LayerScale, ones for the families without it.
    ls1: Tensor,
    norm2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    ls2: Tensor,
    num_heads: usize,
}

impl Block {
    pub fn new(p: BlockParams, num_heads: usize, eps: f64, dtype: DType) -> Result<Self> {
        let cast = |t: Tensor| t.to_dtype(dtype).ctx("block weight dtype");
        let lin = |(w, b): (Tensor, Tensor)| -> Result<Linear> { Linear::new(cast(w)?, cast(b)?) };
        let ones = p.norm1.0.ones_like().ctx("unit layer scale")?;
        Ok(Self {
            norm1: LayerNorm::new(p.norm1.0, p.norm1.1, eps)?,
            qkv: lin(p.qkv)?,
            proj: lin(p.proj)?,
            ls1: cast(p.ls1.unwrap_or(ones.clone()))?,
            norm2: LayerNorm::new(p.norm2.0, p.norm2.1, eps)?,
            fc1: lin(p.fc1)?,
            fc2: lin(p.fc2)?,
            ls2: cast(p.ls2.unwrap_or(ones))?,
            num_heads,
        })
    }

    fn attention(&self, x: &Tensor, rope: Option<(&RopeTables, usize)>) -> Result<Tensor> {
        let (b, t, e) = x.dims3().ctx("attention input")?;
        let hd = e / self.num_heads;
        let qkv = self
            .qkv
            .forward(x)?
            .reshape((b, t, 3, self.num_heads, hd))
            .and_then(|q| q.permute((2, 0, 3, 1, 4)))
            .ctx("qkv split")?;
        let pick = |i: usize| qkv.get(i).and_then(|t| t.contiguous()).ctx("qkv pick");
        let (mut q, mut k, v) = (pick(0)?, pick(1)?, pick(2)?);
        if let Some((tables, prefix)) = rope {
            q = rope::apply(&q, tables, prefix)?;
            k = rope::apply(&k, tables, prefix)?;
        }
        let scale = 1.0 / (hd as f32).sqrt();
        let scores = q
            .matmul(&k.t().ctx("k transpose")?)
            .and_then(|s| s.to_dtype(DType::F32))
            .ctx("attention scores")?;
        let probs = ops::scaled_softmax(scores, scale)?
            .to_dtype(v.dtype())
            .ctx("attention probabilities")?;
        let out = probs
            .matmul(&v)
            .and_then(|o| o.transpose(1, 2))
            .and_then(|o| o.reshape((b, t, e)))
            .ctx("attention values")?;
        self.proj.forward(&out)
    }

    pub fn forward(&self, x: &Tensor, rope: Option<(&RopeTables, usize)>) -> Result<Tensor> {
        let h = self.attention(&self.norm1.forward(x)?, rope)?;
        let x = ops::residual(x, h, &self.ls1)?;
        let h = ops::gelu_erf(self.fc1.forward(&self.norm2.forward(&x)?)?)?;
        let h = self.fc2.forward(&h)?;
        ops::residual(&x, h, &self.ls2)
    }
}
