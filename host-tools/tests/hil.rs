//! `policy-tools hil`: the controller firmware under QEMU against policy-core on the host.
//!
//! The sessions run on the lockstep link (`hil`'s default: the host answers in the firmware's
//! time), so every step count here is exact, whatever the machine's load; one test stays on
//! the UART to keep the path a robot's serial line takes covered.
//!
//! Needs `qemu-system-arm` and the firmware for both boards (`scripts/test.sh` installs and
//! builds them). Without them a test is skipped with a loud message, except under
//! `scripts/test.sh` or CI=true, where it fails (`common::ready`).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::cli::{text, tools};
use common::firmware::{demo_trace, firmware, BOARDS};
use common::{assert_lockstep_steps, assert_on_target_equals_host, frames_that_step, root};
use serde_json::Value;

/// Whether QEMU and the firmware for both boards are here (`common::ready`).
fn ready(test: &str) -> bool {
    let images: Vec<PathBuf> = BOARDS.iter().map(|(_, t)| firmware(t)).collect();
    common::ready(
        test,
        &images,
        "run scripts/test.sh, which installs QEMU and builds the firmware",
    )
}

fn tmp(name: &str) -> PathBuf {
    common::tmp(FOLDER, name)
}

const FOLDER: &str = "policy-tools-hil";

fn demo_blob() -> PathBuf {
    common::firmware::demo_blob(FOLDER)
}

/// Runs `hil` and returns its exit status, its JSON report and its output.
fn hil(board: &str, blob: &Path, extra: &[&str], name: &str) -> (Option<i32>, Value, String) {
    common::firmware::hil(FOLDER, board, blob, extra, name)
}

#[test]
fn demo_trace_on_both_boards_equals_the_host() {
    if !ready("demo_trace_on_both_boards_equals_the_host") {
        return;
    }
    let blob = demo_blob();
    // Both boards at once, starving each other on two cores: neither the comparison nor the
    // step count depends on the emulators' speed.
    let runs: Vec<_> = std::thread::scope(|s| {
        let runs: Vec<_> = BOARDS
            .iter()
            .map(|(board, _)| {
                let blob = &blob;
                s.spawn(move || hil(board, blob, &["--embedded"], &format!("demo-{board}")))
            })
            .collect();
        runs.into_iter().map(|r| r.join().unwrap()).collect()
    });
    // The trace's 200 frames less those after a stop action (no episode until a goal): 34.
    let expected = frames_that_step(&blob, &demo_trace(), 200);
    assert_eq!(expected, 166);
    for (code, report, out) in runs {
        assert_eq!(code, Some(0), "{out}");
        assert_eq!(report["pass"], true, "{out}");
        assert_lockstep_steps(&report, &out, expected);
        assert!(
            report["footprint"]["model"].as_u64().unwrap_or(0) > 0,
            "{out}"
        );
        assert!(
            report["stack_high_water"].as_u64().unwrap_or(0) > 0,
            "{out}"
        );
    }
}

/// The demo checkpoint at the plan `quantize --precision auto --trace` picks on the demo trace
/// (int8 GRU hidden-side matrices among others), which `scripts/test.sh` writes, and the
/// M7 firmware it builds with that blob in flash.
fn int8_plan_files() -> (PathBuf, PathBuf) {
    (
        root().join("target/demo/demo-int8.blob"),
        root().join("firmware/target/int8/thumbv7em-none-eabihf/release/navpolicy-firmware"),
    )
}

#[test]
fn the_planners_int8_plan_on_both_boards_equals_the_host() {
    let (blob, m7_firmware) = int8_plan_files();
    let needed = [blob.clone(), m7_firmware.clone(), firmware(BOARDS[1].1)];
    let hint = "run scripts/test.sh, which writes the planner's demo blob and builds its firmware";
    if !common::ready(
        "the_planners_int8_plan_on_both_boards_equals_the_host",
        &needed,
        hint,
    ) {
        return;
    }
    let bytes = policy_core::AlignedBuf::from_bytes(&std::fs::read(&blob).unwrap());
    let model = policy_core::Model::from_bytes(bytes.as_bytes()).unwrap();
    let int8 = model
        .tensor_table()
        .as_slice()
        .iter()
        .filter(|t| t.dtype == policy_core::blob::Dtype::I8Q)
        .count();
    assert!(
        int8 >= 2,
        "the planner's demo plan has {int8} int8q tensors"
    );
    // The Cortex-M int8q kernels (15-bit activations, exact integer sums: the host's AVX2
    // int8q kernel gives the same bits) on the M7 from flash and on the M55 from DDR: every
    // action and supervised command the host's.
    let m7 = m7_firmware.to_str().unwrap();
    let runs = std::thread::scope(|s| {
        let a = s.spawn(|| {
            hil(
                "mps2-an500",
                &blob,
                &["--embedded", "--firmware", m7],
                "int8-m7",
            )
        });
        let b = s.spawn(|| hil("mps3-an547", &blob, &[], "int8-m55"));
        [a.join().unwrap(), b.join().unwrap()]
    });
    let expected = frames_that_step(&blob, &demo_trace(), 200);
    for (code, report, out) in runs {
        assert_eq!(code, Some(0), "{out}");
        assert_eq!(report["pass"], true, "{out}");
        assert_lockstep_steps(&report, &out, expected);
    }
}

#[test]
fn bottleneck_path_from_the_board_memory_equals_the_host() {
    if !ready("bottleneck_path_from_the_board_memory_equals_the_host") {
        return;
    }
    // The blob through QEMU's loader into the M55's DDR, the PAP maps computed on the host.
    let blob = demo_blob();
    let (code, report, out) = hil(
        "mps3-an547",
        &blob,
        &["--bottleneck", "--steps", "60"],
        "bottleneck",
    );
    assert_eq!(code, Some(0), "{out}");
    // Every one of the 60 frames (the trace's first stop comes later): on a loaded machine
    // the UART once delivered only 29-32 of them in time.
    let expected = frames_that_step(&blob, &demo_trace(), 60);
    assert_eq!(expected, 60);
    assert_lockstep_steps(&report, &out, expected);
    assert!(out.contains("external image"), "{out}");
    assert!(out.contains("link: lockstep"), "{out}");
}

#[test]
fn corrupt_blob_is_reported_and_never_drives() {
    if !ready("corrupt_blob_is_reported_and_never_drives") {
        return;
    }
    let mut bytes = std::fs::read(demo_blob()).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    let corrupt = tmp("corrupt.blob");
    std::fs::write(&corrupt, &bytes).unwrap();
    for (board, _) in BOARDS {
        let (code, report, out) = hil(board, &corrupt, &[], &format!("corrupt-{board}"));
        assert_eq!(code, Some(2), "{out}");
        assert_eq!(report["blob_refused"], true, "{out}");
        assert_eq!(report["same_error"], true, "{out}");
        assert_eq!(report["host_code"]["name"], "ChecksumMismatch", "{out}");
        assert_eq!(report["commands"], 0, "{out}");
        assert!(out.contains("blob invalid"), "{out}");
    }
}

/// The UART path (`--link uart`, a robot's serial line): how many frames arrive in time
/// depends on how fast QEMU runs beside the other tests, so this asserts what does not: the
/// link recovers from 1 MiB of noise, at least one frame steps, and every step and supervised
/// output the firmware logged is the host's replay of the same rounds.
#[test]
fn garbage_then_a_valid_session_recovers() {
    if !ready("garbage_then_a_valid_session_recovers") {
        return;
    }
    let (code, report, out) = hil(
        "mps2-an500",
        &demo_blob(),
        &[
            "--embedded",
            "--link",
            "uart",
            "--garbage",
            "1048576",
            "--steps",
            "60",
        ],
        "garbage",
    );
    assert_eq!(code, Some(0), "{out}");
    assert!(out.contains("link: UART0"), "{out}");
    assert!(
        report["bytes_sent"].as_u64().unwrap_or(0) > 1 << 20,
        "{out}"
    );
    assert_on_target_equals_host(&report, &out, 1);
}

/// Busy threads on every core until dropped.
struct Hogs {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<u64>>,
}

impl Hogs {
    fn start() -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        let threads = (0..cores)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let mut spins = 0u64;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        spins = std::hint::black_box(spins.wrapping_add(1));
                    }
                    spins
                })
            })
            .collect();
        Hogs { stop, threads }
    }
}

impl Drop for Hogs {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// The lockstep session is a function of the trace: run once as it comes, then with every
/// core busy (a spinning thread per core) and `hil` and its QEMU at the lowest priority
/// (`nice -n 19`, where `nice` exists), the firmware writes the same poll log, byte for byte:
/// every round's bytes and polls, every step's frame, cost in instructions, stack and logits,
/// every change of the supervised output.
#[test]
fn a_lockstep_session_is_the_same_on_a_loaded_machine() {
    if !ready("a_lockstep_session_is_the_same_on_a_loaded_machine") {
        return;
    }
    let blob = demo_blob();
    let nice = Command::new("nice")
        .arg("true")
        .status()
        .is_ok_and(|s| s.success());
    let run = |name: &str, starved: bool| {
        let (json, log) = (tmp(&format!("{name}.json")), tmp(&format!("{name}.log")));
        let mut cmd = if starved && nice {
            let mut c = Command::new("nice");
            c.args(["-n", "19"]).arg(env!("CARGO_BIN_EXE_policy-tools"));
            c
        } else {
            tools()
        };
        let out = cmd
            .args([
                "hil",
                "--board",
                "mps2-an500",
                "--embedded",
                "--steps",
                "12",
            ])
            .arg(&blob)
            .arg(demo_trace())
            .arg("--json")
            .arg(&json)
            .arg("--poll-log")
            .arg(&log)
            .output()
            .unwrap();
        let text = format!(
            "{}
{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(out.status.code(), Some(0), "{name}: {text}");
        let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        (std::fs::read(&log).unwrap(), report, text)
    };
    let (calm, calm_report, calm_out) = run("calm", false);
    let (starved, starved_report, starved_out) = {
        let _hogs = Hogs::start();
        run("starved", true)
    };
    let expected = frames_that_step(&blob, &demo_trace(), 12);
    assert_lockstep_steps(&calm_report, &calm_out, expected);
    assert_lockstep_steps(&starved_report, &starved_out, expected);
    assert!(calm.len() > 1000, "{} bytes of poll log", calm.len());
    assert!(
        calm == starved,
        "the poll logs differ ({} and {} bytes, first at byte {:?})",
        calm.len(),
        starved.len(),
        calm.iter().zip(&starved).position(|(a, b)| a != b)
    );
    assert_eq!(calm_report["step_cost"], starved_report["step_cost"]);
}

#[test]
fn bench_on_both_boards_widens_every_f16_like_half() {
    if !ready("bench_on_both_boards_widens_every_f16_like_half") {
        return;
    }
    // The firmware's boot benchmark: one step under -icount, and every f16 through the
    // kernels' conversion (the FPU's VCVTB/VCVTT on both cores) against `half`'s.
    let blob = demo_blob();
    for (board, _) in BOARDS {
        let json = tmp(&format!("bench-{board}.json"));
        let out = tools()
            .args([
                "hil",
                "--board",
                board,
                "--embedded",
                "--bench",
                "1",
                "--icount",
            ])
            .arg(&blob)
            .arg(demo_trace())
            .arg("--json")
            .arg(&json)
            .output()
            .unwrap();
        let text = text(&out);
        assert_eq!(out.status.code(), Some(0), "{text}");
        let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(report["pass"], true, "{text}");
        assert_eq!(report["bench"]["steps"], 1, "{text}");
        assert!(
            report["bench"]["ns_mean"].as_u64().unwrap_or(0) > 0,
            "{text}"
        );
        assert_eq!(report["bench"]["f16_widening_mismatches"], 0, "{text}");
        // The int8 kernels on the core (M7: the DSP one; M55: Helium and the DSP one) against
        // their portable integer twin, 186 GEMV and 18 GEMM outputs each: every one the twin's bits.
        let check = &report["bench"]["int8_check"];
        let kernels = if board == "mps2-an500" { 1 } else { 2 };
        assert_eq!(check["kernels"], kernels, "{text}");
        assert_eq!(check["outputs"], 204 * kernels, "{text}");
        assert_eq!(check["mismatches"], 0, "{text}");
        assert_eq!(check["beyond_bound"], 0, "{text}");
        // The float kernels on the core (M55: Helium's scores, pooling, exp, copy, finite
        // check, sigmoid and tanh; the M7 has none) within their bounds of the exact values
        // and the scalar twins, and independent of the blocking.
        let att = &report["bench"]["attention_check"];
        let kernels = if board == "mps2-an500" { 0 } else { 7 };
        assert_eq!(att["kernels"], kernels, "{text}");
        assert_eq!(
            att["outputs"].as_u64().unwrap_or(0) > 0,
            kernels > 0,
            "{text}"
        );
        assert_eq!(att["beyond_bound"], 0, "{text}");
        assert_eq!(att["blocking_mismatches"], 0, "{text}");
        assert!(att["exp_max_ulp"].as_u64().unwrap_or(99) <= 4, "{text}");
        let gemv = &report["bench"]["gru_gemv"];
        assert_eq!(gemv["macs"], 3 * 128 * 128, "{text}");
    }
}
