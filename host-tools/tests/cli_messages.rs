//! What a newcomer meets (issue 14): messages that are true and name the input at fault,
//! nonsense arguments refused at parse time, outputs that never clobber inputs, and a verify
//! report that can be traced to what it checked.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::cli::{
    assert_contains_all, extract_cmd, fixture, quantize_cmd, quantize_fixture, repo, run, tools,
    tools_argv, verify_cmd,
};
use sha2::{Digest, Sha256};

fn tmp(name: &str) -> PathBuf {
    common::tmp("policy-tools-msg", name)
}

fn quantize(dir: &Path, out: &Path) -> (Option<i32>, String, String) {
    run(quantize_fixture(dir).arg("-o").arg(out))
}

fn lpr_blob(name: &str) -> PathBuf {
    let blob = tmp(name);
    let (code, _, err) = quantize(&fixture("lpr_d4"), &blob);
    assert_eq!(code, Some(0), "{err}");
    blob
}

#[test]
fn quantize_never_overwrites_its_input_nor_a_file_that_is_not_a_blob() {
    let dir = fixture("lpr_d4");
    let ckpt = tmp("input.safetensors");
    std::fs::copy(dir.join("checkpoint.safetensors"), &ckpt).unwrap();
    let before = std::fs::read(&ckpt).unwrap();
    let (code, _, err) = run(quantize_cmd(&ckpt, dir.join("config.json"))
        .arg("-o")
        .arg(&ckpt)
        .arg("--force"));
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("is the checkpoint"), "{err}");
    assert_eq!(std::fs::read(&ckpt).unwrap(), before);

    let notes = tmp("notes.txt");
    std::fs::write(&notes, b"my notes").unwrap();
    let (code, _, err) = quantize(&dir, &notes);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("not a firmware blob") && err.contains("--force"),
        "{err}"
    );
    assert_eq!(std::fs::read(&notes).unwrap(), b"my notes");
    let (code, _, err) = run(quantize_fixture(&dir).arg("-o").arg(&notes).arg("--force"));
    assert_eq!(code, Some(0), "{err}");

    // A blob is replaced without --force.
    let blob = lpr_blob("again.blob");
    assert_eq!(quantize(&dir, &blob).0, Some(0));
}

#[test]
fn an_unwritable_output_is_named_as_given_and_found_before_the_checks() {
    let dir = fixture("lpr_d4");
    let bad = Path::new("/nonexistent-dir/out.blob");
    let (code, _, err) = quantize(&dir, bad);
    assert_eq!(code, Some(2));
    assert!(
        err.contains("cannot write /nonexistent-dir/out.blob"),
        "{err}"
    );
    assert!(
        err.contains("the folder /nonexistent-dir does not exist"),
        "{err}"
    );
    assert!(!err.contains(".tmp"), "{err}");

    let blob = lpr_blob("json_target.blob");
    // Nor does --json write over the blob it checks.
    let before = std::fs::read(&blob).unwrap();
    let (code, _, err) = run(verify_cmd(&blob, dir.join("trace.safetensors"))
        .arg("--json")
        .arg(&blob));
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("is the blob"), "{err}");
    assert_eq!(std::fs::read(&blob).unwrap(), before);
    let (code, out, err) = run(verify_cmd(&blob, dir.join("trace.safetensors"))
        .args(["--json", "/nonexistent-dir/report.json"]));
    assert_eq!(code, Some(2), "{err}");
    assert!(
        !out.contains("PASS"),
        "verify printed PASS before failing: {out}"
    );
    assert!(err.contains("/nonexistent-dir/report.json"), "{err}");
}

#[test]
fn impossible_tolerances_are_refused_at_parse_time() {
    let blob = lpr_blob("tol.blob");
    let trace = fixture("lpr_d4").join("trace.safetensors");
    for args in [
        ["--min-agreement", "2"],
        ["--min-agreement", "-0.5"],
        ["--near-tie", "nan"],
        ["--logits-tol", "-1"],
        ["--hidden-rel-tol", "inf"],
    ] {
        let (code, out, err) = run(verify_cmd(&blob, &trace).args(args));
        assert_eq!(code, Some(2), "{args:?}: {out}");
        assert!(
            err.contains("invalid value") && err.contains(args[0]),
            "{args:?}: {err}"
        );
        assert!(out.is_empty(), "{args:?} ran the checks: {out}");
    }
}

#[test]
fn bench_refuses_what_it_cannot_time() {
    let (code, out, err) = run(tools().args(["bench", "--only", "nosuch"]));
    assert_eq!(code, Some(2), "{out}");
    assert!(
        err.contains("nosuch") && err.contains("cap_k4") && err.contains("sap"),
        "{err}"
    );
    let (code, _, err) = run(tools().args(["bench", "--steps", "0"]));
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--steps") && err.contains("at least 1"),
        "{err}"
    );
    let (code, _, err) = run(tools().args(["bench-vit", "--iters", "0"]));
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--iters") && err.contains("at least 1"),
        "{err}"
    );

    let (code, help, _) = run(tools().args(["bench", "--help"]));
    assert_eq!(code, Some(0));
    for name in [
        "cap_k4",
        "pap_k1",
        "pap_k8",
        "lpr_d8",
        "pca_c4",
        "sap",
        "step/read",
    ] {
        assert!(
            help.contains(name),
            "{name} missing from bench --help:\n{help}"
        );
    }
}

#[cfg(unix)]
#[test]
fn a_python_without_torch_is_named_with_the_way_to_get_one() {
    use std::os::unix::fs::PermissionsExt;
    let python = tmp("python-without-torch");
    std::fs::write(
        &python,
        "#!/bin/sh\necho \"ModuleNotFoundError: No module named 'torch'\" >&2\nexit 1\n",
    )
    .unwrap();
    std::fs::set_permissions(&python, std::fs::Permissions::from_mode(0o755)).unwrap();
    let (code, out, err) = run(tools()
        .args(["bench", "--only", "lpr_d4", "--steps", "1", "--torch"])
        .arg(&python));
    assert_eq!(code, Some(2), "{out}");
    assert!(
        err.contains("cannot import torch") && err.contains("scripts/setup_venv.sh"),
        "{err}"
    );
    assert!(
        !err.contains("Traceback") && !out.contains("step ms"),
        "{err}{out}"
    );
}

#[test]
fn missing_and_misplaced_inputs_are_named() {
    let dir = fixture("lpr_d4");
    let blob = lpr_blob("named.blob");
    let (code, _, err) = run(&mut verify_cmd(
        "nosuch.blob",
        dir.join("trace.safetensors"),
    ));
    assert_eq!(code, Some(2));
    assert!(err.contains("blob nosuch.blob: no such file"), "{err}");
    let (_, _, err) = run(&mut verify_cmd(&blob, "nosuch.safetensors"));
    assert!(
        err.contains("trace nosuch.safetensors: no such file"),
        "{err}"
    );
    let (_, _, err) =
        run(quantize_cmd("nosuch.bin", dir.join("config.json")).args(["-o", "x.blob"]));
    assert!(err.contains("checkpoint nosuch.bin: no such file"), "{err}");
    let (_, _, err) = run(tools()
        .args(["maps", "--blob"])
        .arg(&blob)
        .args(["--features", "nosuch.safetensors", "-o"])
        .arg(tmp("maps-out")));
    assert!(err.contains("features nosuch.safetensors"), "{err}");
    assert!(!err.contains("usage:"), "{err}");

    // A directory where a file is expected.
    let (code, _, err) = run(tools().arg("inspect").arg(&dir));
    assert_eq!(code, Some(2));
    assert!(err.contains("is a directory, expected a file"), "{err}");
    let (_, _, err) = run(quantize_cmd(dir.join("checkpoint.safetensors"), &dir)
        .args(["-o"])
        .arg(tmp("dir.blob")));
    assert!(
        err.contains("config ") && err.contains("is a directory"),
        "{err}"
    );
}

#[test]
fn checkpoint_extensions_bin_is_a_pytorch_file_and_txt_is_refused() {
    let dir = fixture("lpr_d4");
    let bin = tmp("checkpoint.bin");
    std::fs::copy(dir.join("checkpoint.pt"), &bin).unwrap();
    let (code, _, err) = run(quantize_cmd(&bin, dir.join("config.json"))
        .arg("-o")
        .arg(tmp("from_bin.blob")));
    assert_eq!(code, Some(0), "{err}");
    let txt = tmp("checkpoint.txt");
    std::fs::copy(dir.join("checkpoint.pt"), &txt).unwrap();
    let (code, _, err) = run(quantize_cmd(&txt, dir.join("config.json"))
        .arg("-o")
        .arg(tmp("from_txt.blob")));
    assert_eq!(code, Some(2));
    assert!(err.contains("`txt`") && err.contains(".bin"), "{err}");
}

#[test]
fn config_errors_say_first_what_differs_and_only_once_that_it_is_the_config() {
    // Quantising `fixture`'s checkpoint under `config` is bad input (exit 2): its stderr.
    let refused = |fixture_name: &str, config: &Path, out: &str| {
        let checkpoint = fixture(fixture_name).join("checkpoint.safetensors");
        let (code, _, err) = run(quantize_cmd(checkpoint, config).arg("-o").arg(tmp(out)));
        assert_eq!(code, Some(2), "{err}");
        err
    };
    let err = refused(
        "lpr_d4",
        &fixture("pap_k4_dot").join("config.json"),
        "mismatch.blob",
    );
    let first = err.lines().next().unwrap();
    assert!(
        first.contains("config says PAP K=4") && first.contains("checkpoint has LPR D=4"),
        "{err}"
    );
    assert!(
        err.contains("\n  missing tensor `projector.queries`"),
        "{err}"
    );

    // CAP heads that do not divide the width: policy-core's message starts with `config:` too.
    let text = std::fs::read_to_string(fixture("cap_k4_value").join("config.json")).unwrap();
    let bad = tmp("heads.json");
    std::fs::write(&bad, text.replacen("\"heads\": 4", "\"heads\": 3", 1)).unwrap();
    let err = refused("cap_k4_value", &bad, "heads.blob");
    assert!(err.contains("heads"), "{err}");
    assert_eq!(err.matches("config").count(), 1, "{err}");

    let binary = tmp("binary.json");
    std::fs::write(&binary, [0xff, 0xfe, 0x00, 0x81]).unwrap();
    let err = refused("lpr_d4", &binary, "binary.blob");
    assert!(err.contains("config") && err.contains("not UTF-8"), "{err}");
    let (code, _, err) = extract(
        "dinov2-tiny",
        Some(&binary),
        "weights/vit/dinov2.safetensors",
        &repo("weights/vit/camera_160x120.png"),
        &tmp("binary.safetensors"),
    );
    assert_eq!(code, Some(2));
    assert!(err.contains("config") && err.contains("not UTF-8"), "{err}");
}

/// `extract` of `image` with `encoder`, its `config` if any, and the repository's `weights`.
fn extract(
    encoder: &str,
    config: Option<&Path>,
    weights: &str,
    image: &Path,
    out: &Path,
) -> (Option<i32>, String, String) {
    run(&mut extract_cmd(
        encoder,
        config,
        &repo(weights),
        image,
        out,
    ))
}

#[test]
fn extract_with_no_readable_image_writes_nothing_and_says_so() {
    let broken = tmp("broken.png");
    std::fs::write(&broken, b"not a png").unwrap();
    let out = tmp("none.safetensors");
    let config = repo("weights/vit/dinov2_config.json");
    let config = Some(config.as_path());
    let (code, _, err) = extract(
        "dinov2-tiny",
        config,
        "weights/vit/dinov2.safetensors",
        &broken,
        &out,
    );
    assert_eq!(code, Some(2));
    assert!(
        err.contains("none of the 1 image(s) could be read"),
        "{err}"
    );
    assert!(!err.contains("other 0"), "{err}");
    assert!(!out.exists());
}

#[test]
fn extract_refuses_unknown_encoders_and_explains_checkpoints_of_another_model() {
    let image = repo("weights/vit/camera_160x120.png");
    let out = tmp("never.safetensors");
    let config = repo("weights/vit/dinov2_config.json");
    let config = Some(config.as_path());
    // Every case is bad input (exit 2): its stderr.
    let refused = |encoder: &str, config: Option<&Path>, weights: &str| {
        let (code, _, err) = extract(encoder, config, weights, &image, &out);
        assert_eq!(code, Some(2), "{err}");
        err
    };
    // With a config and without: the name is refused before either is read.
    for with_config in [config, None] {
        let err = refused("nosuch", with_config, "weights/vit/dinov2.safetensors");
        assert!(err.contains("unknown encoder `nosuch`"), "{err}");
    }

    // The tiny test ViT under a published preset: its sizes, and the way out.
    let err = refused("dinov2-vits14", None, "weights/vit/dinov2.safetensors");
    let first = err.lines().next().unwrap();
    assert_contains_all(
        first,
        &[
            "looks like a different model than dinov2-vits14",
            "depth 2, width 32, 0 register(s)",
            "depth 12, width 384",
            "--config",
        ],
    );
    assert!(err.contains("(134 more)"), "the key list is cut: {err}");
    // DINOv3 weights under a DINOv2 name: the family is named.
    let err = refused("dinov2-tiny", config, "weights/vit/dinov3.safetensors");
    assert!(
        err.lines()
            .next()
            .unwrap()
            .contains("the key names of a dinov3 checkpoint"),
        "{err}"
    );
    assert!(!out.exists());
}

#[cfg(unix)]
#[test]
fn extract_reports_what_it_wrote_and_honours_the_umask() {
    use std::os::unix::fs::PermissionsExt;
    let out = tmp("umask.safetensors");
    let script = format!(
        "umask 027; exec '{}' extract --encoder dinov2-tiny --config '{}' --weights '{}' '{}' -o '{}'",
        tools_argv().join("' '"),
        repo("weights/vit/dinov2_config.json").display(),
        repo("weights/vit/dinov2.safetensors").display(),
        repo("weights/vit/camera_160x120.png").display(),
        out.display()
    );
    let (code, stdout, err) = run(Command::new("sh").args(["-c", &script]));
    assert_eq!(code, Some(0), "{err}");
    assert!(
        stdout.contains("wrote 1 frame(s) x 24 tokens (4x6 patches + 0 registers) x 32 f32")
            && stdout.contains(&out.display().to_string()),
        "{stdout}"
    );
    let mode = std::fs::metadata(&out).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o640, "mode {mode:o}");
}

#[test]
fn the_verify_report_says_what_it_measured_and_what_it_checked() {
    let dir = fixture("lpr_d4");
    let blob = lpr_blob("report.blob");
    let json = tmp("report.json");
    let (code, table, err) = run(verify_cmd(&blob, dir.join("trace.safetensors"))
        .arg("--json")
        .arg(&json));
    assert_eq!(code, Some(0), "{err}");
    assert!(!table.contains("max rel"), "{table}");
    assert!(
        table.contains("step rel L2") && table.contains("rel (big)"),
        "{table}"
    );
    // Every check line says whether its limit is a maximum or a minimum.
    let checks: Vec<&str> = table
        .lines()
        .skip_while(|l| !l.starts_with("check"))
        .skip(1)
        .take_while(|l| !l.is_empty() && !l.starts_with('('))
        .collect();
    assert!(checks.len() >= 5, "{table}");
    for line in &checks {
        assert!(line.contains(" <= ") || line.contains(" >= "), "{line}");
    }
    // Cosines below 1 read as below 1.
    let logits = table.lines().find(|l| l.starts_with("logits ")).unwrap();
    let cosine = logits.split_whitespace().last().unwrap();
    assert!(
        cosine.starts_with("0.99999") && cosine.len() >= 11,
        "{logits}"
    );
    // All actions agree: no margin "check" of nothing.
    assert!(table.contains("0 of 80 steps differ"), "{table}");
    assert!(!table.contains("disagreement top-2 margin"), "{table}");
    // The drift table counts its steps, and they add up to the trace.
    let counted: usize = table
        .lines()
        .filter_map(|l| l.split_once('(').and_then(|(_, r)| r.split_once(" steps)")))
        .map(|(n, _)| n.trim().parse::<usize>().unwrap())
        .sum();
    assert_eq!(counted, 80, "{table}");

    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let input = &report["input"];
    let absolute = |p: &Path| p.canonicalize().unwrap().display().to_string();
    assert_eq!(input["blob"], absolute(&blob));
    assert_eq!(input["trace"], absolute(&dir.join("trace.safetensors")));
    let sha: String = Sha256::digest(std::fs::read(&blob).unwrap())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert_eq!(input["blob_sha256"], sha);
    assert_eq!(input["config"]["projector"]["kind"], "lpr");
    assert_eq!(input["config"]["hidden_size"], 48);
    assert_eq!(
        input["tool"],
        format!("policy-tools {}", env!("CARGO_PKG_VERSION"))
    );
    let argv = input["command_line"].as_array().unwrap();
    assert!(argv.iter().any(|a| a == "verify") && argv.iter().any(|a| a == "--json"));
    for check in report["checks"].as_array().unwrap() {
        assert!(
            check["bound"] == "max" || check["bound"] == "min",
            "{check}"
        );
    }
    assert_eq!(report["hidden_growth"][0]["steps"], 57);
    assert!(report["logits"]["max_step_rel_l2"].as_f64().unwrap() > 0.0);
}

#[test]
fn version_and_help() {
    let (code, out, _) = run(tools().arg("--version"));
    assert_eq!(code, Some(0));
    assert_eq!(
        out.trim(),
        format!("policy-tools {}", env!("CARGO_PKG_VERSION"))
    );
    let (_, out, _) = run(tools().arg("--help"));
    assert!(
        out.contains("bench-vit") && out.contains("a table; --json: JSON lines"),
        "{out}"
    );
    let (_, out, _) = run(tools().args(["verify", "--help"]));
    // The description follows on the flag's line, or on the next when the flag is long.
    let lines: Vec<&str> = out.lines().collect();
    for flag in [
        "<BLOB>",
        "<TRACE>",
        "--json",
        "--logits-tol",
        "--min-agreement",
        "--near-tie",
    ] {
        let i = lines.iter().position(|l| l.trim_start().starts_with(flag));
        let i = i.unwrap_or_else(|| panic!("{flag} not in verify --help:\n{out}"));
        let rest = lines[i]
            .trim_start()
            .split_once(char::is_whitespace)
            .map(|(_, r)| r);
        let rest = rest
            .map(str::trim)
            .filter(|r| !r.is_empty() && !r.starts_with('<'));
        let text = rest.unwrap_or_else(|| lines.get(i + 1).map_or("", |l| l.trim()));
        assert!(
            text.len() > 10 && !text.starts_with('-'),
            "{flag} has no description:\n{out}"
        );
    }
}

#[test]
fn the_demo_shows_its_build_and_the_readme_names_the_real_prerequisites() {
    let demo = std::fs::read_to_string(repo("scripts/demo.sh")).unwrap();
    let build = demo.lines().find(|l| l.starts_with("cargo build")).unwrap();
    assert!(
        !build.contains("--quiet") && !build.contains(" -q"),
        "{build}"
    );
    assert!(demo.contains("minutes on 2 cores"), "{demo}");

    let manifest = std::fs::read_to_string(repo("Cargo.toml")).unwrap();
    let msrv = manifest
        .lines()
        .find_map(|l| l.strip_prefix("rust-version = "))
        .unwrap()
        .trim_matches('"');
    let readme = std::fs::read_to_string(repo("README.md")).unwrap();
    let prerequisites = readme.split("## Prerequisites").nth(1).unwrap();
    let prerequisites = prerequisites.split("\n## ").next().unwrap();
    assert!(
        prerequisites.contains(&format!("Rust {msrv}")),
        "{prerequisites}"
    );
    for needed in [
        "GB",
        "2-core",
        "cargo install --path host-tools",
        "target/release/policy-tools",
    ] {
        assert!(prerequisites.contains(needed), "{needed}: {prerequisites}");
    }
    assert!(
        readme.contains("policy-tools bench-vit"),
        "bench-vit is not in the README"
    );
}
