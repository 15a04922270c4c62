//! A trace a trainer's recorder wrote without one of the fields verify needs is refused as bad
//! input (exit 2), with the field named; the same trace with every field passes.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;

use common::cli::{fixture as fixture_dir, quantize_fixture, stderr, verify_cmd};

use safetensors::tensor::TensorView;
use safetensors::SafeTensors;

/// weights/README.md, section 4, as verify reads it; `value` because cap_k4_value has a value
/// head. `odom_input` and `goal_input` are the trainer's record: verify recomputes both from
/// the odometry and goal with policy-core's episode rules.
const REQUIRED: [&str; 10] = [
    "features",
    "odometry",
    "episode_start",
    "goal",
    "prev_action",
    "reset",
    "logits",
    "aux_goal",
    "value",
    "hidden",
];

fn fixture(file: &str) -> PathBuf {
    fixture_dir("cap_k4_value").join(file)
}

fn tmp(name: &str) -> PathBuf {
    common::tmp("policy-tools-fields", name)
}

/// The fixture trace with `drop` left out (nothing left out for `None`).
fn trace_without(drop: Option<&str>) -> PathBuf {
    let bytes = std::fs::read(fixture("trace.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let kept: BTreeMap<String, TensorView> = st
        .tensors()
        .into_iter()
        .filter(|(n, _)| Some(n.as_str()) != drop)
        .collect();
    let out = tmp(&format!(
        "without_{}.safetensors",
        drop.unwrap_or("nothing")
    ));
    std::fs::write(&out, safetensors::serialize(kept, None).unwrap()).unwrap();
    out
}

fn verify(blob: &Path, trace: &Path) -> Output {
    verify_cmd(blob, trace).output().unwrap()
}

#[test]
fn verify_names_each_missing_field() {
    let blob = tmp("cap_k4_value.blob");
    let q = quantize_fixture(&fixture_dir("cap_k4_value"))
        .arg("-o")
        .arg(&blob)
        .output()
        .unwrap();
    assert!(q.status.success(), "{}", stderr(&q));

    let whole = verify(&blob, &trace_without(None));
    assert_eq!(
        whole.status.code(),
        Some(0),
        "the rewritten whole trace must pass: {}",
        stderr(&whole)
    );
    for field in REQUIRED {
        let v = verify(&blob, &trace_without(Some(field)));
        let err = String::from_utf8_lossy(&v.stderr);
        assert_eq!(v.status.code(), Some(2), "without `{field}`: {err}");
        assert!(
            err.contains(&format!("missing tensor `{field}`")),
            "without `{field}`, the error does not name it: {err}"
        );
    }
}
