//! `policy-tools checkpoint`: lists a trainer checkpoint's tensors (name, shape, dtype) and the
//! contract name each maps onto; with `--config`, whether they fit it (exit 1 when not).

use std::path::PathBuf;

use clap::Args;

use checkpoint_import::checkpoint_file::StateDict;
use checkpoint_import::{checkpoint_listing, ImportError, ModelSpec, NameMap};

use crate::error::ToolError;

#[derive(Args, Debug)]
pub struct CheckpointArgs {
    /// Trainer checkpoint: .safetensors, or a PyTorch .pt/.pth/.bin (state dict, or a dict
    /// holding it under state_dict, model_state_dict or model).
    pub checkpoint: PathBuf,
    /// Map of the trainer's tensor names onto the contract (TOML; weights/names/).
    #[arg(long)]
    pub names: Option<PathBuf>,
    /// The agent's config.json: also check every tensor against it.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Returns whether the checkpoint fits the config (true without one).
pub fn run(a: &CheckpointArgs) -> Result<bool, ToolError> {
    let names = a.names.as_deref().map(NameMap::load).transpose()?;
    let spec = a.config.as_deref().map(ModelSpec::load).transpose()?;
    let sd = StateDict::read(&a.checkpoint).map_err(|e| e.in_file(&a.checkpoint))?;
    let listing = checkpoint_listing::list(sd, names.as_ref(), spec.as_ref())
        .map_err(|e| ImportError::from(e).in_file(&a.checkpoint))?;
    println!("checkpoint {}", a.checkpoint.display());
    if let Some(n) = &a.names {
        println!("names: {}", n.display());
    }
    print!("{}", listing.table());
    Ok(listing.fits.unwrap_or(true))
}
