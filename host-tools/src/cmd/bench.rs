//! `policy-tools bench`: times policy-core steps of the paper's configurations against reading
//! the weights once (see [`crate::bench`]), as a table or as JSON lines. With `--torch PYTHON`,
//! also the PyTorch eager f32 step of the same config, and the ratio.

use std::path::PathBuf;

use clap::Args;
use serde_json::json;

use crate::bench::{measure_at, paper_configs, torch_step_ms, Precision};
use crate::error::ToolError;

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Print one JSON object per line instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Timed steps per config.
    #[arg(long, default_value_t = 200)]
    pub steps: usize,
    /// Only configs whose name contains this.
    #[arg(long)]
    pub only: Option<String>,
    /// A Python with torch: also time PyTorch eager f32 on the same step.
    #[arg(long)]
    pub torch: Option<PathBuf>,
    /// Weight precision of the benchmarked blobs: f16 everywhere or the default int8 plan.
    #[arg(long, value_enum, default_value_t = Precision::F16)]
    pub precision: Precision,
}

pub fn run(a: &BenchArgs) -> Result<(), ToolError> {
    if !a.json {
        println!("backend: {:?}", policy_core::backend());
        println!(
            "{:<8} {:>11} {:>11} {:>12} {:>10} {:>10} {:>11} {:>9}",
            "config",
            "step ms",
            "read ms",
            "step/read",
            "min s/r",
            "blob MB",
            "torch ms",
            "speedup"
        );
    }
    for (name, config) in paper_configs() {
        if a.only.as_deref().is_some_and(|o| !name.contains(o)) {
            continue;
        }
        let m = measure_at(&config, a.precision, a.steps.max(1))?;
        let torch = match &a.torch {
            Some(py) => Some(torch_step_ms(py, name, &config, 50)?),
            None => None,
        };
        let ratio = m.step_ms / m.read_ms;
        if a.json {
            println!(
                "{}",
                json!({"config": name, "precision": format!("{:?}", a.precision).to_lowercase(), "median_step_ms": m.step_ms, "read_weights_ms": m.read_ms,
                       "step_over_read": ratio, "blob_bytes": m.blob_bytes,
                       "min_step_ms": m.step_min_ms, "min_read_ms": m.read_min_ms,
                       "backend": format!("{:?}", policy_core::backend()),
                       "torch_eager_f32_ms": torch, "speedup_vs_torch": torch.map(|t| t / m.step_ms)})
            );
        } else {
            let t = torch.map_or("-".to_string(), |t| format!("{t:.3}"));
            let s = torch.map_or("-".to_string(), |t| format!("{:.1}x", t / m.step_ms));
            println!(
                "{name:<8} {:>11.3} {:>11.3} {:>12.2} {:>10.2} {:>10.1} {:>11} {:>9}",
                m.step_ms,
                m.read_ms,
                ratio,
                m.step_min_ms / m.read_min_ms,
                m.blob_bytes as f64 / 1e6,
                t,
                s
            );
        }
    }
    Ok(())
}
