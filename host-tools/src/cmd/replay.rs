//! `policy-tools replay REC.mcap --blob B.blob`: a recording's decisions re-run through
//! policy-core (the `recording` crate's `replay`), and the agreement with what the controller
//! decided. Exit 0: at least `--min-agreement` percent agree; 1: fewer; 2: bad input (a
//! recording cut short, another blob's recording, one without decisions).

use std::error::Error;
use std::path::PathBuf;

use clap::Args;
use policy_core::{AlignedBuf, Model};

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// The recording (`drive --record`, `sim --record`).
    pub recording: PathBuf,
    /// The blob the recording ran (its SHA-256 must match the recording's).
    #[arg(long)]
    pub blob: PathBuf,
    /// The agreement (percent of decisions) below which the replay fails (exit 1).
    #[arg(long, default_value_t = 100.0)]
    pub min_agreement: f64,
}

pub fn run(a: &ReplayArgs) -> Result<bool, Box<dyn Error>> {
    let bytes = std::fs::read(&a.blob).map_err(|e| format!("{}: {e}", a.blob.display()))?;
    let blob = AlignedBuf::from_bytes(&bytes);
    let model =
        Model::from_bytes(blob.as_bytes()).map_err(|e| format!("{}: {e}", a.blob.display()))?;
    let r = recording::replay(&a.recording, &model)?;
    if r.decisions == 0 {
        return Err(format!(
            "{}: no decisions recorded ({})",
            a.recording.display(),
            r.source
        )
        .into());
    }
    println!(
        "{}: {}, {} episodes, {} decisions: {} agree ({:.2}%), max |logit difference| {:.3e}",
        a.recording.display(),
        r.source,
        r.episodes,
        r.decisions,
        r.agreed,
        r.agreement(),
        r.max_logit_diff
    );
    if let Some((episode, index, recorded, replayed)) = r.first_disagreement {
        println!(
            "first disagreement: episode {episode}, decision {index}: recorded action {recorded}, replayed {replayed}"
        );
    }
    Ok(r.agreement() >= a.min_agreement)
}
