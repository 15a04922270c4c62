//! What the QEMU test files share: the firmware images `scripts/test.sh` builds, the demo blob
//! quantised as it does for the firmware's flash, the demo trace, and one `hil` run.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

use super::cli::{fixture, quantize_fixture, stderr, text, tools};
use super::{root, tmp};

/// The boards and their targets, as `scripts/test.sh` builds the firmware.
pub const BOARDS: [(&str, &str); 2] = [
    ("mps2-an500", "thumbv7em-none-eabihf"),
    ("mps3-an547", "thumbv8m.main-none-eabihf"),
];

/// The firmware for `triple` as `scripts/test.sh` builds it.
pub fn firmware(triple: &str) -> PathBuf {
    root()
        .join("firmware/target")
        .join(triple)
        .join("release/navpolicy-firmware")
}

/// The demo blob in the test file's temp `folder`, quantised as `scripts/test.sh` does for the
/// firmware's flash (once per process).
pub fn demo_blob(folder: &str) -> PathBuf {
    fixture_blob(folder, "demo")
}

/// The blob of `weights/fixtures/<name>` in the test file's temp `folder`, quantised from its
/// checkpoint and config (once per process; tests racing for it each write their own and
/// rename).
pub fn fixture_blob(folder: &str, name: &str) -> PathBuf {
    let path = tmp(folder, &format!("{name}.blob"));
    if !path.is_file() {
        let own = tmp(
            folder,
            &format!("{name}.blob.{:?}", std::thread::current().id()),
        );
        let q = quantize_fixture(&fixture(name))
            .arg("-o")
            .arg(&own)
            .output()
            .unwrap();
        assert!(q.status.success(), "{}", stderr(&q));
        let _ = std::fs::rename(&own, &path);
    }
    path
}

pub fn demo_trace() -> PathBuf {
    root().join("weights/fixtures/demo/trace.safetensors")
}

/// `hil --board BOARD BLOB <demo trace> --json <folder>/NAME.json EXTRA...`.
pub fn hil_cmd(folder: &str, board: &str, blob: &Path, extra: &[&str], name: &str) -> Command {
    let mut c = tools();
    c.args(["hil", "--board", board])
        .arg(blob)
        .arg(demo_trace())
        .arg("--json")
        .arg(tmp(folder, &format!("{name}.json")))
        .args(extra);
    c
}

/// Runs [`hil_cmd`]: its exit status, its JSON report (null if none was written) and its
/// stdout and stderr.
pub fn hil(
    folder: &str,
    board: &str,
    blob: &Path,
    extra: &[&str],
    name: &str,
) -> (Option<i32>, Value, String) {
    let json = tmp(folder, &format!("{name}.json"));
    let _ = std::fs::remove_file(&json);
    let out = hil_cmd(folder, board, blob, extra, name).output().unwrap();
    let report = std::fs::read_to_string(&json)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    (out.status.code(), report, text(&out))
}
