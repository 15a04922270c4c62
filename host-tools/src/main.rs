use std::process::ExitCode;

use clap::{Parser, Subcommand};
use host_tools::{bench, commands, extract_cmd, hil, maps_cmd};

#[derive(Parser)]
#[command(
    name = "policy-tools",
    about = "navpolicy host tools: quantize, verify, inspect, bench, extract, maps, hil"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Fold and quantise a trainer checkpoint into the firmware blob.
    Quantize(commands::QuantizeArgs),
    /// Replay a trainer trace through policy-core and compare (exit 0 pass, 1 fail, 2 bad input).
    Verify(commands::VerifyArgs),
    /// Show a blob's config, tensors, checksum, flash and RAM needs.
    Inspect(commands::InspectArgs),
    /// Time policy-core steps against reading the weights once (JSON lines).
    Bench(bench::BenchArgs),
    /// Dense ViT features of images, written to a .safetensors file.
    Extract(extract_cmd::ExtractArgs),
    /// Time one ViT forward pass on random weights.
    BenchVit(extract_cmd::BenchVitArgs),
    /// Draw the projector's maps (PAP attention, LPR magnitudes, CAP attention) over images.
    Maps(maps_cmd::MapsArgs),
    /// Run the controller firmware under QEMU on a trace and compare with the host (exit as verify).
    Hil(hil::HilArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result: Result<bool, String> = match cli.command {
        Command::Quantize(a) => commands::quantize_cmd(&a)
            .map(|_| true)
            .map_err(|e| e.to_string()),
        Command::Verify(a) => commands::verify_cmd(&a).map_err(|e| e.to_string()),
        Command::Inspect(a) => commands::inspect_cmd(&a)
            .map(|_| true)
            .map_err(|e| e.to_string()),
        Command::Bench(a) => bench::run(&a).map(|_| true).map_err(|e| e.to_string()),
        Command::Extract(a) => extract_cmd::run(&a)
            .map(|_| true)
            .map_err(|e| e.to_string()),
        Command::BenchVit(a) => extract_cmd::run_bench(&a)
            .map(|_| true)
            .map_err(|e| e.to_string()),
        Command::Hil(a) => hil::run(&a).map_err(|e| e.to_string()),
        Command::Maps(a) => maps_cmd::run_cli(&a)
            .map(|_| true)
            .map_err(|e| e.to_string()),
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
