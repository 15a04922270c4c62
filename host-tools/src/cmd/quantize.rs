//! `policy-tools quantize`: a trainer checkpoint and its config -> the firmware blob, and a
//! table of the rounding error per tensor.

use std::path::PathBuf;

use clap::Args;

use crate::blob_file::write_atomic;
use crate::error::ToolError;
use crate::model_config::ModelSpec;
use crate::quantize::{quantize_with, Plan, Precision};
use crate::trainer_checkpoint::Checkpoint;

#[derive(Args, Debug)]
pub struct QuantizeArgs {
    /// Trainer checkpoint (.safetensors, .pt or .pth).
    pub checkpoint: PathBuf,
    /// The agent's config.json.
    #[arg(long)]
    pub config: PathBuf,
    /// Output blob.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Weight precision: f16 everywhere, or the default int8 plan (weights/README.md).
    #[arg(long, value_enum, default_value_t = Precision::F16)]
    pub precision: Precision,
}

pub fn run(a: &QuantizeArgs) -> Result<(), ToolError> {
    let spec = ModelSpec::load(&a.config)?;
    let ckpt = Checkpoint::load(&a.checkpoint)?;
    let plan = Plan::for_precision(&spec.config, a.precision);
    let q = quantize_with(&spec, &ckpt, &plan).map_err(|e| e.in_file(&a.checkpoint))?;
    write_atomic(&a.output, &q.blob)?;
    println!(
        "{:<22} {:>5} {:>10} {:>12} {:>12} {:>9}",
        "tensor", "dtype", "bytes", "max abs err", "max rel err", "overflow"
    );
    for r in &q.report {
        println!(
            "{:<22} {:>5} {:>10} {:>12.3e} {:>12.3e} {:>9}",
            r.name,
            r.dtype.name(),
            r.bytes,
            r.max_abs_error,
            r.max_rel_error,
            r.overflows
        );
    }
    println!(
        "\n{} tensors, {} bytes -> {}",
        q.report.len(),
        q.blob.len(),
        a.output.display()
    );
    Ok(())
}
