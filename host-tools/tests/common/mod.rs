//! What the QEMU test files share: the repository root, the check that QEMU and the firmware
//! images are there (skip loudly, or fail under CI=true), and a per-process temp folder.

#![allow(dead_code)] // each test file uses its own part

use std::path::{Path, PathBuf};
use std::process::Command;

pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Whether QEMU and every file of `needed` are here; if not, skips loudly, or fails under
/// CI=true (CI must run these tests). `hint` says what makes the missing files.
pub fn ready(test: &str, needed: &[PathBuf], hint: &str) -> bool {
    let qemu = Command::new("qemu-system-arm")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    let missing: Vec<String> = needed
        .iter()
        .filter(|p| !p.is_file())
        .map(|p| p.display().to_string())
        .chain((!qemu).then(|| "qemu-system-arm".to_string()))
        .collect();
    if missing.is_empty() {
        return true;
    }
    let msg = format!("{test}: missing {} ({hint})", missing.join(", "));
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("{msg}");
    }
    eprintln!("\n!!!!!!!! SKIPPED: {msg} !!!!!!!!\n");
    false
}

/// `name` in this test process's own folder under the temp directory.
pub fn tmp(folder: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("{folder}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}
