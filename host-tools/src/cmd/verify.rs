//! `policy-tools verify`: replays a trainer trace through the blob and prints the parity
//! table; the exit status says whether every check passed (0) or one failed (1).

use std::path::PathBuf;

use clap::Args;

use crate::blob_file::{load_model, read_blob, write_atomic};
use crate::error::ToolError;
use crate::trace::{Trace, TraceDims};
use crate::verify::{self, Tolerances};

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
pub fn run(a: &VerifyArgs) -> Result<bool, ToolError> {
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
        let text = serde_json::to_string_pretty(&report.json()).map_err(ToolError::ReportJson)?;
        write_atomic(path, text.as_bytes())?;
    }
    Ok(report.passed())
}
