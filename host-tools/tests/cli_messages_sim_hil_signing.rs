//! What a newcomer meets in the newer commands (`sim`, `hil`, `keygen`, `sign`,
//! `check-signature`; issue 22, item 10), as `cli_messages.rs` does for the older ones: every
//! error names the file, the key or the argument at fault, exit 2 for bad input, and a
//! refused signature speaks of the key file given.

mod common;

use std::path::{Path, PathBuf};

use common::cli::{fixture, quantize_fixture, repo, run, tools};

fn tmp(name: &str) -> PathBuf {
    common::tmp("policy-tools-newer", name)
}

/// A one-episode stop-agent run (the cheapest that reaches every output) with `args`.
fn sim(args: &[&str]) -> (Option<i32>, String, String) {
    run(tools()
        .args([
            "sim",
            "--agent",
            "stop",
            "--episodes",
            "1",
            "--generate",
            "1",
        ])
        .args(args))
}

/// The demo model quantised into the temp folder as `name`.
fn demo_blob(name: &str) -> PathBuf {
    let demo = fixture("demo");
    let blob = tmp(name);
    let (code, _, err) = run(quantize_fixture(&demo).arg("-o").arg(&blob));
    assert_eq!(code, Some(0), "{err}");
    blob
}

fn config_file(name: &str, json: &str) -> String {
    let path = tmp(name);
    std::fs::write(&path, json).unwrap();
    path.display().to_string()
}

#[test]
fn a_sim_config_key_that_does_not_exist_is_refused_naming_it_the_file_and_the_keys() {
    let path = config_file("typo.json", r#"{"odometri": {"scale_std": 0.0}}"#);
    let (code, _, err) = sim(&["--config", &path]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains(&format!("--config {path}")), "{err}");
    assert!(err.contains("unknown field `odometri`"), "{err}");
    assert!(
        err.contains("`odometry`") && err.contains("`motion`") && err.contains("`camera`"),
        "the known keys: {err}"
    );
    // One level down: the path to the key and the keys known there.
    let path = config_file("typo2.json", r#"{"lidar": {"beam": 90}}"#);
    let (code, _, err) = sim(&["--config", &path]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("field `lidar.beam`: unknown field `beam`"),
        "{err}"
    );
    assert!(err.contains("`beams`"), "{err}");
}

#[test]
fn a_sim_config_value_of_the_wrong_type_names_the_file_and_the_field_path() {
    let path = config_file("type.json", r#"{"odometry": {"scale_std": "0.02"}}"#);
    let (code, _, err) = sim(&["--config", &path]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains(&format!(
            "--config {path}: field `odometry.scale_std`: invalid type"
        )),
        "{err}"
    );
    // The defaults written by --write-config load back.
    let written = tmp("written.json");
    let (code, _, err) = run(tools().arg("sim").arg("--write-config").arg(&written));
    assert_eq!(code, Some(0), "{err}");
    let (code, _, err) = sim(&["--config", &written.display().to_string()]);
    assert_eq!(code, Some(0), "{err}");
}

#[test]
fn sim_files_that_are_missing_or_wrong_are_named() {
    let (code, _, err) = sim(&["--blob", "/nope.blob"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("/nope.blob: No such file"), "{err}");
    let not_a_blob = repo("weights/fixtures/demo/config.json");
    let (code, _, err) = sim(&["--blob", &not_a_blob.display().to_string()]);
    assert_eq!(code, Some(2));
    assert!(
        err.contains(&format!("{}: ", not_a_blob.display())),
        "{err}"
    );
    let (code, _, err) = sim(&["--config", "/nope.json"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("/nope.json: No such file"), "{err}");
    let (code, _, err) = run(tools().args(["sim", "--maps", "/nope-maps", "--episodes", "1"]));
    assert_eq!(code, Some(2));
    assert!(err.contains("--maps /nope-maps: No such file"), "{err}");
    let (code, _, err) = sim(&["--json", "/nope-dir/report.json"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("/nope-dir/report.json: No such file"), "{err}");
    let (code, _, err) = run(tools().args(["sim", "--write-config", "/nope-dir/c.json"]));
    assert_eq!(code, Some(2));
    assert!(err.contains("/nope-dir/c.json: No such file"), "{err}");
    let (code, _, err) = run(tools().args(["sim", "--agent", "policy", "--episodes", "1"]));
    assert_eq!(code, Some(2));
    assert!(err.contains("--agent policy needs --blob"), "{err}");
}

#[test]
fn hil_names_what_is_missing_before_starting_qemu() {
    let (code, _, err) = run(tools().args(["hil", "--board", "mps2-an500", "--paper", "cap_k9"]));
    assert_eq!(code, Some(2));
    assert!(err.contains("no paper config `cap_k9`"), "{err}");
    let demo = fixture("demo");
    let blob = demo_blob("demo.blob");
    let hil = |extra: &[&str]| {
        run(tools()
            .args(["hil", "--board", "mps2-an500"])
            .arg(&blob)
            .arg(demo.join("trace.safetensors"))
            .args(extra))
    };
    let (code, _, err) = hil(&["--firmware", "/nope.elf"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("no firmware at /nope.elf"), "{err}");
    let (code, _, err) = hil(&["--json", "/nope-dir/hil.json"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("/nope-dir/hil.json"), "{err}");
    let (code, _, err) = run(tools()
        .args(["hil", "--board", "mps2-an500"])
        .arg(&blob)
        .arg("/nope.safetensors"));
    assert_eq!(code, Some(2));
    assert!(err.contains("/nope.safetensors"), "{err}");
}

#[test]
fn signing_errors_name_the_key_file_and_a_refusal_names_the_key_given() {
    let blob = demo_blob("signed.blob");
    let (ours, other) = (tmp("ours"), tmp("other"));
    for name in [&ours, &other] {
        let (code, _, err) = run(tools().arg("keygen").arg(name).arg("--force"));
        assert_eq!(code, Some(0), "{err}");
    }
    let key = |name: &Path, ext: &str| PathBuf::from(format!("{}{ext}", name.display()));
    let (code, _, err) = run(tools()
        .arg("sign")
        .arg(&blob)
        .arg("--key")
        .arg(key(&ours, ".key")));
    assert_eq!(code, Some(0), "{err}");
    let check = |public: &Path| {
        run(tools()
            .arg("check-signature")
            .arg(&blob)
            .arg("--public-key")
            .arg(public))
    };
    let (code, out, _) = check(&key(&ours, ".pub"));
    assert_eq!((code, out.trim()), (Some(0), "signature ok"));

    let other_pub = key(&other, ".pub");
    let (code, out, _) = check(&other_pub);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains("REFUSED"), "{out}");
    assert!(
        out.contains(&format!("under the public key in {}", other_pub.display())),
        "{out}"
    );
    assert!(out.contains(&format!("{}.sig", blob.display())), "{out}");
    assert!(!out.contains("compiled-in"), "{out}");

    let (code, _, err) = check(Path::new("/nope.pub"));
    assert_eq!(code, Some(2));
    assert!(err.contains("/nope.pub"), "{err}");
    let bad_pub = tmp("bad.pub");
    std::fs::write(&bad_pub, "not hex\n").unwrap();
    let (code, _, err) = check(&bad_pub);
    assert_eq!(code, Some(2));
    assert!(
        err.contains(&format!(
            "{}: a public key is 64 hex digits",
            bad_pub.display()
        )),
        "{err}"
    );
    let (code, _, err) = run(tools().arg("sign").arg(&blob).arg("--key").arg("/nope.key"));
    assert_eq!(code, Some(2));
    assert!(err.contains("/nope.key"), "{err}");
    let (code, _, err) = run(tools()
        .arg("sign")
        .arg("/nope.blob")
        .arg("--key")
        .arg(key(&ours, ".key")));
    assert_eq!(code, Some(2));
    assert!(err.contains("/nope.blob"), "{err}");
    let (code, _, err) = run(tools().args(["keygen", "/nope-dir/k"]));
    assert_eq!(code, Some(2));
    assert!(err.contains("/nope-dir/k.key"), "{err}");
}
