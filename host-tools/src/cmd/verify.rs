//! `policy-tools verify`: replays a trainer trace through the blob and prints the parity
//! table; the exit status says whether every check passed (0) or one failed (1).

use std::path::{Path, PathBuf};

use clap::Args;

use blob_files::{load_model, read_blob};
use checkpoint_import::{Checkpoint, ModelSpec};
use host_files::{check_writable, refuse_input_as_output, write_atomic};
use policy_core::{AlignedBuf, Model};
use quantize::{quantize_with, Plan};
use trace_parity::stage_bisect::{self, Bisection};
use trace_parity::verify::{self, Provenance, Tolerances};
use trace_parity::{Trace, TraceDims};

use crate::error::ToolError;

#[derive(Args, Debug)]
pub struct VerifyArgs {
    /// The firmware blob to check (from `policy-tools quantize`).
    pub blob: PathBuf,
    /// The trainer's trace of the same model (.safetensors; weights/README.md, section 3).
    pub trace: PathBuf,
    /// Also write the report as JSON, with the blob's SHA-256, the paths and the command line.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Most |logit - trainer's logit| allowed at any step.
    #[arg(long, default_value_t = Tolerances::default().logits_max_abs, value_parser = non_negative, allow_hyphen_values = true)]
    pub logits_tol: f64,
    /// Most relative L2 error of a GRU layer's hidden state allowed at any step.
    #[arg(long, default_value_t = Tolerances::default().hidden_rel_l2, value_parser = non_negative, allow_hyphen_values = true)]
    pub hidden_rel_tol: f64,
    /// Least share of steps (0..1) whose action must match the trainer's.
    #[arg(long, default_value_t = Tolerances::default().action_agreement, value_parser = share, allow_hyphen_values = true)]
    pub min_agreement: f64,
    /// Most top-2 logit margin of the trainer at a step where the actions differ (a near tie).
    #[arg(long, default_value_t = Tolerances::default().near_tie_margin, value_parser = non_negative, allow_hyphen_values = true)]
    pub near_tie: f64,
    /// The blob's trainer checkpoint: on a failed check, recompute with its f32 weights stage
    /// by stage and name the first diverging stage and the tensors to widen (with --config).
    #[arg(long, requires = "config")]
    pub checkpoint: Option<PathBuf>,
    /// The checkpoint's config.json (with --checkpoint).
    #[arg(long, requires = "checkpoint")]
    pub config: Option<PathBuf>,
}

/// A finite tolerance >= 0.
fn non_negative(s: &str) -> Result<f64, String> {
    let x: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if x.is_finite() && x >= 0.0 {
        Ok(x)
    } else {
        Err(format!("{s} is not a finite number >= 0"))
    }
}

/// A share within 0..=1.
fn share(s: &str) -> Result<f64, String> {
    let x: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if (0.0..=1.0).contains(&x) {
        Ok(x)
    } else {
        Err(format!("{s} is not a share within 0..1"))
    }
}

/// Returns whether every check passed.
pub fn run(a: &VerifyArgs) -> Result<bool, ToolError> {
    if let Some(path) = &a.json {
        refuse_input_as_output(path, &[("blob", &a.blob), ("trace", &a.trace)])?;
        check_writable(path)?;
    }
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
    let report = verify::run(&model, &trace, tolerances.clone())?;
    println!("verify {} against {}", a.blob.display(), a.trace.display());
    print!("{}", report.table());
    let bisection = match (&a.checkpoint, &a.config) {
        (Some(ckpt), Some(config)) if !report.passed() => {
            let b = bisect_against(&model, ckpt, config, &trace, &tolerances)?;
            print!("{}", b.table());
            Some(b)
        }
        (None, _) if !report.passed() => {
            println!(
                "(give --checkpoint and --config to find the first diverging stage and the tensors to widen)"
            );
            None
        }
        _ => None,
    };
    if let Some(path) = &a.json {
        let provenance = Provenance::new(&a.blob, words.as_bytes(), model.config(), &a.trace);
        let mut v = report.json_with(&provenance);
        if let Some(b) = &bisection {
            v["bisection"] = b.json();
        }
        let text = serde_json::to_string_pretty(&v).map_err(ToolError::ReportJson)?;
        write_atomic(path, text.as_bytes())?;
        println!("report: {}", path.display());
    }
    Ok(report.passed())
}

/// The stage bisection against the checkpoint's f32 weights (which must be the blob's model).
fn bisect_against(
    model: &Model<'_>,
    ckpt: &Path,
    config: &Path,
    trace: &Trace,
    tolerances: &Tolerances,
) -> Result<Bisection, ToolError> {
    let spec = ModelSpec::load(config)?;
    if spec.config != *model.config() {
        return Err(ToolError::ConfigNotOfBlob {
            path: config.to_path_buf(),
        });
    }
    let checkpoint = Checkpoint::load(ckpt)?;
    let wide =
        quantize_with(&spec, &checkpoint, &Plan::f32(&spec.config)).map_err(|e| e.in_file(ckpt))?;
    let buf = AlignedBuf::from_bytes(&wide.blob);
    let reference =
        Model::from_bytes(buf.as_bytes()).map_err(|error| ToolError::Blob { path: None, error })?;
    Ok(stage_bisect::bisect(model, &reference, trace, tolerances)?)
}
