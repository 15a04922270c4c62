//! The pre-norm transformer block shared by all five families:
//! `x + ls1 * attn(norm1(x))`, then `x + ls2 * mlp(norm2(x))`, erf GELU.

use candle_core::{DType, Tensor, D};

use super::error::{Context, Result};
use super::names::BlockParams;
use super::rope::{self, RopeTables};

/// `y = x W^T + b` for `(B, T, in)` inputs; `w_t` is the `(in, out)` transposed view.
pub struct Linear {
    w_t: Tensor,
    b: Tensor,
}

impl Linear {
    pub fn new(w: Tensor, b: Tensor) -> Result<Self> {
        Ok(Self {
            w_t: w.t().ctx("linear transpose")?,
            b,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (bsz, t, i) = x.dims3().ctx("linear input")?;
        let o = self.w_t.dim(1).ctx("linear weight")?;
        x.reshape((bsz * t, i))
            .and_then(|x| x.matmul(&self.w_t))
            .and_then(|y| y.broadcast_add(&self.b))
            .and_then(|y| y.reshape((bsz, t, o)))
            .ctx("linear")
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
        let dtype = x.dtype();
        let x = x.to_dtype(DType::F32).ctx("layernorm f32")?;
        let mean = x.mean_keepdim(D::Minus1).ctx("layernorm mean")?;
        let xc = x.broadcast_sub(&mean).ctx("layernorm centre")?;
        let var = xc
            .sqr()
            .and_then(|v| v.mean_keepdim(D::Minus1))
            .ctx("layernorm var")?;
        let inv = (var + self.eps)
            .and_then(|v| v.sqrt())
            .and_then(|v| v.recip())
            .ctx("layernorm rstd")?;
        xc.broadcast_mul(&inv)
            .and_then(|y| y.broadcast_mul(&self.w))
            .and_then(|y| y.broadcast_add(&self.b))
            .and_then(|y| y.to_dtype(dtype))
            .ctx("layernorm affine")
    }
}

pub struct Block {
    norm1: LayerNorm,
    qkv: Linear,
    proj: Linear,
    ls1: Option<Tensor>,
    norm2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    ls2: Option<Tensor>,
    num_heads: usize,
}

impl Block {
    pub fn new(p: BlockParams, num_heads: usize, eps: f64, dtype: DType) -> Result<Self> {
        let cast = |t: Tensor| t.to_dtype(dtype).ctx("block weight dtype");
        let lin = |(w, b): (Tensor, Tensor)| -> Result<Linear> { Linear::new(cast(w)?, cast(b)?) };
        Ok(Self {
            norm1: LayerNorm::new(p.norm1.0, p.norm1.1, eps)?,
            qkv: lin(p.qkv)?,
            proj: lin(p.proj)?,
            ls1: p.ls1.map(cast).transpose()?,
            norm2: LayerNorm::new(p.norm2.0, p.norm2.1, eps)?,
            fc1: lin(p.fc1)?,
            fc2: lin(p.fc2)?,
            ls2: p.ls2.map(cast).transpose()?,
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
        let scale = 1.0 / (hd as f64).sqrt();
        let scores = (q * scale)
            .and_then(|q| q.matmul(&k.t()?))
            .and_then(|s| s.to_dtype(DType::F32))
            .ctx("attention scores")?;
        let probs = candle_nn::ops::softmax_last_dim(&scores)
            .and_then(|p| p.to_dtype(v.dtype()))
            .ctx("attention softmax")?;
        let out = probs
            .matmul(&v)
            .and_then(|o| o.transpose(1, 2))
            .and_then(|o| o.reshape((b, t, e)))
            .ctx("attention values")?;
        self.proj.forward(&out)
    }

    pub fn forward(&self, x: &Tensor, rope: Option<(&RopeTables, usize)>) -> Result<Tensor> {
        let h = self.attention(&self.norm1.forward(x)?, rope)?;
        let h = match &self.ls1 {
            Some(g) => h.broadcast_mul(g).ctx("ls1")?,
            None => h,
        };
        let x = (x + h).ctx("residual 1")?;
        let h = self
            .fc1
            .forward(&self.norm2.forward(&x)?)?
            .gelu_erf()
            .ctx("gelu")?;
        let h = self.fc2.forward(&h)?;
        let h = match &self.ls2 {
            Some(g) => h.broadcast_mul(g).ctx("ls2")?,
            None => h,
        };
        (x + h).ctx("residual 2")
    }
}
