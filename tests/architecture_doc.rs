//! ARCHITECTURE.md cannot drift silently: every repository path it names (in backticks, with a
//! `/` or a known file extension) must exist, and every crate of the workspace, and the two
//! workspaces beside it (`firmware/`, `sim-py/`), must be named in it.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

const EXTENSIONS: &[&str] = &[
    "rs",
    "md",
    "toml",
    "py",
    "sh",
    "json",
    "yaml",
    "pgm",
    "png",
    "safetensors",
    "pt",
    "pth",
];

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn doc() -> String {
    std::fs::read_to_string(root().join("ARCHITECTURE.md")).expect("ARCHITECTURE.md")
}

/// The backticked spans of one line.
fn spans(line: &str) -> Vec<&str> {
    line.split('`').skip(1).step_by(2).collect()
}

/// A span that names a file or folder of the repository (not a type, a command, a value).
fn looks_like_path(s: &str) -> bool {
    if s.is_empty() || s.starts_with('.') || s.contains(char::is_whitespace) {
        return false;
    }
    if s.contains(['<', '>', '*', '{', '}', ':', '(', ')', '=', ',']) {
        return false;
    }
    let extension = Path::new(s).extension().and_then(|e| e.to_str());
    s.contains('/') || extension.is_some_and(|e| EXTENSIONS.contains(&e))
}

/// Every file and folder under the root that git would see (target and hidden ones left out).
fn tree(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        let name = e.file_name();
        let name = name.to_string_lossy();
        if name.starts_with('.') || name == "target" || name == "__pycache__" {
            continue;
        }
        out.push(p.clone());
        if p.is_dir() {
            tree(&p, out);
        }
    }
}

/// Where `span` on a line resolves: from the root, else beside a folder named earlier on the
/// same line (`firmware-bridge/src/encoder.rs`, `crc.rs`), else (a bare file name) anywhere.
fn resolves(span: &str, earlier: &[PathBuf], all: &[PathBuf]) -> bool {
    let rel = span.trim_end_matches('/');
    if root().join(rel).exists() {
        return true;
    }
    if earlier.iter().any(|d| d.join(rel).exists()) {
        return true;
    }
    !span.contains('/') && all.iter().any(|p| p.file_name().is_some_and(|n| n == rel))
}

#[test]
fn every_path_the_architecture_names_exists() {
    let mut all = Vec::new();
    tree(root(), &mut all);
    let mut missing = Vec::new();
    for (n, line) in doc().lines().enumerate() {
        let mut earlier: Vec<PathBuf> = Vec::new();
        for span in spans(line).into_iter().filter(|s| looks_like_path(s)) {
            if !resolves(span, &earlier, &all) {
                missing.push(format!("line {}: `{span}`", n + 1));
            }
            if span.contains('/') {
                let p = root().join(span.trim_end_matches('/'));
                let dir = if p.is_dir() {
                    p
                } else {
                    p.parent().unwrap_or(root()).to_path_buf()
                };
                earlier.push(dir);
            }
        }
    }
    assert!(
        missing.is_empty(),
        "ARCHITECTURE.md names paths that do not exist (renamed without the doc?):\n{}",
        missing.join("\n")
    );
}

/// The workspace's members and excluded folders, from the root Cargo.toml.
fn workspace_crates() -> Vec<String> {
    let manifest = std::fs::read_to_string(root().join("Cargo.toml")).expect("Cargo.toml");
    let mut crates = Vec::new();
    for key in ["members", "exclude"] {
        let start = manifest
            .find(&format!("{key} = ["))
            .unwrap_or_else(|| panic!("no `{key}` in the root Cargo.toml"));
        let list = &manifest[start..];
        let list = &list[list.find('[').unwrap() + 1..list.find(']').unwrap()];
        for line in list.lines() {
            let line = line.split('#').next().unwrap_or("");
            crates.extend(
                line.split(',')
                    .map(|s| s.trim().trim_matches('"'))
                    .filter(|s| !s.is_empty())
                    .map(str::to_string),
            );
        }
    }
    crates
}

#[test]
fn every_crate_of_the_workspace_is_in_the_architecture() {
    let named: BTreeSet<String> = doc()
        .lines()
        .flat_map(|l| {
            spans(l)
                .into_iter()
                .map(|s| s.trim_end_matches('/').to_string())
        })
        .collect();
    let crates = workspace_crates();
    for must in ["firmware", "sim-py", "host-tools", "policy-core"] {
        assert!(
            crates.iter().any(|c| c == must),
            "{must} not read from Cargo.toml"
        );
    }
    let absent: Vec<&String> = crates.iter().filter(|c| !named.contains(*c)).collect();
    assert!(
        absent.is_empty(),
        "ARCHITECTURE.md does not name these crates (in backticks): {absent:?}"
    );
}

#[test]
fn the_checks_themselves_catch_a_renamed_file() {
    let mut all = Vec::new();
    tree(root(), &mut all);
    assert!(looks_like_path("policy-core/src/step.rs"));
    assert!(looks_like_path("crc.rs"));
    assert!(!looks_like_path("Frame::push"));
    assert!(!looks_like_path(".safetensors"));
    assert!(resolves("policy-core/src/step.rs", &[], &all));
    assert!(!resolves("policy-core/src/stepping.rs", &[], &all));
    assert!(!resolves("no_such_module.rs", &[], &all));
    let bridge = root().join("firmware-bridge/src");
    assert!(resolves("wire/message.rs", &[bridge], &all));
}
