//! `quantize --precision auto|int8 --trace` and `verify --checkpoint --config` as a user runs
//! them: exit status, the tensors named, the plan's JSON table.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::cli::{fixture, quantize_fixture, text, tools, verify_cmd};

fn tmp(name: &str) -> PathBuf {
    common::tmp("policy-tools-precision", name)
}

fn quantize(dir: &Path, precision: &str, out: &Path, extra: &[&Path]) -> Output {
    let mut c = quantize_fixture(dir);
    c.arg("--precision")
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
            ["f32", "f16", "int8", "int8q"].contains(&t["dtype"].as_str().unwrap()),
            "{t}"
        );
    }
    let v = verify_cmd(&blob, dir.join("trace.safetensors"))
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
    let q = quantize_fixture(&dir)
        .arg("--precision")
        .arg("int8")
        .arg("-o")
        .arg(&blob)
        .output()
        .unwrap();
    assert!(q.status.success(), "{}", text(&q));
    let json = tmp("verify.json");
    let v = verify_cmd(&blob, dir.join("trace.safetensors"))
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

/// `quantize` as run plain, without --precision: the safe plan (SAP's query and key weights in
/// f32, the rest f16) with no note; asking for f16 on SAP writes f16 and names the two tensors
/// on stderr as unmeasured; on PAP (the demo's projector) the safe plan is f16 everywhere, the
/// same bytes, and no note.
#[test]
fn the_plain_command_writes_the_safe_plan() {
    let plain = |dir: &Path, out: &Path, precision: Option<&str>| {
        let mut c = quantize_fixture(dir);
        c.arg("-o").arg(out);
        if let Some(p) = precision {
            c.arg("--precision").arg(p);
        }
        let o = c.output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{}", text(&o));
        (
            std::fs::read(out).unwrap(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let inspect = |blob: &Path| {
        let o = tools().arg("inspect").arg(blob).output().unwrap();
        assert!(o.status.success(), "{}", text(&o));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let dtype_of = |table: &str, tensor: &str| {
        table
            .lines()
            .find(|l| l.split_whitespace().next() == Some(tensor))
            .and_then(|l| {
                l.split_whitespace()
                    .find(|w| ["f16", "f32", "int8", "int8q"].contains(w))
            })
            .map(str::to_string)
            .unwrap_or_else(|| panic!("{tensor} not in\n{table}"))
    };
    let sap = fixture("sap");
    let (safe, note) = plain(&sap, &tmp("sap-default.blob"), None);
    assert!(note.is_empty(), "{note}");
    let table = inspect(&tmp("sap-default.blob"));
    assert_eq!(dtype_of(&table, "sap.query_weight"), "f32", "{table}");
    assert_eq!(dtype_of(&table, "sap.key_weight"), "f32", "{table}");
    assert_eq!(dtype_of(&table, "sap.value_weight"), "f16", "{table}");
    let (f16, note) = plain(&sap, &tmp("sap-f16.blob"), Some("f16"));
    assert!(f16.len() < safe.len());
    assert!(
        note.contains("sap.query_weight f16 (safe: f32)")
            && note.contains("sap.key_weight f16 (safe: f32)")
            && note.contains("--trace"),
        "{note}"
    );
    let (auto, _) = plain(&sap, &tmp("sap-auto.blob"), Some("auto"));
    assert!(auto == safe, "auto without a trace is the safe plan");

    let pap = fixture("demo");
    let (default, note) = plain(&pap, &tmp("demo-default.blob"), None);
    assert!(note.is_empty(), "{note}");
    let (f16, note) = plain(&pap, &tmp("demo-f16.blob"), Some("f16"));
    assert!(note.is_empty(), "{note}");
    assert!(default == f16, "PAP: the safe plan is f16 everywhere");
}
