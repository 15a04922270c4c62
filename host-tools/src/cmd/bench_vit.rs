//! `policy-tools bench-vit`: one ViT forward pass timed on random weights (see
//! `vit::bench`); with `--matmul`, the block's matmuls alone first.

use candle_core::DType;

use vit::bench::{time_forward, time_matmuls};
use vit::VitError;

#[derive(clap::Args, Debug, Clone)]
pub struct BenchVitArgs {
    /// Preset whose architecture is timed (weights are random).
    #[arg(long, default_value = "dinov2-vitb14")]
    pub encoder: String,
    /// Square input size in pixels (at least one patch).
    #[arg(long, default_value_t = 224, value_parser = super::at_least_one)]
    pub size: usize,
    /// Timed forward passes; the median is printed (at least 1).
    #[arg(long, default_value_t = 5, value_parser = super::at_least_one)]
    pub iters: usize,
    /// Untimed forward passes first.
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    /// f16 weights and activations instead of f32.
    #[arg(long)]
    pub half: bool,
    /// Also time the MLP's `(T, E) x (E, 4E)` matmul alone, with the weight stored (E, 4E)
    /// row-major and as the transposed view of a PyTorch `(4E, E)` weight.
    #[arg(long)]
    pub matmul: bool,
}

/// Prints one line, `candle_ms_per_forward <median>`, that `vit_ref/bench_vit.py` reads.
pub fn run(args: &BenchVitArgs) -> Result<(), VitError> {
    let cfg = vit::preset(&args.encoder)?;
    if args.matmul {
        let m = time_matmuls(&cfg, args.size, args.iters * 4)?;
        let (t, e) = (m.tokens, m.embed_dim);
        for (name, ms) in [
            ("transposed view", m.mlp_transposed_view_ms),
            ("row-major", m.mlp_row_major_ms),
        ] {
            println!(
                "matmul {t}x{e}x{} rhs {name}: {ms:.2} ms, {:.1} GFLOPS",
                4 * e,
                m.mlp_gflops(ms)
            );
        }
        println!(
            "attention parts: q k^T {:.2} ms, softmax {:.2} ms, p v {:.2} ms",
            m.qk_ms, m.softmax_ms, m.pv_ms
        );
        println!(
            "attention core {}x{t}x{}: {:.2} ms, {:.1} GFLOPS",
            m.num_heads,
            m.head_dim,
            m.attention_ms,
            m.attention_gflops()
        );
    }
    let dtype = if args.half { DType::F16 } else { DType::F32 };
    let times = time_forward(cfg, args.size, args.iters, args.warmup, dtype)?;
    println!("candle_ms_per_forward {:.2}", times.median_ms());
    if let Some(cpu) = times.cpu_ms {
        println!("candle_cpu_ms_per_forward {cpu:.2}");
    }
    println!("candle_ms_all {:?}", times.wall_ms);
    Ok(())
}
