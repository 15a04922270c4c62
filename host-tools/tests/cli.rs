//! The `policy-tools` commands as a user runs them: exit status 0 pass, 1 a tolerance failed,
//! 2 bad input, and no partial output file after an error.

mod common;

use std::path::{Path, PathBuf};

use common::cli::{
    assert_bad_input, assert_contains_all, fixture, quantize_cmd, quantize_fixture, stderr, tools,
    verify_cmd,
};

fn tmp(name: &str) -> PathBuf {
    common::tmp("policy-tools-cli", name)
}

fn quantize(fixture_dir: &Path, out: &Path) -> std::process::Output {
    quantize_fixture(fixture_dir)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap()
}

/// `verify BLOB FIXTURE/trace.safetensors --json JSON`.
fn verify_json(blob: &Path, fixture_dir: &Path, json: &Path) -> std::process::Output {
    verify_cmd(blob, fixture_dir.join("trace.safetensors"))
        .arg("--json")
        .arg(json)
        .output()
        .unwrap()
}

#[test]
fn quantize_verify_inspect_round_trip() {
    let dir = fixture("pap_k4_dot");
    let blob = tmp("pap.blob");
    let q = quantize(&dir, &blob);
    assert!(q.status.success(), "{}", stderr(&q));
    let summary = String::from_utf8_lossy(&q.stdout);
    assert!(
        summary.contains("proj.score_vectors") && summary.contains("max abs err"),
        "{summary}"
    );

    let json = tmp("report.json");
    let v = verify_json(&blob, &dir, &json);
    assert_eq!(
        v.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&v.stdout)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["pass"], true);
    assert!(report["action_agreement"].as_f64().unwrap() >= 0.995);

    // An impossible tolerance makes the same run fail with status 1.
    let strict = verify_cmd(&blob, dir.join("trace.safetensors"))
        .args(["--logits-tol", "1e-12"])
        .output()
        .unwrap();
    assert_eq!(strict.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&strict.stdout).contains("FAIL"));

    let i = tools().arg("inspect").arg(&blob).output().unwrap();
    let text = String::from_utf8_lossy(&i.stdout);
    assert!(i.status.success());
    assert_contains_all(&text, &["PAP", "ram bytes", "flash bytes", "checksum"]);
}

/// The value's limit is per element, and the report says so: the rule with its numbers in the
/// text and in the JSON, next to the worst element's share of its limit.
#[test]
fn verify_prints_the_value_rule_in_text_and_json() {
    let dir = fixture("cap_k4_value");
    let blob = tmp("cap_k4_value.blob");
    assert!(quantize(&dir, &blob).status.success());
    let json = tmp("value-report.json");
    let v = verify_json(&blob, &dir, &json);
    let out = String::from_utf8_lossy(&v.stdout);
    assert_eq!(v.status.code(), Some(0), "{out}");
    let rule = "|ours - trainer| <= 5.0e-2 + 5.0e-3 * |trainer|, per element (numpy's allclose)";
    assert!(
        out.contains(&format!("value limit: {rule}; worst at step ")),
        "{out}"
    );
    assert!(out.contains("value |error| / limit (worst)"), "{out}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let r = &report["value_rule"];
    assert_eq!(r["rule"], rule, "{r}");
    assert_eq!(
        (r["atol"].as_f64(), r["rtol"].as_f64()),
        (Some(0.05), Some(0.005))
    );
    let share = r["worst"]["share_of_limit"].as_f64().unwrap();
    assert!(share > 0.0 && share <= 1.0, "{r}");
    let check = report["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "value |error| / limit (worst)")
        .unwrap();
    assert_eq!(
        (check["measured"].as_f64(), check["limit"].as_f64()),
        (Some(share), Some(1.0))
    );
}

#[test]
fn bad_inputs_exit_2_and_leave_nothing_behind() {
    let dir = fixture("lpr_d4");
    // A truncated checkpoint.
    let bytes = std::fs::read(dir.join("checkpoint.safetensors")).unwrap();
    let cut = tmp("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out = tmp("never.blob");
    let q = quantize_cmd(&cut, dir.join("config.json"))
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert_bad_input(&q, "safetensors");
    assert!(!out.exists(), "a failed quantize left {}", out.display());

    // A checkpoint for another config: misshapen tensors, named.
    let q = quantize_cmd(
        fixture("lpr_d8").join("checkpoint.safetensors"),
        dir.join("config.json"),
    )
    .arg("-o")
    .arg(&out)
    .output()
    .unwrap();
    assert_bad_input(&q, "projector.reduce.weight");

    // A trace of another model: wrong shapes.
    let blob = tmp("lpr.blob");
    assert!(quantize(&dir, &blob).status.success());
    let json = tmp("never.json");
    let v = verify_cmd(&blob, fixture("lpr_d8").join("trace.safetensors"))
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert_bad_input(&v, "shape");
    assert!(!json.exists());

    // A corrupt blob.
    let mut b = std::fs::read(&blob).unwrap();
    let n = b.len();
    b[n / 2] ^= 0xFF;
    let bad = tmp("bad.blob");
    std::fs::write(&bad, &b).unwrap();
    let v = tools().arg("inspect").arg(&bad).output().unwrap();
    assert_bad_input(&v, "checksum");
}

#[test]
fn nan_in_a_trace_is_bad_input() {
    let dir = fixture("lpr_d4");
    let blob = tmp("lpr_nan.blob");
    assert!(quantize(&dir, &blob).status.success());
    let bytes = std::fs::read(dir.join("trace.safetensors")).unwrap();
    // Overwrite the first odometry value with NaN: find the tensor via the safetensors header.
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let odom = st.tensor("odometry").unwrap();
    let offset = odom.data().as_ptr() as usize - bytes.as_ptr() as usize;
    let mut corrupt = bytes.clone();
    corrupt[offset..offset + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let path = tmp("nan_trace.safetensors");
    std::fs::write(&path, &corrupt).unwrap();
    let v = verify_cmd(&blob, &path).output().unwrap();
    assert_bad_input(&v, "odometry");
}

#[test]
fn bench_names_the_backend_this_cpu_dispatches_to() {
    // The child runs on the same CPU as this test (under qemu-aarch64: the same QEMU_CPU), so
    // it must report the very kernels policy-core picks here; on aarch64 NEON is baseline.
    let out = tools()
        .args(["bench", "--only", "lpr_d4", "--steps", "1", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    let line: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    let here = policy_core::backend().to_string();
    assert_eq!(line["backend"].as_str(), Some(here.as_str()), "{text}");
    if cfg!(target_arch = "aarch64") {
        assert!(here.contains("gemv f16 neon"), "{here}");
    }
}
