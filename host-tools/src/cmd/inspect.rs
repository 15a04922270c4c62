//! `policy-tools inspect`: prints what a blob holds and what it needs on the controller.

use std::path::PathBuf;

use clap::Args;

use blob_files::{inspect, load_model, read_blob};

use crate::error::ToolError;

#[derive(Args, Debug)]
pub struct InspectArgs {
    /// The firmware blob (from `policy-tools quantize`).
    pub blob: PathBuf,
}

pub fn run(a: &InspectArgs) -> Result<(), ToolError> {
    let words = read_blob(&a.blob)?;
    let model = load_model(&words, &a.blob)?;
    print!("{}", inspect::report(&model));
    Ok(())
}
