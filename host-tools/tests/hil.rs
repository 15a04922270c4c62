//! `policy-tools hil`: the controller firmware under QEMU against policy-core on the host.
//!
//! Needs `qemu-system-arm` and the firmware for both boards (`scripts/test.sh` installs and
//! builds them). Without them a test is skipped with a loud message, except under CI=true,
//! where it fails: CI must run them.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::root;
use serde_json::Value;

const BOARDS: [(&str, &str); 2] = [
    ("mps2-an500", "thumbv7em-none-eabihf"),
    ("mps3-an547", "thumbv8m.main-none-eabihf"),
];

fn firmware(triple: &str) -> PathBuf {
    root()
        .join("firmware/target")
        .join(triple)
        .join("release/navpolicy-firmware")
}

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
    common::tmp("policy-tools-hil", name)
}

/// The demo blob, quantised as `scripts/test.sh` does for the firmware's flash.
fn demo_blob() -> PathBuf {
    let path = tmp("demo.blob");
    if !path.is_file() {
        let demo = root().join("weights/fixtures/demo");
        let q = Command::new(env!("CARGO_BIN_EXE_policy-tools"))
            .arg("quantize")
            .arg(demo.join("checkpoint.safetensors"))
            .arg("--config")
            .arg(demo.join("config.json"))
            .arg("-o")
            .arg(tmp(&format!("demo.blob.{:?}", std::thread::current().id())))
            .output()
            .unwrap();
        assert!(q.status.success(), "{}", String::from_utf8_lossy(&q.stderr));
        let _ = std::fs::rename(
            tmp(&format!("demo.blob.{:?}", std::thread::current().id())),
            &path,
        );
    }
    path
}

fn demo_trace() -> PathBuf {
    root().join("weights/fixtures/demo/trace.safetensors")
}

/// Runs `hil` and returns its exit status, its JSON report and its stdout.
fn hil(board: &str, blob: &Path, extra: &[&str], name: &str) -> (Option<i32>, Value, String) {
    let json = tmp(&format!("{name}.json"));
    let out = Command::new(env!("CARGO_BIN_EXE_policy-tools"))
        .args(["hil", "--board", board])
        .arg(blob)
        .arg(demo_trace())
        .arg("--json")
        .arg(&json)
        .args(extra)
        .output()
        .unwrap();
    let stdout = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let report = std::fs::read_to_string(&json)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    (out.status.code(), report, stdout)
}

/// Every step the firmware took is the host's, and so is every supervised output it gave:
/// the replay recomputes the firmware's own rounds (its bytes, polls and milliseconds, from
/// its poll log), so nothing here depends on how fast QEMU ran.
fn assert_on_target_equals_host(report: &Value, out: &str, min_steps: u64) {
    let host = report["host_steps"].as_u64().unwrap_or(0);
    assert!(host >= min_steps, "only {host} steps compared\n{out}");
    assert_eq!(report["target_steps"], report["host_steps"], "{out}");
    assert_eq!(report["actions_equal"].as_u64(), Some(host), "{out}");
    assert_eq!(report["commands_equal"].as_u64(), Some(host), "{out}");
    assert_eq!(report["frame_mismatches"], serde_json::json!([]), "{out}");
    let changes = &report["supervised_changes"];
    let target = changes["target"].as_u64().unwrap_or(0);
    // Each step ramps the wheels over tens of rounds: far more changes than steps.
    assert!(target > host, "only {target} supervised changes\n{out}");
    assert_eq!(changes["host"].as_u64(), Some(target), "{out}");
    assert_eq!(changes["equal"].as_u64(), Some(target), "{out}");
    assert_eq!(report["unanswered"], serde_json::json!([]), "{out}");
    assert_eq!(report["on_target_pass"], true, "{out}");
}

#[test]
fn demo_trace_on_both_boards_equals_the_host() {
    if !ready("demo_trace_on_both_boards_equals_the_host") {
        return;
    }
    let blob = demo_blob();
    // Both boards at once: the comparison does not depend on the emulators' speed.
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
    for (code, report, out) in runs {
        assert_eq!(code, Some(0), "{out}");
        assert_eq!(report["pass"], true, "{out}");
        // The trace's 200 frames, less the 34 after a stop action (no episode until a goal).
        assert_on_target_equals_host(&report, &out, 166);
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

#[test]
fn bottleneck_path_from_the_board_memory_equals_the_host() {
    if !ready("bottleneck_path_from_the_board_memory_equals_the_host") {
        return;
    }
    // The blob through QEMU's loader into the M55's DDR, the PAP maps computed on the host.
    let (code, report, out) = hil(
        "mps3-an547",
        &demo_blob(),
        &["--bottleneck", "--steps", "60"],
        "bottleneck",
    );
    assert_eq!(code, Some(0), "{out}");
    assert_on_target_equals_host(&report, &out, 40);
    assert!(out.contains("external image"), "{out}");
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

#[test]
fn garbage_then_a_valid_session_recovers() {
    if !ready("garbage_then_a_valid_session_recovers") {
        return;
    }
    let (code, report, out) = hil(
        "mps2-an500",
        &demo_blob(),
        &["--embedded", "--garbage", "1048576", "--steps", "60"],
        "garbage",
    );
    assert_eq!(code, Some(0), "{out}");
    assert!(
        report["bytes_sent"].as_u64().unwrap_or(0) > 1 << 20,
        "{out}"
    );
    assert_on_target_equals_host(&report, &out, 40);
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
        let out = Command::new(env!("CARGO_BIN_EXE_policy-tools"))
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
        let text = format!(
            "{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(out.status.code(), Some(0), "{text}");
        let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(report["pass"], true, "{text}");
        assert_eq!(report["bench"]["steps"], 1, "{text}");
        assert!(
            report["bench"]["ns_mean"].as_u64().unwrap_or(0) > 0,
            "{text}"
        );
        assert_eq!(report["bench"]["f16_widening_mismatches"], 0, "{text}");
    }
}
