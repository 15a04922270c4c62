//! `quantize --precision auto|int8 --trace` and `verify --checkpoint --config` as a user runs
//! them: exit status, the tensors named, the plan's JSON table.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn tools() -> Command {
    Command::new(env!("CARGO_BIN_EXE_policy-tools"))
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../weights/fixtures")
        .join(name)
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("policy-tools-precision-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn quantize(dir: &Path, precision: &str, out: &Path, extra: &[&Path]) -> Output {
    let mut c = tools();
    c.arg("quantize")
        .arg(dir.join("checkpoint.safetensors"))
        .arg("--config")
        .arg(dir.join("config.json"))
        .arg("--precision")
        .arg(precision)
        .arg("-o")
        .arg(out)
        .arg("--trace")
        .arg(dir.join("trace.safetensors"));
    if let [json] = extra {
        c.arg("--plan-json").arg(json);
    }
    c.output().unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn auto_writes_a_blob_that_verifies_and_its_table() {
    let dir = fixture("cap_k2");
    let (blob, json) = (tmp("auto.blob"), tmp("plan.json"));
    let q = quantize(&dir, "auto", &blob, &[&json]);
    assert_eq!(q.status.code(), Some(0), "{}", text(&q));
    let plan: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(plan["accepted"], true);
    let tensors = plan["tensors"].as_array().unwrap();
    assert!(tensors.iter().any(|t| t["name"] == "gru.l0.w_ih"), "{plan}");
    for t in tensors {
        assert!(
            t["sensitivity"]["int8"]["share_of_tolerance"].is_number(),
            "{t}"
        );
        assert!(
            ["f32", "f16", "int8"].contains(&t["dtype"].as_str().unwrap()),
            "{t}"
        );
    }
    let v = tools()
        .arg("verify")
        .arg(&blob)
        .arg(dir.join("trace.safetensors"))
        .output()
        .unwrap();
    assert_eq!(v.status.code(), Some(0), "{}", text(&v));
}

#[test]
fn int8_with_a_trace_is_refused_naming_tensors_and_writes_nothing() {
    let dir = fixture("cap_k2");
    let blob = tmp("int8.blob");
    let q = quantize(&dir, "int8", &blob, &[]);
    assert_eq!(q.status.code(), Some(1), "{}", text(&q));
    let err = String::from_utf8_lossy(&q.stderr);
    assert!(
        err.contains("refused") && err.contains("widen to f16"),
        "{err}"
    );
    assert!(err.contains("gru.l") || err.contains("proj."), "{err}");
    assert!(!blob.exists());
}

#[test]
fn verify_with_the_checkpoint_names_the_first_diverging_stage() {
    let dir = fixture("cap_k2");
    let blob = tmp("int8-plain.blob");
    let q = tools()
        .arg("quantize")
        .arg(dir.join("checkpoint.safetensors"))
        .arg("--config")
        .arg(dir.join("config.json"))
        .arg("--precision")
        .arg("int8")
        .arg("-o")
        .arg(&blob)
        .output()
        .unwrap();
    assert!(q.status.success(), "{}", text(&q));
    let json = tmp("verify.json");
    let v = tools()
        .arg("verify")
        .arg(&blob)
        .arg(dir.join("trace.safetensors"))
        .arg("--checkpoint")
        .arg(dir.join("checkpoint.safetensors"))
        .arg("--config")
        .arg(dir.join("config.json"))
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert_eq!(v.status.code(), Some(1), "{}", text(&v));
    let out = String::from_utf8_lossy(&v.stdout);
    assert!(out.contains("first diverging stage: "), "{out}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert!(
        report["bisection"]["first_diverging_stage"].is_string(),
        "{report}"
    );
    assert!(!report["bisection"]["widen"].as_array().unwrap().is_empty());
}
