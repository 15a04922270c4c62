//! What the CLI test files share: the `policy-tools` binary, the repository's files, the
//! `quantize` and `extract` command lines they all start from, and one run's outcome as text.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use super::root;

/// Set by `scripts/aarch64.sh` to the command that runs a binary of the target the tests were
/// built for (`qemu-aarch64 -L /usr/aarch64-linux-gnu`), as cargo's runner runs the test binary
/// itself: under qemu-user without binfmt_misc (CI containers cannot register it) a child
/// `policy-tools` started directly would be an x86 exec of an aarch64 file. Unset: run it as is.
pub const RUNNER_VAR: &str = "NAVPOLICY_TEST_RUNNER";

/// The words that start `policy-tools`: [`RUNNER_VAR`]'s, split on whitespace, then the binary
/// cargo built for these tests.
pub fn tools_argv() -> Vec<String> {
    let runner = std::env::var(RUNNER_VAR).unwrap_or_default();
    runner
        .split_whitespace()
        .map(str::to_owned)
        .chain([env!("CARGO_BIN_EXE_policy-tools").to_owned()])
        .collect()
}

/// The `policy-tools` binary cargo built for these tests (through [`RUNNER_VAR`] when set).
pub fn tools() -> Command {
    let argv = tools_argv();
    let mut c = Command::new(&argv[0]);
    c.args(&argv[1..]);
    c
}

/// `rel` below the repository root.
pub fn repo(rel: &str) -> PathBuf {
    root().join(rel)
}

/// The fixture folder `name` of weights/fixtures (a checkpoint, its config and a trace).
pub fn fixture(name: &str) -> PathBuf {
    repo("weights/fixtures").join(name)
}

/// `quantize CHECKPOINT --config CONFIG`: the output and any flags still to add.
pub fn quantize_cmd(checkpoint: impl AsRef<OsStr>, config: impl AsRef<OsStr>) -> Command {
    let mut c = tools();
    c.arg("quantize")
        .arg(checkpoint)
        .arg("--config")
        .arg(config);
    c
}

/// [`quantize_cmd`] of a fixture folder's own checkpoint and config.
pub fn quantize_fixture(dir: &Path) -> Command {
    quantize_cmd(dir.join("checkpoint.safetensors"), dir.join("config.json"))
}

/// `extract --encoder ENCODER [--config CONFIG] --weights WEIGHTS IMAGE -o OUT`.
pub fn extract_cmd(
    encoder: &str,
    config: Option<&Path>,
    weights: &Path,
    image: &Path,
    out: &Path,
) -> Command {
    let mut c = tools();
    c.args(["extract", "--encoder", encoder]);
    if let Some(config) = config {
        c.arg("--config").arg(config);
    }
    c.arg("--weights")
        .arg(weights)
        .arg(image)
        .arg("-o")
        .arg(out);
    c
}

/// Runs `cmd` to its end: exit code, stdout, stderr.
pub fn run(cmd: &mut Command) -> (Option<i32>, String, String) {
    let Output {
        status,
        stdout,
        stderr,
    } = cmd.output().unwrap();
    (
        status.code(),
        String::from_utf8_lossy(&stdout).into_owned(),
        String::from_utf8_lossy(&stderr).into_owned(),
    )
}

/// An output's stderr, for an assertion's message.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// An output's stdout then its stderr, for an assertion's message.
pub fn text(o: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A refusal of bad input: exit status 2, and stderr naming `what` (and the whole stderr
/// in the failure message).
pub fn assert_bad_input(o: &Output, what: &str) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(what), "no `{what}` in:\n{err}");
}

/// `verify BLOB TRACE`: any flags still to add.
pub fn verify_cmd(blob: impl AsRef<OsStr>, trace: impl AsRef<OsStr>) -> Command {
    let mut c = tools();
    c.arg("verify").arg(blob).arg(trace);
    c
}

/// Every one of `needles` in `text` (all of `text` in the failure message).
pub fn assert_contains_all(text: &str, needles: &[&str]) {
    for needle in needles {
        assert!(text.contains(needle), "no `{needle}` in:\n{text}");
    }
}
