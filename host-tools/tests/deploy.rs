//! `policy-tools deploy` against the signed firmware under QEMU (mps2-an500; issue 26, wire
//! schema 8): a good update confirmed and then a rollback refused in the same run (the
//! controller speaks for the new model after the first, and its goal still starts an episode
//! after the refusal), and an update whose golden trace fails refused with the old model still
//! driving. The firmware is `scripts/test.sh`'s signed build (the test key pair, the demo blob
//! signed with it); the new models are random blobs of the demo's shape.

mod common;

use std::path::PathBuf;
use std::sync::Mutex;

use common::cli::{run, tools};
use common::{ready, root, tmp};
use policy_core::Model;
use test_support::{random_blob, Init};

/// One QEMU at a time (the machine is shared).
static ONE_QEMU: Mutex<()> = Mutex::new(());

fn signed_dir() -> PathBuf {
    root().join("target/signed")
}

fn firmware() -> PathBuf {
    root().join("firmware/target/signed/thumbv7em-none-eabihf/release/navpolicy-firmware")
}

fn demo() -> PathBuf {
    root().join("target/demo/demo.blob")
}

fn setup(test: &str) -> bool {
    ready(
        test,
        &[
            firmware(),
            demo(),
            signed_dir().join("test.key"),
            signed_dir().join("demo.blob.sig"),
        ],
        "scripts/test.sh builds the signed firmware and signs the demo blob",
    )
}

/// A random blob of the demo's shape (the buffers the firmware carved for the demo hold it);
/// only the old model needs a detached signature, the update's is over its metadata.
fn new_blob(seed: u64) -> PathBuf {
    let demo = std::fs::read(demo()).unwrap();
    let buf = policy_core::AlignedBuf::from_bytes(&demo);
    let config = *Model::from_bytes(buf.as_bytes()).unwrap().config();
    let init = Init {
        f16_gain: 2.0,
        f32_bound: Some(0.5),
        stop_bias: -2.0,
    };
    let path = tmp("deploy", &format!("new{seed}.blob"));
    std::fs::write(&path, random_blob(&config, seed, &init)).unwrap();
    path
}

/// The demo blob and its signature, where deploy looks for them (OLD and OLD.sig).
fn old_blob() -> PathBuf {
    let path = tmp("deploy", "demo.blob");
    std::fs::copy(demo(), &path).unwrap();
    std::fs::copy(
        signed_dir().join("demo.blob.sig"),
        tmp("deploy", "demo.blob.sig"),
    )
    .unwrap();
    path
}

fn deploy(blobs: &[PathBuf], extra: &[&str]) -> (Option<i32>, String, String) {
    let _one = ONE_QEMU.lock().unwrap_or_else(|e| e.into_inner());
    let mut cmd = tools();
    cmd.args(["deploy", "--board", "mps2-an500"])
        .args(blobs)
        .arg("--key")
        .arg(signed_dir().join("test.key"))
        .arg("--old")
        .arg(old_blob())
        .arg("--firmware")
        .arg(firmware())
        .args(["--timeout", "240"])
        .args(extra);
    run(&mut cmd)
}

#[test]
fn a_good_update_is_confirmed_and_a_rollback_after_it_refused() {
    if !setup("deploy") {
        return;
    }
    let (a, b) = (new_blob(101), new_blob(102));
    let (code, out, err) = deploy(&[a, b], &["--counter", "2", "--counter", "1"]);
    let all = format!("{out}\n{err}");
    assert_eq!(code, Some(2), "{all}");
    for line in [
        "update 0 ",
        "receiving: 0 of",
        "verified",
        "golden trace passed",
        "confirmed: security counter 2",
        "update 0 confirmed: security counter 2",
        "(session opened) and refuses",
        "(model mismatch)",
        "update 1 refused: security counter below the installed one (rollback) (detail 1)",
        "keeps driving",
    ] {
        assert!(all.contains(line), "no {line:?} in:\n{all}");
    }
}

#[test]
fn a_failing_golden_trace_is_refused_and_the_old_model_keeps_driving() {
    if !setup("deploy") {
        return;
    }
    let a = new_blob(103);
    let other = new_blob(104);
    let other = other.to_str().unwrap().to_string();
    let (code, out, err) = deploy(&[a], &["--golden-from", &other]);
    let all = format!("{out}\n{err}");
    assert_eq!(code, Some(2), "{all}");
    assert!(all.contains("verified"), "{all}");
    assert!(!all.contains("golden trace passed"), "{all}");
    assert!(
        all.contains("update 0 refused: golden trace: an action differs")
            || all.contains("update 0 refused: golden trace: a logit outside the tolerance"),
        "{all}"
    );
    assert!(all.contains("keeps driving"), "{all}");
}
