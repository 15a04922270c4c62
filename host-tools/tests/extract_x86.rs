//! `policy-tools extract` of this build against the features an x86-64 build wrote (issue 28,
//! item 4): each ViT family's tiny fixture of weights/vit/ (checked against PyTorch by
//! vit/tests/vit_parity.rs) on the committed camera frame, as vit/reference/make_extract_x86.sh
//! wrote them into weights/vit/extract_x86/. Under qemu-aarch64 (scripts/aarch64.sh) this is the
//! aarch64 binary (candle's NEON matmuls) against x86's AVX2 one, in the tolerances vit_parity.rs
//! holds candle to; on x86 it checks that the committed files are still what `extract` writes.

mod common;

use std::path::PathBuf;
use std::sync::Mutex;

use candle_core::{DType, Device, Tensor};
use common::cli::{extract_cmd, repo, stderr};

/// vit_parity.rs's: candle's f32 tokens within 1e-4 of PyTorch's, half precision within 5e-2.
const F32_TOLERANCE: f32 = 1e-4;
const HALF_TOLERANCE: f32 = 5e-2;

/// One case at a time: under qemu-user a fork while another test thread is inside candle's
/// safetensors mmap left the child hung before its exec (seen on qemu 7.2: the emulator's own
/// lock copied held), so spawning and loading never overlap in this process.
static ONE: Mutex<()> = Mutex::new(());

fn max_abs(a: &Tensor, b: &Tensor) -> f32 {
    let (a, b) = (
        a.to_dtype(DType::F32).unwrap(),
        b.to_dtype(DType::F32).unwrap(),
    );
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar()
        .unwrap()
}

/// `extract` of fixture `case` with `encoder` (in half precision mode when `half`) equals the
/// x86 features of the same run, tensor by tensor, within `tolerance`.
fn matches_x86(case: &str, encoder: &str, half: bool) {
    let _one = ONE.lock().unwrap_or_else(|e| e.into_inner());
    let vit = |name: String| repo("weights/vit").join(name);
    let name = if half {
        format!("{case}_half")
    } else {
        case.to_string()
    };
    let out: PathBuf = std::env::temp_dir().join(format!(
        "extract_x86-{}-{name}.safetensors",
        std::process::id()
    ));
    let mut cmd = extract_cmd(
        encoder,
        Some(&vit(format!("{case}_config.json"))),
        &vit(format!("{case}.safetensors")),
        &vit("camera_160x120.png".into()),
        &out,
    );
    if half {
        cmd.arg("--half");
    }
    let o = cmd.output().unwrap();
    assert!(o.status.success(), "{case}: {}", stderr(&o));
    let ours = candle_core::safetensors::load(&out, &Device::Cpu).unwrap();
    let x86 = candle_core::safetensors::load(
        vit(format!("extract_x86/{name}.safetensors")),
        &Device::Cpu,
    )
    .unwrap();
    std::fs::remove_file(&out).ok();
    let tolerance = if half { HALF_TOLERANCE } else { F32_TOLERANCE };
    for key in ["features", "summary"] {
        let (a, b) = (&ours[key], &x86[key]);
        assert_eq!(a.dims(), b.dims(), "{name}/{key}: shapes");
        assert_eq!(a.dtype(), b.dtype(), "{name}/{key}: dtypes");
        // A reference of zeros would match anything near zero: these tokens are of order 1.
        let scale = max_abs(b, &b.zeros_like().unwrap());
        assert!(
            scale > 0.1,
            "{name}/{key}: the reference is degenerate ({scale:e})"
        );
        let err = max_abs(a, b);
        eprintln!("{name}/{key}: max abs error against x86 {err:.3e} (scale {scale:.2})");
        assert!(err < tolerance, "{name}/{key}: {err:e} >= {tolerance:e}");
    }
}

#[test]
fn dinov2_with_registers_matches_x86() {
    matches_x86("dinov2_reg", "dinov2-tiny", false);
}

#[test]
fn dinov3_rope_matches_x86() {
    matches_x86("dinov3", "dinov3-tiny", false);
}

#[test]
fn dinov3_half_precision_matches_x86() {
    matches_x86("dinov3", "dinov3-tiny", true);
}

#[test]
fn dune_matches_x86() {
    matches_x86("dune", "dune-tiny", false);
}

#[test]
fn vc1_matches_x86() {
    matches_x86("vc1", "vc1-tiny", false);
}

#[test]
fn radio_matches_x86() {
    matches_x86("radio", "radio-tiny", false);
}
