//! Firmware built with `signed-blobs` (mps2-an500 only, as `scripts/test.sh` builds it with a
//! test key in `target/signed/`): a correctly signed blob boots and steps like the host (a
//! lockstep `hil` session: exactly the frames the trace implies, every one the host's); a
//! flipped byte in the blob, a valid signature over another blob and a truncated signature
//! are each refused at boot: a `signature refused` line, a `Fault::ModelInvalid` with the
//! signature's code on the link, no command, QEMU's exit status 3.
//!
//! Without QEMU or the signed firmware a test is skipped with a loud message, except under
//! `scripts/test.sh` or CI=true, where it fails (`common::ready`).

mod common;

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use blob_files::signing::{read_secret_key, sign_blob};
use checkpoint_import::model_config::ModelSpec;
use checkpoint_import::trainer_checkpoint::Checkpoint;
use common::{assert_lockstep_steps, frames_that_step, root};
use firmware_bridge::host::UplinkReader;
use firmware_bridge::wire::{blob_error_name, FaultCode, Uplink, SIGNATURE_REFUSED};
use hil::{slot_image, Board, Transport};
use serde_json::Value;

const BOARD: Board = Board::Mps2An500;
/// What the firmware's `signature::EXIT_REFUSED` makes QEMU exit with.
const EXIT_REFUSED: i32 = 3;

fn firmware() -> PathBuf {
    root()
        .join("firmware/target/signed")
        .join(BOARD.target_triple())
        .join("release/navpolicy-firmware")
}

/// The blob embedded in the signed firmware, its signature and the test key pair.
fn demo_blob() -> PathBuf {
    root().join("target/demo/demo.blob")
}

fn signed_dir() -> PathBuf {
    root().join("target/signed")
}

/// The bytes of the embedded blob and of its signature.
fn demo_blob_and_signature() -> (Vec<u8>, Vec<u8>) {
    let sig = std::fs::read(signed_dir().join("demo.blob.sig")).unwrap();
    (std::fs::read(demo_blob()).unwrap(), sig)
}

fn ready(test: &str) -> bool {
    let needed = [
        firmware(),
        demo_blob(),
        signed_dir().join("demo.blob.sig"),
        signed_dir().join("test.key"),
    ];
    common::ready(
        test,
        &needed,
        "run scripts/test.sh, which builds the signed firmware",
    )
}

fn tmp(name: &str) -> PathBuf {
    common::tmp("policy-tools-hil-signed", name)
}

/// One emulator at a time (see hil.rs: two starve each other on a 2-core machine).
static ONE_QEMU: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// What one boot did: QEMU's exit status (`None`: still running at the deadline, killed),
/// its console, and every uplink the firmware sent.
struct Boot {
    status: Option<i32>,
    console: String,
    uplinks: Vec<Uplink>,
}

/// Boots the signed firmware with `payload` (a blob and its signature) in the board's blob
/// memory, the link's uplink captured to a file, for at most `timeout`.
fn boot(payload: &[u8], name: &str, timeout: Duration) -> Boot {
    let _one = ONE_QEMU.lock().unwrap_or_else(|e| e.into_inner());
    let (image, link) = (tmp(&format!("{name}.img")), tmp(&format!("{name}.link")));
    std::fs::write(&image, slot_image(payload, 0, Transport::Uart)).unwrap();
    let mut child = Command::new("qemu-system-arm")
        .args(["-M", BOARD.machine(), "-nographic", "-monitor", "none"])
        .args(["-semihosting-config", "enable=on,target=native"])
        .arg("-serial")
        .arg(format!("file:{}", link.display()))
        .args(["-serial", "null", "-kernel"])
        .arg(firmware())
        .arg("-device")
        .arg(format!(
            "loader,file={},addr={:#x}",
            image.display(),
            BOARD.blob_slot().0
        ))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + timeout;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s.code();
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            break None;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = child.wait_with_output().unwrap();
    let console = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&link).unwrap_or_default();
    let uplinks = UplinkReader::new()
        .read(&bytes)
        .into_iter()
        .filter_map(|p| p.ok().map(|(_, m)| m))
        .collect();
    Boot {
        status,
        console,
        uplinks,
    }
}

/// The boot refused the blob's signature with `code`, and never ran the policy.
fn assert_refused(b: &Boot, code: u8, what: &str) {
    let why = format!("{what}\n{}", b.console);
    assert_eq!(b.status, Some(EXIT_REFUSED), "{why}");
    assert!(b.console.contains("signature refused"), "{why}");
    assert!(!b.console.contains("blob ok"), "the blob was parsed: {why}");
    let reported: Vec<(u8, u32)> = b
        .uplinks
        .iter()
        .filter_map(|m| match m {
            Uplink::Fault(FaultCode::ModelInvalid { code, detail }) => Some((*code, *detail)),
            _ => None,
        })
        .collect();
    assert_eq!(
        reported.first().map(|r| r.0),
        Some(code),
        "{what}: reported {reported:?} ({})",
        blob_error_name(code)
    );
    let commands = b
        .uplinks
        .iter()
        .filter(|m| matches!(m, Uplink::Command(_)))
        .count();
    assert_eq!(commands, 0, "{why}");
}

fn signed_payload(blob: &[u8], sig: &[u8]) -> Vec<u8> {
    let mut p = blob.to_vec();
    p.extend_from_slice(sig);
    p
}

#[test]
fn a_correctly_signed_blob_boots_and_steps() {
    if !ready("a_correctly_signed_blob_boots_and_steps") {
        return;
    }
    // The embedded blob with its build-time signature, through a whole hil session.
    let json = tmp("signed.json");
    let out = {
        let _one = ONE_QEMU.lock().unwrap_or_else(|e| e.into_inner());
        Command::new(env!("CARGO_BIN_EXE_policy-tools"))
            .args([
                "hil",
                "--board",
                BOARD.machine(),
                "--embedded",
                "--steps",
                "40",
            ])
            .arg("--firmware")
            .arg(firmware())
            .arg(demo_blob())
            .arg(root().join("weights/fixtures/demo/trace.safetensors"))
            .arg("--json")
            .arg(&json)
            .output()
            .unwrap()
    };
    let shown = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // 0: every check passed (1 would be a failed comparison, not a pass).
    assert_eq!(out.status.code(), Some(0), "{shown}");
    assert!(shown.contains("signature ok"), "{shown}");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["pass"], true, "{shown}");
    let trace = root().join("weights/fixtures/demo/trace.safetensors");
    let expected = frames_that_step(&demo_blob(), &trace, 40);
    assert_lockstep_steps(&report, &shown, expected);

    // The same blob and signature from the board's memory: verified, parsed, ready to drive.
    let (blob, sig) = demo_blob_and_signature();
    let b = boot(
        &signed_payload(&blob, &sig),
        "good",
        Duration::from_secs(20),
    );
    assert_eq!(b.status, None, "exited: {}", b.console);
    for line in ["signature ok", "blob ok", "ready"] {
        assert!(b.console.contains(line), "no {line:?}: {}", b.console);
    }
}

#[test]
fn a_flipped_byte_anywhere_in_the_blob_is_refused() {
    if !ready("a_flipped_byte_anywhere_in_the_blob_is_refused") {
        return;
    }
    let (blob, sig) = demo_blob_and_signature();
    // The config record, a weight in the middle, the last byte (padding).
    for at in [30, blob.len() / 2, blob.len() - 1] {
        let mut flipped = blob.clone();
        flipped[at] ^= 0x01;
        let b = boot(
            &signed_payload(&flipped, &sig),
            &format!("flip-{at}"),
            Duration::from_secs(60),
        );
        assert_refused(&b, SIGNATURE_REFUSED + 2, &format!("byte {at} flipped"));
    }
}

#[test]
fn a_valid_signature_over_another_blob_is_refused() {
    if !ready("a_valid_signature_over_another_blob_is_refused") {
        return;
    }
    let dir = root().join("weights/fixtures/lpr_d4");
    let spec = ModelSpec::load(&dir.join("config.json")).unwrap();
    let ckpt = Checkpoint::load(&dir.join("checkpoint.safetensors")).unwrap();
    let other = quantize::quantize(&spec, &ckpt).unwrap().blob;
    let key = read_secret_key(&signed_dir().join("test.key")).unwrap();
    let other_sig = sign_blob(&other, &key);
    let blob = std::fs::read(demo_blob()).unwrap();
    assert_ne!(other, blob);
    let b = boot(
        &signed_payload(&blob, &other_sig),
        "other",
        Duration::from_secs(60),
    );
    assert_refused(&b, SIGNATURE_REFUSED + 2, "another blob's signature");
}

#[test]
fn a_truncated_signature_is_refused() {
    if !ready("a_truncated_signature_is_refused") {
        return;
    }
    let (blob, sig) = demo_blob_and_signature();
    for keep in [63, 0] {
        let b = boot(
            &signed_payload(&blob, &sig[..keep]),
            &format!("truncated-{keep}"),
            Duration::from_secs(60),
        );
        assert_refused(&b, SIGNATURE_REFUSED, &format!("{keep}-byte signature"));
        let detail = b.uplinks.iter().find_map(|m| match m {
            Uplink::Fault(FaultCode::ModelInvalid { detail, .. }) => Some(*detail),
            _ => None,
        });
        assert_eq!(detail, Some(keep as u32), "{}", b.console);
    }
}
