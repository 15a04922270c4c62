//! `policy-tools hil`: the controller firmware under QEMU on a trace, against policy-core on
//! the host for the same blob and bytes (see [`crate::hil`]), with `verify`'s trainer-parity
//! report on the same trace. Exit status as `verify`: 0 pass, 1 a check failed, 2 bad input
//! (including a blob the firmware refused, which is then reported).

use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;
use policy_core::{AlignedBuf, Model};
use serde_json::{json, Value};

use crate::error::ToolError;
use blob_files::read_blob;
use hil::{self, Board, HilError, QemuConfig, SessionOptions, Transport};
use host_files::{check_writable, write_atomic};
use step_bench::Precision;
use trace_parity::verify::{self, Tolerances};
use trace_parity::{Trace, TraceDims};

#[derive(Args, Debug)]
pub struct HilArgs {
    /// The QEMU board: mps2-an500 (Cortex-M7) or mps3-an547 (Cortex-M55).
    #[arg(long, value_enum)]
    pub board: Board,
    /// The blob the firmware runs (from `policy-tools quantize`).
    #[arg(required_unless_present = "paper")]
    pub blob: Option<PathBuf>,
    /// The trainer trace whose frames are streamed to the firmware.
    #[arg(required_unless_present = "paper")]
    pub trace: Option<PathBuf>,
    /// Instead of BLOB and TRACE: a paper-size config as `bench` names it (cap_k4, pap_k4,
    /// lpr_d4, ...) with random weights and random features (`--steps`, default 3); there is
    /// no trainer to compare with, only the host.
    #[arg(long, conflicts_with_all = ["blob", "trace"])]
    pub paper: Option<String>,
    /// With `--paper`: the weights' precision (f16 everywhere, or the default int8 plan).
    #[arg(long, value_enum, default_value_t = Precision::F16, requires = "paper")]
    pub precision: Precision,
    /// Also write the report as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// The firmware ELF (default: firmware/target/<triple>/release/navpolicy-firmware).
    #[arg(long)]
    pub firmware: Option<PathBuf>,
    /// The QEMU executable to start.
    #[arg(long, default_value = "qemu-system-arm")]
    pub qemu: PathBuf,
    /// Run the blob embedded in the firmware's flash instead of placing BLOB in the board's
    /// large memory (BLOB must then be the same blob: the Hello carries its checksum).
    #[arg(long)]
    pub embedded: bool,
    /// Send each frame's projector bottleneck, computed on the host, instead of its features.
    #[arg(long)]
    pub bottleneck: bool,
    /// Only the first N steps of the trace.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Random bytes sent before the session, as a line might carry (the link must recover).
    #[arg(long, default_value_t = 0)]
    pub garbage: usize,
    /// The firmware's link. `lockstep` (the default, because a result should not depend on
    /// the machine it was measured on): the link's bytes go through semihosting FIFOs, QEMU
    /// runs with `-icount shift=0,sleep=off` and the host answers in the firmware's time, as
    /// a 921600-baud line and a host acting every 10 ms would: the session, its step count
    /// and its poll log are the same on any machine, however loaded. `uart`: UART0 on a
    /// TCP socket, as a serial line on a robot; QEMU delivers its bytes as fast as the host
    /// runs it (~25 KB/s), so which frames step can depend on the host's speed (the
    /// host-target comparison never does). `serial`: UART0 as QEMU's pseudo-terminal
    /// (`-serial pty`), opened through the serial-port code a board's /dev/ttyACM0 takes
    /// (`--baud`); timing as `uart`.
    #[arg(long, value_enum, default_value = "lockstep")]
    pub link: Transport,
    /// With `--link serial`: the rate the host sets on the port (a port that refuses it, or
    /// runs at another, is an error).
    #[arg(long, default_value_t = hil::SERIAL_BAUD)]
    pub baud: u32,
    /// With `--link serial` or `uart`: close the host's end of the line once N frames are
    /// answered, as a cable pulled out would, let the firmware run on until its poll log shows
    /// the watchdog stopping the wheels (20 s at most) and report it; the run then exits 2.
    #[arg(long)]
    pub unplug_after: Option<usize>,
    /// Run QEMU with `-icount shift=0` and report each step's emulated instruction count
    /// (always so with `--link lockstep`).
    #[arg(long)]
    pub icount: bool,
    /// Also write the firmware's poll log (firmware/src/log.rs) as it wrote it.
    #[arg(long)]
    pub poll_log: Option<PathBuf>,
    /// Instead of a session: the firmware runs this many steps over pseudo-random tokens at
    /// boot, with no link in the way, reports each one's cost and exits (use with --icount).
    #[arg(long, default_value_t = 0)]
    pub bench: u32,
    /// Tokens per feature chunk.
    #[arg(long, default_value_t = 4)]
    pub tokens_per_chunk: usize,
    /// Seconds to wait for the firmware's answer to one frame: of the firmware's time with
    /// `--link lockstep` (where the host also gives up on a firmware that asks for nothing for
    /// this long of the host's time), of the host's with `--link uart`.
    #[arg(long, default_value_t = 120)]
    pub step_timeout: u64,
    /// An obstacle enters the lidar's stop zone (0.2 m ahead) `--stop-zone-delay` ms after
    /// this frame (0-based) is sent, and stays: the report's `stop_zone` says when the
    /// supervisor stopped the wheels, and which step was running then.
    #[arg(long)]
    pub stop_zone_frame: Option<usize>,
    /// With `--stop-zone-frame`: ms after that frame is sent (the firmware's, in lockstep).
    #[arg(long, default_value_t = 60, requires = "stop_zone_frame")]
    pub stop_zone_delay: u32,
}

/// Returns whether every check passed.
pub fn run(a: &HilArgs) -> Result<bool, ToolError> {
    // Before minutes of emulation, not after them.
    if let Some(path) = &a.json {
        check_writable(path)?;
    }
    let (blob, label) = match (&a.paper, &a.blob) {
        (Some(name), _) => {
            let (_, config) = step_bench::paper_configs()
                .into_iter()
                .find(|(n, _)| n == name)
                .ok_or_else(|| HilError::NoPaperConfig { name: name.clone() })?;
            let precision = format!("{:?}", a.precision).to_lowercase();
            (
                AlignedBuf::from_bytes(&step_bench::random_blob_at(&config, a.precision, 7)?),
                format!("paper-size {name} {precision} (random weights)"),
            )
        }
        (None, Some(path)) => (read_blob(path)?, path.display().to_string()),
        (None, None) => return Err(HilError::NoBlob.into()),
    };
    let firmware = a
        .firmware
        .clone()
        .unwrap_or_else(|| a.board.default_firmware());
    let cfg = QemuConfig {
        qemu: &a.qemu,
        board: a.board,
        firmware: &firmware,
        slot_blob: (!a.embedded).then_some(blob.as_bytes()),
        icount: a.icount,
        // The benchmark runs at boot, before any link is used.
        transport: if a.bench > 0 { Transport::Uart } else { a.link },
        bench_steps: a.bench,
        baud: a.baud,
        zones: None,
    };
    let model = match Model::from_bytes(blob.as_bytes()) {
        Ok(m) => m,
        Err(error) => return refused(a, &label, &cfg, error),
    };
    if a.bench > 0 {
        return bench(a, &label, &cfg, &model);
    }
    let c = *model.config();
    let dims = TraceDims::of(&c);
    let (mut trace, trace_label) = match &a.trace {
        Some(path) => (Trace::load(path, &dims)?, path.display().to_string()),
        None => (
            hil::synthetic_trace(&c, a.steps.unwrap_or(3)),
            "random frames".to_string(),
        ),
    };
    if let Some(n) = a.steps {
        hil::truncate(&mut trace, n, &dims);
    }
    let opts = SessionOptions {
        bottleneck: a.bottleneck,
        garbage: a.garbage,
        tokens_per_chunk: a.tokens_per_chunk,
        step_timeout: Duration::from_secs(a.step_timeout),
        stop_zone: a.stop_zone_frame.map(|f| (f, a.stop_zone_delay)),
        unplug_after: a.unplug_after,
    };
    let run = hil::run_trace(&cfg, &model, &trace, &opts)?;
    if let Some(path) = &a.poll_log {
        write_atomic(path, &run.poll_log)?;
    }
    let trainer = match a.trace {
        Some(_) => Some(verify::run(&model, &trace, Tolerances::default())?),
        None => None,
    };
    println!("hil {label} on {} against {trace_label}", a.board.machine());
    for line in run.console.lines().filter(|l| hil::is_boot_line(l)) {
        println!("firmware: {line}");
    }
    print!("{}", run.report.table());
    println!(
        "session: {} ms of the firmware's time in {:.1} s of the host's ({:?} link)",
        run.report.rounds_replayed(),
        run.wall.as_secs_f64(),
        cfg.transport
    );
    if let Some(t) = &trainer {
        println!("\n== trainer parity of policy-core on the host (verify)");
        print!("{}", t.table());
    }
    let pass = run.report.passed() && trainer.as_ref().is_none_or(|t| t.passed());
    if let Some(u) = &run.unplug {
        println!("unplugged after {} frames: {}", u.frames, u.verdict());
    }
    println!("\nhil: {}", if pass { "PASS" } else { "FAIL" });
    if let Some(path) = &a.json {
        let mut j = run.report.json();
        j["trainer_parity"] = trainer.as_ref().map_or(Value::Null, |t| t.json());
        j["link"] = json!(format!("{:?}", cfg.transport).to_lowercase());
        j["session_wall_seconds"] = json!(run.wall.as_secs_f64());
        j["pass"] = json!(pass);
        j["unplug"] = run.unplug.as_ref().map_or(Value::Null, |u| u.json());
        write_json(path, &j)?;
    }
    if let Some(u) = run.unplug {
        return Err(HilError::Unplugged {
            frame: u.frames,
            name: u.name.clone(),
            verdict: u.verdict(),
        }
        .into());
    }
    Ok(pass)
}

/// `--bench`: the firmware's own step benchmark at boot.
fn bench(
    a: &HilArgs,
    label: &str,
    cfg: &QemuConfig<'_>,
    model: &Model<'_>,
) -> Result<bool, ToolError> {
    let timeout = Duration::from_secs(a.step_timeout * u64::from(a.bench));
    let run = hil::bench(cfg, timeout)?;
    println!("hil --bench {label} on {}", a.board.machine());
    for line in run
        .console
        .lines()
        .filter(|l| hil::is_boot_line(l) || l.starts_with("bench"))
    {
        println!("firmware: {line}");
    }
    let unit = if a.icount {
        "emulated instructions (QEMU -icount shift=0; not cycles)"
    } else {
        "ns of emulated time (host-speed dependent; use --icount)"
    };
    println!(
        "unit of ns_*: {unit}; model checksum {:#010x}",
        model.checksum()
    );
    let ok = run.passed();
    println!("hil --bench: {}", if ok { "PASS" } else { "FAIL" });
    if let Some(path) = &a.json {
        write_json(
            path,
            &json!({"board": a.board.machine(), "blob": label,
                    "footprint": hil::footprint(&run.console),
                    "bench": run.summary, "icount": a.icount, "pass": ok}),
        )?;
    }
    Ok(ok)
}

/// A blob the host refuses: the firmware's refusal is reported, then exit 2 (bad input), or
/// 1 if the firmware did not refuse it the same way or commanded anything.
fn refused(
    a: &HilArgs,
    label: &str,
    cfg: &QemuConfig<'_>,
    error: policy_core::BlobError,
) -> Result<bool, ToolError> {
    if a.embedded {
        return Err(HilError::RefusedEmbedded {
            label: label.to_string(),
            error,
        }
        .into());
    }
    let r = hil::refusal(cfg, &error)?;
    print!("{}", r.table(label));
    if let Some(path) = &a.json {
        write_json(path, &r.json())?;
    }
    if !r.passed() {
        return Ok(false);
    }
    Err(ToolError::Blob {
        path: a.blob.clone(),
        error,
    })
}

fn write_json(path: &Path, j: &Value) -> Result<(), ToolError> {
    let text = serde_json::to_string_pretty(j).map_err(ToolError::ReportJson)?;
    Ok(write_atomic(path, text.as_bytes())?)
}
