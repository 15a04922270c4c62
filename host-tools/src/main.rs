//! `policy-tools`: the navpolicy host tools. One module per subcommand in `cmd/` (its clap
//! arguments and a `run`); the work is the library crates' (see ARCHITECTURE.md).

mod cmd;
mod error;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "policy-tools",
    version,
    about = "navpolicy host tools: checkpoint, quantize, verify, inspect, bench, extract, bench-vit, maps, hil, listen, sim, keygen, sign, drive, replay, deploy, soak"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List a trainer checkpoint's tensors and how each maps onto the contract (exit 1: misfit).
    Checkpoint(cmd::checkpoint::CheckpointArgs),
    /// Fold and quantise a trainer checkpoint into the firmware blob.
    Quantize(cmd::quantize::QuantizeArgs),
    /// Replay a trainer trace through policy-core and compare (exit 0 pass, 1 fail, 2 bad input).
    Verify(cmd::verify::VerifyArgs),
    /// Show a blob's config, tensors, checksum, flash and RAM needs.
    Inspect(cmd::inspect::InspectArgs),
    /// Time policy-core steps against reading the weights once (a table; --json: JSON lines).
    Bench(cmd::bench::BenchArgs),
    /// Dense ViT features of images, written to a .safetensors file.
    Extract(cmd::extract::ExtractArgs),
    /// Time one ViT forward pass of an encoder preset on random weights.
    BenchVit(cmd::bench_vit::BenchVitArgs),
    /// Draw the projector's maps (PAP attention, LPR magnitudes, CAP attention) over images.
    Maps(cmd::maps::MapsArgs),
    /// Closed-loop episodes in simulated worlds: SR / SPL / SCT, JSON and pictures.
    Sim(cmd::sim::SimArgs),
    #[command(flatten)]
    Signing(cmd::sign::SigningCommand),
    /// Run the controller firmware under QEMU on a trace and compare with the host (exit as verify).
    Hil(cmd::hil::HilArgs),
    /// Print a controller's uplinks from a serial port (exit 0 one decoded, 1 none, 2 bad input).
    Listen(cmd::listen::ListenArgs),
    /// The link budget per projector kind, and fresh decisions of a bottleneck stream through
    /// the controller over a lossy line, with and without parity.
    Linkbench(cmd::linkbench::LinkbenchArgs),
    /// Drive a robot's loop: navsim's plant (--sim) with the controller in-process or the firmware under QEMU (--board).
    Drive(cmd::drive::DriveArgs),
    /// Re-run policy-core on a recording's decisions and report the agreement (exit as verify).
    Replay(cmd::replay::ReplayArgs),
    /// Update the firmware's model under QEMU over the link: a signed bundle with a golden
    /// trace, each stage printed (exit 0 confirmed, 2 refused with the reason).
    Deploy(cmd::deploy::DeployArgs),
    /// The signed firmware under QEMU for minutes of sessions, link faults and two updates (exit as verify).
    Soak(cmd::soak::SoakArgs),
}

/// Exit status: 0 success, 1 a check failed (verify, checkpoint, a quantize plan refused on its
/// trace), 2 bad input (any error).
fn main() -> ExitCode {
    let cli = Cli::parse();
    let passed = |r: Result<(), String>| r.map(|()| true);
    let result: Result<bool, String> = match cli.command {
        Command::Checkpoint(a) => cmd::checkpoint::run(&a).map_err(|e| e.to_string()),
        Command::Quantize(a) => cmd::quantize::run(&a).map_err(|e| e.to_string()),
        Command::Verify(a) => cmd::verify::run(&a).map_err(|e| e.to_string()),
        Command::Inspect(a) => passed(cmd::inspect::run(&a).map_err(|e| e.to_string())),
        Command::Bench(a) => passed(cmd::bench::run(&a).map_err(|e| e.to_string())),
        Command::Extract(a) => passed(cmd::extract::run(&a).map_err(|e| e.to_string())),
        Command::BenchVit(a) => passed(cmd::bench_vit::run(&a).map_err(|e| e.to_string())),
        Command::Maps(a) => passed(cmd::maps::run(&a).map_err(|e| e.to_string())),
        Command::Sim(a) => passed(cmd::sim::run(&a).map_err(|e| e.to_string())),
        Command::Signing(c) => cmd::sign::run(&c).map_err(|e| e.to_string()),
        Command::Hil(a) => cmd::hil::run(&a).map_err(|e| e.to_string()),
        Command::Listen(a) => cmd::listen::run(&a).map_err(|e| e.to_string()),
        Command::Linkbench(a) => passed(cmd::linkbench::run(&a).map_err(|e| e.to_string())),
        Command::Drive(a) => passed(cmd::drive::run(&a).map_err(|e| e.to_string())),
        Command::Replay(a) => cmd::replay::run(&a).map_err(|e| e.to_string()),
        Command::Deploy(a) => passed(cmd::deploy::run(&a)),
        Command::Soak(a) => cmd::soak::run(&a),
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

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    use super::Cli;

    /// `--help` of every subcommand gives each argument and flag a line of its own.
    #[test]
    fn every_argument_of_every_subcommand_is_described() {
        let cli = Cli::command();
        let mut undescribed = Vec::new();
        for sub in cli.get_subcommands() {
            assert!(
                sub.get_about().is_some(),
                "{} has no description",
                sub.get_name()
            );
            for arg in sub.get_arguments() {
                if arg.get_help().is_none() && !arg.is_hide_set() {
                    undescribed.push(format!("{} {}", sub.get_name(), arg.get_id()));
                }
            }
        }
        assert!(undescribed.is_empty(), "no help line: {undescribed:?}");
    }
}
