//! Checkpoints as trainers save them: the habitat-baselines-style layouts in weights/habitat/
//! (trainer/habitat_layout.py: the cap_k4_value fixture renamed, wrapped with
//! optimizer state and config, DDP's `module.`, a PPO agent's `actor_critic.`, safetensors
//! with metadata) quantise through weights/names/habitat_baselines.toml to the very blob of the
//! contract-layout checkpoint; an unmatched name is reported with its closest contract name.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::cli::{fixture, quantize_cmd, repo, stderr, tools, verify_cmd};

const LAYOUTS: [&str; 4] = [
    "checkpoint.pth",
    "checkpoint_ddp.pth",
    "checkpoint_ppo.pth",
    "checkpoint.safetensors",
];

fn tmp(name: &str) -> PathBuf {
    common::tmp("policy-tools-layouts", name)
}

fn config() -> PathBuf {
    fixture("cap_k4_value").join("config.json")
}

fn habitat_map() -> PathBuf {
    repo("weights/names/habitat_baselines.toml")
}

fn quantize(checkpoint: &Path, names: Option<&Path>, out: &Path) -> Output {
    let mut c = quantize_cmd(checkpoint, config());
    if let Some(n) = names {
        c.arg("--names").arg(n);
    }
    c.arg("-o").arg(out).output().unwrap()
}

fn quantized(checkpoint: &Path, names: Option<&Path>, out: &str) -> Vec<u8> {
    let out = tmp(out);
    let q = quantize(checkpoint, names, &out);
    assert!(
        q.status.success(),
        "{}: {}",
        checkpoint.display(),
        stderr(&q)
    );
    std::fs::read(out).unwrap()
}

/// `checkpoint PATH`, with `--names MAP --config CONFIG` where a map is given.
fn checkpoint(path: &Path, names: Option<&Path>) -> Output {
    let mut c = tools();
    c.arg("checkpoint").arg(path);
    if let Some(n) = names {
        c.arg("--names").arg(n).arg("--config").arg(config());
    }
    c.output().unwrap()
}

/// The row of the tensor `name` in `checkpoint`'s table.
fn row_of<'a>(text: &'a str, name: &str) -> &'a str {
    text.lines()
        .find(|l| l.starts_with(&format!("{name} ")))
        .unwrap_or_else(|| panic!("no row of {name} in:\n{text}"))
}

fn contract_blob() -> Vec<u8> {
    let c = repo("weights/fixtures/cap_k4_value/checkpoint.safetensors");
    quantized(&c, None, "contract.blob")
}

#[test]
fn every_habitat_layout_quantises_to_the_contract_layouts_blob() {
    let want = contract_blob();
    let from_pt = quantized(
        &repo("weights/fixtures/cap_k4_value/checkpoint.pt"),
        None,
        "contract_pt.blob",
    );
    assert_eq!(from_pt, want, "the contract .pt and .safetensors differ");
    for layout in LAYOUTS {
        let path = repo("weights/habitat").join(layout);
        let got = quantized(&path, Some(&habitat_map()), &format!("{layout}.blob"));
        assert!(
            got == want,
            "{layout}: blob bytes differ from the contract layout's"
        );
    }
    // The README's third command: the habitat checkpoint's blob passes the trainer's trace.
    let v = verify_cmd(
        tmp("checkpoint.pth.blob"),
        repo("weights/fixtures/cap_k4_value/trace.safetensors"),
    )
    .output()
    .unwrap();
    assert_eq!(
        v.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&v.stdout)
    );
}

#[test]
fn the_no_action_row_rule_is_what_makes_the_embedding_match() {
    let text = std::fs::read_to_string(habitat_map()).unwrap();
    let without: String = text
        .lines()
        .filter(|l| !l.starts_with("no_action_row_first"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(
        without, text,
        "the shipped map lost its no_action_row_first rule"
    );
    let map = tmp("no_row_rule.toml");
    std::fs::write(&map, without).unwrap();
    let path = repo("weights/habitat/checkpoint.pth");
    let got = quantized(&path, Some(&map), "no_row_rule.blob");
    assert_ne!(
        got,
        contract_blob(),
        "rotating the embedding rows changed nothing"
    );
}

#[test]
fn without_the_map_each_tensor_is_reported_with_its_closest_contract_name() {
    let q = quantize(
        &repo("weights/habitat/checkpoint_ddp.pth"),
        None,
        &tmp("unmapped.blob"),
    );
    assert_eq!(q.status.code(), Some(2));
    let err = stderr(&q);
    for (theirs, ours, shape) in [
        (
            "net.state_encoder.rnn.weight_ih_l0",
            "memory.weight_ih_l0",
            "[120, 104]",
        ),
        (
            "net.prev_action_embedding.weight",
            "action_embedding.weight",
            "[29, 8]",
        ),
        ("critic.fc.weight", "value_head.weight", "[1, 40]"),
        (
            "action_distribution.linear.bias",
            "policy_head.bias",
            "[28]",
        ),
    ] {
        let line = format!(
            "unexpected tensor `{theirs}` (shape {shape}; not used by this config; \
             closest contract name `{ours}`, shape {shape})"
        );
        assert!(err.contains(&line), "no `{line}` in:\n{err}");
    }
    assert!(!tmp("unmapped.blob").exists());
}

#[test]
fn a_rule_that_renames_wrongly_names_the_trainers_tensor_and_the_closest_fit() {
    let text = std::fs::read_to_string(habitat_map()).unwrap();
    let broken = text.replace(
        "\"critic.fc.\" = \"value_head.\"",
        "\"critic.fc.\" = \"value.\"",
    );
    assert_ne!(broken, text);
    let map = tmp("broken.toml");
    std::fs::write(&map, broken).unwrap();
    let path = repo("weights/habitat/checkpoint.pth");
    let q = quantize(&path, Some(&map), &tmp("broken.blob"));
    assert_eq!(q.status.code(), Some(2));
    let err = stderr(&q);
    assert!(
        err.contains(
            "unexpected tensor `value.weight` (shape [1, 40], the trainer's `critic.fc.weight`; \
             not used by this config; closest contract name `value_head.weight`, shape [1, 40])"
        ),
        "{err}"
    );
    assert!(
        err.contains("missing tensor `value_head.bias` (expected shape [1])"),
        "{err}"
    );

    let listed = checkpoint(&path, Some(&map));
    assert_eq!(listed.status.code(), Some(1), "a misfit must exit 1");
    let out = String::from_utf8_lossy(&listed.stdout);
    assert!(
        out.contains("unexpected; closest `value_head.weight` [1, 40]"),
        "{out}"
    );
    assert!(out.contains("they do NOT fit the config"), "{out}");
}

#[test]
fn checkpoint_lists_names_shapes_dtypes_the_wrapper_and_the_contract_name() {
    let out = checkpoint(
        &repo("weights/habitat/checkpoint_ddp.pth"),
        Some(&habitat_map()),
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("state dict under \"model_state_dict\", prefix `module.` removed"),
        "{text}"
    );
    let row = row_of(&text, "net.state_encoder.rnn.weight_ih_l0");
    let cols: Vec<&str> = row.split("  ").filter(|c| !c.trim().is_empty()).collect();
    assert_eq!(
        cols.iter().map(|c| c.trim()).collect::<Vec<_>>(),
        [
            "net.state_encoder.rnn.weight_ih_l0",
            "[120, 104]",
            "float32",
            "memory.weight_ih_l0",
            "ok"
        ]
    );
    assert!(text.contains("26 tensors; they fit the config"), "{text}");

    // Without a map or config: the names as saved, and which are no contract names.
    let out = checkpoint(&repo("weights/habitat/checkpoint.safetensors"), None);
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("safetensors, metadata keys [\"trainer\"]"),
        "{text}"
    );
    let row = row_of(&text, "critic.fc.weight");
    assert!(row.contains("not a contract name"), "{row}");
}

#[test]
fn a_name_map_that_is_not_one_is_refused_with_its_line() {
    let map = tmp("typo.toml");
    std::fs::write(&map, "# a map\n[prefixes]\n\"net.\" = \"\"\n").unwrap();
    let q = quantize(
        &repo("weights/habitat/checkpoint.pth"),
        Some(&map),
        &tmp("typo.blob"),
    );
    assert_eq!(q.status.code(), Some(2));
    let err = stderr(&q);
    assert!(err.contains("typo.toml: line 2: not a name map"), "{err}");
}
