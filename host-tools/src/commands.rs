//! The CLI's own commands (quantize, verify, inspect), as functions returning an exit status:
//! 0 success, 1 a check failed, 2 bad input. Outputs are written to a temporary file and renamed
//! into place, so a failed command leaves no partial file behind.

use std::path::{Path, PathBuf};

use clap::Args;
use policy_core::{AlignedBuf, Model};

use crate::checkpoint::Checkpoint;
use crate::error::ToolError;
use crate::inspect;
use crate::model_config::ModelSpec;
use crate::quantize::quantize;
use crate::trace::{Trace, TraceDims};
use crate::verify::{self, Tolerances};

/// Writes `bytes` to `path` atomically (temp file in the same folder, then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ToolError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes).map_err(|e| ToolError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        ToolError::io(path, e)
    })
}

/// Reads a blob into memory aligned for in-place reading.
pub fn read_blob(path: &Path) -> Result<AlignedBuf, ToolError> {
    let bytes = std::fs::read(path).map_err(|e| ToolError::io(path, e))?;
    Ok(AlignedBuf::from_bytes(&bytes))
}

pub fn load_model<'a>(blob: &'a AlignedBuf, path: &Path) -> Result<Model<'a>, ToolError> {
    Model::from_bytes(blob.as_bytes())
        .map_err(|e| ToolError::Blob(format!("{}: {e}", path.display())))
}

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
}

pub fn quantize_cmd(a: &QuantizeArgs) -> Result<(), ToolError> {
    let spec = ModelSpec::load(&a.config)?;
    let ckpt = Checkpoint::load(&a.checkpoint)?;
    let q = quantize(&spec, &ckpt).map_err(|e| e.context(&a.checkpoint))?;
    write_atomic(&a.output, &q.blob)?;
    println!(
        "{:<22} {:>5} {:>12} {:>12} {:>9}",
        "tensor", "dtype", "max abs err", "max rel err", "overflow"
    );
    for r in &q.report {
        println!(
            "{:<22} {:>5} {:>12.3e} {:>12.3e} {:>9}",
            r.name,
            format!("{:?}", r.dtype).to_lowercase(),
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

#[derive(Args, Debug)]
pub struct VerifyArgs {
    pub blob: PathBuf,
    pub trace: PathBuf,
    /// Also write the report as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[arg(long, default_value_t = Tolerances::default().logits_max_abs)]
    pub logits_tol: f64,
    #[arg(long, default_value_t = Tolerances::default().hidden_rel_l2)]
    pub hidden_rel_tol: f64,
    #[arg(long, default_value_t = Tolerances::default().action_agreement)]
    pub min_agreement: f64,
    #[arg(long, default_value_t = Tolerances::default().near_tie_margin)]
    pub near_tie: f64,
}

/// Returns whether every check passed.
pub fn verify_cmd(a: &VerifyArgs) -> Result<bool, ToolError> {
    let words = read_blob(&a.blob)?;
    let model = load_model(&words, &a.blob)?;
    let dims = TraceDims::of(model.config());
    let trace = Trace::load(&a.trace, &dims)?;
    let tolerances = Tolerances {
        logits_max_abs: a.logits_tol,
        hidden_rel_l2: a.hidden_rel_tol,
        action_agreement: a.min_agreement,
        near_tie_margin: a.near_tie,
        ..Tolerances::default()
    };
    let report = verify::run(&model, &trace, tolerances)?;
    println!("verify {} against {}", a.blob.display(), a.trace.display());
    print!("{}", report.table());
    if let Some(path) = &a.json {
        let text = serde_json::to_string_pretty(&report.json())
            .map_err(|e| ToolError::Usage(e.to_string()))?;
        write_atomic(path, text.as_bytes())?;
    }
    Ok(report.passed())
}

#[derive(Args, Debug)]
pub struct InspectArgs {
    pub blob: PathBuf,
}

pub fn inspect_cmd(a: &InspectArgs) -> Result<(), ToolError> {
    let words = read_blob(&a.blob)?;
    let model = load_model(&words, &a.blob)?;
    print!("{}", inspect::report(&model));
    Ok(())
}
