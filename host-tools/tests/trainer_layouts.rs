//! Checkpoints as trainers save them: the habitat-baselines-style layouts in weights/habitat/
//! (trainer/habitat_layout.py: the cap_k4_value fixture renamed, wrapped with
//! optimizer state and config, DDP's `module.`, a PPO agent's `actor_critic.`, safetensors
//! with metadata) quantise through weights/names/habitat_baselines.toml to the very blob of the
//! contract-layout checkpoint; an unmatched name is reported with its closest contract name.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const LAYOUTS: [&str; 4] = [
    "checkpoint.pth",
    "checkpoint_ddp.pth",
    "checkpoint_ppo.pth",
    "checkpoint.safetensors",
];

fn tools() -> Command {
    Command::new(env!("CARGO_BIN_EXE_policy-tools"))
}

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("policy-tools-layouts-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn config() -> PathBuf {
    repo("weights/fixtures/cap_k4_value/config.json")
}

fn habitat_map() -> PathBuf {
    repo("weights/names/habitat_baselines.toml")
}

fn quantize(checkpoint: &Path, names: Option<&Path>, out: &Path) -> Output {
    let mut c = tools();
    c.arg("quantize")
        .arg(checkpoint)
        .arg("--config")
        .arg(config());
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
        String::from_utf8_lossy(&q.stderr)
    );
    std::fs::read(out).unwrap()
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
    let v = tools()
        .arg("verify")
        .arg(tmp("checkpoint.pth.blob"))
        .arg(repo("weights/fixtures/cap_k4_value/trace.safetensors"))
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
    let err = String::from_utf8_lossy(&q.stderr);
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
    let err = String::from_utf8_lossy(&q.stderr);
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

    let listed = tools()
        .arg("checkpoint")
        .arg(&path)
        .arg("--names")
        .arg(&map)
        .arg("--config")
        .arg(config())
        .output()
        .unwrap();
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
    let out = tools()
        .arg("checkpoint")
        .arg(repo("weights/habitat/checkpoint_ddp.pth"))
        .arg("--names")
        .arg(habitat_map())
        .arg("--config")
        .arg(config())
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("state dict under \"model_state_dict\", prefix `module.` removed"),
        "{text}"
    );
    let row = text
        .lines()
        .find(|l| l.starts_with("net.state_encoder.rnn.weight_ih_l0 "))
        .unwrap_or_else(|| panic!("no GRU row in:\n{text}"));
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
    let out = tools()
        .arg("checkpoint")
        .arg(repo("weights/habitat/checkpoint.safetensors"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("safetensors, metadata keys [\"trainer\"]"),
        "{text}"
    );
    let row = text
        .lines()
        .find(|l| l.starts_with("critic.fc.weight "))
        .unwrap_or_else(|| panic!("no critic row in:\n{text}"));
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
    let err = String::from_utf8_lossy(&q.stderr);
    assert!(err.contains("typo.toml: line 2: not a name map"), "{err}");
}
