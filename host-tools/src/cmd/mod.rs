//! The `policy-tools` subcommands, one module each, named for it: its clap arguments and a
//! `run` that does the command and prints what it did. The work itself lives in the library
//! crates they call (`checkpoint-import`, `quantize`, `trace-parity`, `blob-files`,
//! `step-bench`, `vit`, `attention-maps`, `sim-camera`, `hil`, `recording`).

/// A count that must be at least 1 (`--steps`, `--iters`, ...).
pub fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        Ok(_) => Err("must be at least 1".into()),
        Err(e) => Err(e.to_string()),
    }
}

pub mod bench;
pub mod bench_vit;
pub mod checkpoint;
pub mod deploy;
pub mod drive;
pub mod drive_images;
pub mod drive_pipeline;
pub mod drive_vit;
pub mod extract;
pub mod hil;
pub mod inspect;
pub mod linkbench;
pub mod listen;
pub mod maps;
pub mod quantize;
pub mod replay;
pub mod sign;
pub mod sim;
pub mod soak;
pub mod verify;
