//! Timing the ViT on random weights (`policy-tools bench-vit`, compared with PyTorch eager by
//! `vit/reference/bench_vit.py`): one forward pass, and the matmuls inside a block on their own.

use std::time::Instant;

use candle_core::{DType, Device, Tensor};

use crate::checkpoint_map::map_checkpoint;
use crate::config::{Family, VitConfig};
use crate::cpu_time::process_cpu_seconds;
use crate::encoder::VitEncoder;
use crate::error::{Result, VitError};
use crate::ops::scaled_softmax;
use crate::weights_file::TensorMap;

/// The median wall time of `iters` calls of `f`, in ms, after one untimed call.
pub fn median_ms(iters: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let mut times = Vec::new();
    for _ in 0..iters.max(1) {
        let t0 = Instant::now();
        f()?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(|a, b| a.total_cmp(b));
    Ok(times[times.len() / 2])
}

/// Random weights in the facebookresearch layout of `cfg`.
pub fn random_checkpoint(cfg: &VitConfig) -> Result<TensorMap> {
    let dev = Device::Cpu;
    let e = cfg.embed_dim;
    let p = cfg.patch_size;
    let mut m = TensorMap::new();
    let mut put = |name: String, dims: &[usize], std: f64| -> Result<()> {
        m.insert(name, Tensor::randn(0f32, std as f32, dims, &dev)?);
        Ok(())
    };
    put("patch_embed.proj.weight".into(), &[e, 3, p, p], 0.02)?;
    put("patch_embed.proj.bias".into(), &[e], 0.02)?;
    put("cls_token".into(), &[1, 1, e], 0.02)?;
    // facebookresearch's checkpoints carry it; it selects their position rule.
    put("mask_token".into(), &[1, e], 0.02)?;
    if cfg.num_registers > 0 {
        put("register_tokens".into(), &[1, cfg.num_registers, e], 0.02)?;
    }
    put("pos_embed".into(), &[1, 1 + 37 * 37, e], 0.02)?;
    for i in 0..cfg.depth {
        let b = format!("blocks.{i}.");
        for (n, d) in [("norm1", e), ("norm2", e)] {
            put(format!("{b}{n}.weight"), &[d], 0.1)?;
            put(format!("{b}{n}.bias"), &[d], 0.1)?;
        }
        put(format!("{b}attn.qkv.weight"), &[3 * e, e], 0.02)?;
        put(format!("{b}attn.qkv.bias"), &[3 * e], 0.02)?;
        put(format!("{b}attn.proj.weight"), &[e, e], 0.02)?;
        put(format!("{b}attn.proj.bias"), &[e], 0.02)?;
        put(format!("{b}mlp.fc1.weight"), &[4 * e, e], 0.02)?;
        put(format!("{b}mlp.fc1.bias"), &[4 * e], 0.02)?;
        put(format!("{b}mlp.fc2.weight"), &[e, 4 * e], 0.02)?;
        put(format!("{b}mlp.fc2.bias"), &[e], 0.02)?;
        put(format!("{b}ls1.gamma"), &[e], 0.1)?;
        put(format!("{b}ls2.gamma"), &[e], 0.1)?;
    }
    put("norm.weight".into(), &[e], 0.1)?;
    put("norm.bias".into(), &[e], 0.1)?;
    Ok(m)
}

/// The matmuls of one block at `tokens` tokens, each timed alone (median ms).
pub struct MatmulTimes {
    pub tokens: usize,
    pub embed_dim: usize,
    pub num_heads: usize,
    pub head_dim: usize,
    /// The MLP's `(T, E) x (E, 4E)`, with the weight as the transposed view of a PyTorch
    /// `(4E, E)` weight, then stored `(E, 4E)` row-major.
    pub mlp_transposed_view_ms: f64,
    pub mlp_row_major_ms: f64,
    /// `softmax(q k^T) v` per head, and its three parts.
    pub attention_ms: f64,
    pub qk_ms: f64,
    pub softmax_ms: f64,
    pub pv_ms: f64,
}

impl MatmulTimes {
    /// GFLOPS of the MLP matmul that took `ms`.
    pub fn mlp_gflops(&self, ms: f64) -> f64 {
        2.0 * (self.tokens * self.embed_dim * 4 * self.embed_dim) as f64 / ms / 1e6
    }

    pub fn attention_gflops(&self) -> f64 {
        let flops = 4.0 * (self.num_heads * self.tokens * self.tokens * self.head_dim) as f64;
        flops / self.attention_ms / 1e6
    }
}

/// Times the block's matmuls of `cfg` at a `size` x `size` input, `iters` runs each.
pub fn time_matmuls(cfg: &VitConfig, size: usize, iters: usize) -> Result<MatmulTimes> {
    let t = (size / cfg.patch_size).pow(2) + 1 + cfg.num_registers;
    let e = cfg.embed_dim;
    let dev = Device::Cpu;
    let x = Tensor::randn(0f32, 1f32, (t, e), &dev)?;
    let w = Tensor::randn(0f32, 1f32, (4 * e, e), &dev)?;
    let w_t = w.t()?;
    let w_c = w_t.contiguous()?;
    let mlp = |rhs: &Tensor| median_ms(iters, || x.matmul(rhs).map(|_| ()).map_err(VitError::from));
    let mlp_transposed_view_ms = mlp(&w_t)?;
    let mlp_row_major_ms = mlp(&w_c)?;

    let hd = cfg.head_dim();
    let q = Tensor::randn(0f32, 1f32, (1, cfg.num_heads, t, hd), &dev)?;
    let k = Tensor::randn(0f32, 1f32, (1, cfg.num_heads, t, hd), &dev)?;
    let attention_ms = median_ms(iters, || {
        let s = q.matmul(&k.t()?)?;
        let p = scaled_softmax(s, 0.125)?;
        p.matmul(&q).map(|_| ()).map_err(VitError::from)
    })?;
    let kt = k.t()?;
    let qk_ms = median_ms(iters, || q.matmul(&kt).map(|_| ()).map_err(VitError::from))?;
    let s = q.matmul(&kt)?;
    let softmax_ms = median_ms(iters, || scaled_softmax(s.clone(), 0.125).map(|_| ()))?;
    let pv_ms = median_ms(iters, || s.matmul(&q).map(|_| ()).map_err(VitError::from))?;
    Ok(MatmulTimes {
        tokens: t,
        embed_dim: e,
        num_heads: cfg.num_heads,
        head_dim: hd,
        mlp_transposed_view_ms,
        mlp_row_major_ms,
        attention_ms,
        qk_ms,
        softmax_ms,
        pv_ms,
    })
}

/// Forward passes of one image, timed.
pub struct ForwardTimes {
    /// Wall time of each pass, ms, sorted.
    pub wall_ms: Vec<f64>,
    /// Process CPU time per pass, ms, where the platform reports it.
    pub cpu_ms: Option<f64>,
}

impl ForwardTimes {
    pub fn median_ms(&self) -> f64 {
        self.wall_ms[self.wall_ms.len() / 2]
    }
}

/// Times `iters` forward passes (after `warmup` untimed ones) of the DINOv2 architecture of
/// `cfg` on random weights, at a `size` x `size` input.
pub fn time_forward(
    mut cfg: VitConfig,
    size: usize,
    iters: usize,
    warmup: usize,
    dtype: DType,
) -> Result<ForwardTimes> {
    if cfg.family != Family::Dinov2 {
        return Err(VitError::Config(
            "bench-vit times the DINOv2 architecture (dinov2-vit*14*)".into(),
        ));
    }
    cfg.input_size = [size, size];
    let params = map_checkpoint(random_checkpoint(&cfg)?, &cfg)?;
    let enc = VitEncoder::from_params(cfg, params, dtype)?;
    let x = Tensor::randn(0f32, 1f32, (1, 3, size, size), &Device::Cpu)?;
    for _ in 0..warmup {
        enc.forward(&x)?;
    }
    let mut times = Vec::new();
    let cpu0 = process_cpu_seconds();
    for _ in 0..iters.max(1) {
        let t0 = Instant::now();
        let out = enc.forward(&x)?;
        // Reading one value back makes sure the pass has finished.
        out.features
            .flatten_all()?
            .sum_all()?
            .to_scalar::<f32>()
            .ok();
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let cpu_ms = cpu0
        .zip(process_cpu_seconds())
        .map(|(a, b)| (b - a) * 1e3 / times.len() as f64);
    times.sort_by(|a, b| a.total_cmp(b));
    Ok(ForwardTimes {
        wall_ms: times,
        cpu_ms,
    })
}
