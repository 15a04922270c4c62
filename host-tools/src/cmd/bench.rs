//! `policy-tools bench`: times policy-core steps of the paper's configurations against reading
//! the weights once (see [`crate::bench`]), as a table or as JSON lines. With `--torch PYTHON`,
//! also the PyTorch eager f32 step of the same config, and the ratio.

use std::path::PathBuf;

use clap::Args;
use serde_json::json;

use crate::error::ToolError;
use step_bench::{check_torch, measure_on_threads, paper_configs, torch_step_ms, Precision};

/// What the table's columns mean (bench --help).
pub const COLUMNS: &str = "\
Columns of the table (one row per config; JSON lines with --json carry the same):
  step ms    median wall time of one policy-core step (projector, GRU, heads), on --threads
  read ms    median time to read the blob's weights once: the memory-bandwidth floor of a step
  step/read  step ms / read ms: how close the step is to that floor (1.0 is the floor)
  min s/r    the same ratio from the fastest step and the fastest read
  blob MB    size of the config's blob
  torch ms   median PyTorch eager f32 step of the same config (with --torch), else -
  speedup    torch ms / step ms";

#[derive(Args, Debug)]
#[command(after_help = COLUMNS)]
pub struct BenchArgs {
    /// Print one JSON object per line instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Timed steps per config (at least 1).
    #[arg(long, default_value_t = 200, value_parser = super::at_least_one)]
    pub steps: usize,
    /// Only configs whose name contains this: cap_k4, pap_k1, pap_k4, pap_k8, lpr_d4, lpr_d8,
    /// pca_c4, sap (the paper's sizes, E=768, P=256, H=1024).
    #[arg(long)]
    pub only: Option<String>,
    /// A Python with torch (scripts/setup_venv.sh makes .venv/bin/python): also time PyTorch
    /// eager f32 on the same step.
    #[arg(long)]
    pub torch: Option<PathBuf>,
    /// Weight precision of the benchmarked blobs: f16 everywhere, the default int8 plan, or the
    /// default auto plan (no trace: random weights).
    #[arg(long, value_enum, default_value_t = Precision::F16)]
    pub precision: Precision,
    /// Threads per step: 1, or 2 (the GRU's hidden-to-hidden products on a second thread
    /// while the first runs the projector; the same results bit for bit). The read floor
    /// stays one core's.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub threads: u8,
}

pub fn run(a: &BenchArgs) -> Result<(), ToolError> {
    let configs: Vec<_> = paper_configs()
        .into_iter()
        .filter(|(name, _)| a.only.as_deref().is_none_or(|o| name.contains(o)))
        .collect();
    if let (Some(only), true) = (&a.only, configs.is_empty()) {
        return Err(ToolError::NoBenchConfig {
            only: only.clone(),
            known: paper_configs().iter().map(|(n, _)| *n).collect(),
        });
    }
    if let Some(py) = &a.torch {
        check_torch(py)?;
    }
    if !a.json {
        println!(
            "backend: {}\n{} thread(s) per step",
            policy_core::backend(),
            a.threads
        );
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
    for (name, config) in configs {
        let m = measure_on_threads(&config, a.precision, a.steps, usize::from(a.threads))?;
        let torch = match &a.torch {
            Some(py) => Some(torch_step_ms(py, name, &config, 50)?),
            None => None,
        };
        let ratio = m.step_ms / m.read_ms;
        if a.json {
            println!(
                "{}",
                json!({"config": name, "precision": format!("{:?}", a.precision).to_lowercase(), "median_step_ms": m.step_ms, "read_weights_ms": m.read_ms,
                       "step_over_read": ratio, "blob_bytes": m.blob_bytes, "threads": a.threads,
                       "min_step_ms": m.step_min_ms, "min_read_ms": m.read_min_ms,
                       "backend": policy_core::backend().to_string(),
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

#[cfg(test)]
mod tests {
    use clap::Args;

    use super::*;

    #[test]
    fn help_names_every_config_and_explains_the_columns() {
        let mut cmd = BenchArgs::augment_args(clap::Command::new("bench"));
        let help = cmd.render_long_help().to_string();
        for (name, _) in paper_configs() {
            assert!(
                help.contains(name),
                "{name} missing from bench --help:\n{help}"
            );
        }
        for column in [
            "step ms",
            "read ms",
            "step/read",
            "min s/r",
            "blob MB",
            "speedup",
        ] {
            assert!(help.contains(column), "{column}:\n{help}");
        }
    }
}
