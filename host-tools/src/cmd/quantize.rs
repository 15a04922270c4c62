//! `policy-tools quantize`: a trainer checkpoint and its config -> the firmware blob, and a
//! table of the rounding error per tensor.

use std::path::{Path, PathBuf};

use blob_files::{looks_like_blob, tensor_name};
use checkpoint_import::misfit::summarised;
use checkpoint_import::{fold, Checkpoint, ModelSpec, NameMap};
use clap::Args;
use host_files::{check_writable, refuse_input_as_output, write_atomic};
use quantize::auto_plan::{self, Outcome};
use quantize::{quantize_with, Plan, Precision};
use serde_json::json;
use trace_parity::{Tolerances, Trace, TraceDims};

use crate::error::ToolError;

#[derive(Args, Debug)]
pub struct QuantizeArgs {
    /// Trainer checkpoint: .safetensors, or a PyTorch state dict (.pt, .pth or .bin, pickle or zip).
    pub checkpoint: PathBuf,
    /// The agent's config.json (weights/README.md, section 1).
    #[arg(long)]
    pub config: PathBuf,
    /// Map of the trainer's tensor names onto the contract (TOML; weights/names/).
    #[arg(long)]
    pub names: Option<PathBuf>,
    /// Output blob; an existing file there must be a blob (or give --force).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Weight precision. Without it, the safe plan: f16, except SAP's query and key weights
    /// in f32 (their scores feed an exp). f16: every weight matrix f16; int8: the default
    /// int8 plan (f32 activations); int8q: the same with integer activations (bit-identical
    /// on every target); auto: chosen per tensor on --trace, int8q before int8 (without a
    /// trace, the safe plan). weights/README.md, "Precision plans".
    #[arg(long, value_enum)]
    pub precision: Option<Precision>,
    /// A trainer trace of this model: auto measures each tensor's sensitivity on it and picks
    /// the smallest plan that passes verify; int8 and int8q are refused (exit 1) unless they pass.
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Write the per-tensor table (dtype, bytes, sensitivity) and the verdict as JSON (with --trace).
    #[arg(long, requires = "trace")]
    pub plan_json: Option<PathBuf>,
    /// Replace an existing output file that is not a blob (never one of the inputs).
    #[arg(long)]
    pub force: bool,
}

/// Refuses an output that is one of the inputs, or an existing file other than a blob.
fn check_output(a: &QuantizeArgs) -> Result<(), ToolError> {
    let mut inputs: Vec<(&'static str, &Path)> =
        vec![("checkpoint", &a.checkpoint), ("config", &a.config)];
    if let Some(n) = &a.names {
        inputs.push(("name map", n));
    }
    if let Some(t) = &a.trace {
        inputs.push(("trace", t));
    }
    refuse_input_as_output(&a.output, &inputs)?;
    if let Some(p) = &a.plan_json {
        refuse_input_as_output(p, &inputs)?;
        check_writable(p)?;
    }
    if a.output.is_file() && !a.force && !looks_like_blob(&a.output) {
        return Err(ToolError::OutputNotBlob {
            path: a.output.clone(),
        });
    }
    Ok(check_writable(&a.output)?)
}

/// Returns false (exit 1) when a plan measured on `--trace` is refused.
pub fn run(a: &QuantizeArgs) -> Result<bool, ToolError> {
    check_output(a)?;
    let spec = ModelSpec::load(&a.config)?;
    let names = a.names.as_deref().map(NameMap::load).transpose()?;
    let ckpt = Checkpoint::load_mapped(&a.checkpoint, names.as_ref())?;
    let mut plan = match a.precision {
        Some(p) => Plan::for_precision(&spec.config, p),
        None => Plan::safe(&spec.config),
    };
    if a.trace.is_none() {
        warn_unmeasured(&plan, &spec.config);
    }
    if let Some(path) = &a.trace {
        match measured_plan(a, path, &spec, &ckpt, &plan)? {
            Some(p) => plan = p,
            None => return Ok(false),
        }
    }
    let q = quantize_with(&spec, &ckpt, &plan).map_err(|e| {
        e.map_import(|e| summarised(e, &spec, &ckpt))
            .in_file(&a.checkpoint)
    })?;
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
    Ok(true)
}

/// The plan measured on the trace at `path` (auto: chosen; a fixed plan: checked), its table
/// printed and written to `--plan-json`; `None` when it is refused (printed with the tensors).
fn measured_plan(
    a: &QuantizeArgs,
    path: &Path,
    spec: &ModelSpec,
    ckpt: &Checkpoint,
    fixed: &Plan,
) -> Result<Option<Plan>, ToolError> {
    let folded = fold(spec, ckpt).map_err(|e| summarised(e, spec, ckpt).in_file(&a.checkpoint))?;
    let trace = Trace::load(path, &TraceDims::of(&spec.config))?;
    let outcome = match a.precision {
        Some(Precision::Auto) => auto_plan::choose(spec, &folded, &trace, Tolerances::default())?,
        _ => auto_plan::check_fixed(spec, &folded, &trace, Tolerances::default(), fixed)?,
    };
    print!("{}", outcome.table());
    if let Some(p) = &a.plan_json {
        let mut v = outcome.json();
        v["trace"] = json!(path.display().to_string());
        v["precision"] = match a.precision {
            Some(p) => json!(format!("{p:?}").to_lowercase()),
            None => json!("safe"),
        };
        let text = serde_json::to_string_pretty(&v).map_err(ToolError::ReportJson)?;
        write_atomic(p, text.as_bytes())?;
        println!("plan: {}", p.display());
    }
    match outcome {
        Outcome::Plan(m) => {
            println!(
                "verify on {}: PASS ({} bytes, f16 {} bytes)\n",
                path.display(),
                m.blob.len(),
                m.f16_bytes
            );
            Ok(Some(m.plan))
        }
        Outcome::Refused(r) => {
            eprintln!(
                "refused: {}{}{}",
                r.reason,
                if r.tensors.is_empty() { "" } else { ": " },
                r.tensors.join("; ")
            );
            Ok(None)
        }
    }
}

/// A plan asked for without a trace that stores tensors narrower than the safe plan is
/// written as asked, with a note on stderr naming them: nothing has measured them.
fn warn_unmeasured(plan: &Plan, c: &policy_core::Config) {
    let narrower: Vec<String> = plan
        .narrower_than_safe(c)
        .into_iter()
        .map(|id| {
            let (ours, safe) = (plan.dtype(id), Plan::safe(c).dtype(id));
            let name = |d: Option<policy_core::blob::Dtype>| d.map_or("?", |d| d.name());
            format!("{} {} (safe: {})", tensor_name(id), name(ours), name(safe))
        })
        .collect();
    if !narrower.is_empty() {
        eprintln!(
            "note: unmeasured, this plan stores {} narrower than the default safe plan; it may \
             fail verify (SAP's query/key in f16 do on heavy-tailed features): give --trace \
             TRACE to check it on a trainer trace, or leave out --precision",
            narrower.join(", ")
        );
    }
}
