//! What the test files share: the repository root and a per-process temp folder; for the QEMU
//! tests the check that QEMU and the firmware images are there (skip loudly, or fail where they
//! must be there), the on-target report's checks and the step count a trace implies; for the
//! CLI tests the command lines of [`cli`]; for the QEMU tests the firmware, the demo blob and
//! a `hil` run of [`firmware`].

#![allow(dead_code)] // each test file uses its own part

pub mod cli;
pub mod firmware;

use std::path::{Path, PathBuf};
use std::process::Command;

use policy_core::{AlignedBuf, Episode, Features, Odometry, PolarGoal};
use serde_json::Value;
use trace_parity::{Trace, TraceDims};

pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Set by `scripts/test.sh`, which installs QEMU and builds every firmware first: a missing
/// prerequisite is then a failure, not a skip.
pub const REQUIRE_VAR: &str = "NAVPOLICY_REQUIRE_QEMU";

/// Whether a missing QEMU or firmware must fail the test: under `scripts/test.sh`
/// ([`REQUIRE_VAR`]=1) or in CI (`CI=true`).
pub fn required() -> bool {
    std::env::var(REQUIRE_VAR).is_ok_and(|v| v == "1")
        || std::env::var("CI").is_ok_and(|v| v == "true")
}

/// Whether QEMU and every file of `needed` are here; if not, fails where they are
/// [`required`], and skips loudly elsewhere (a plain `cargo test --workspace`). `hint` says
/// what makes the missing files.
pub fn ready(test: &str, needed: &[PathBuf], hint: &str) -> bool {
    let qemu = Command::new("qemu-system-arm")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    let missing: Vec<String> = needed
        .iter()
        .filter(|p| !p.is_file())
        .map(|p| p.display().to_string())
        .chain((!qemu).then(|| "qemu-system-arm".to_string()))
        .collect();
    if missing.is_empty() {
        return true;
    }
    let msg = format!("{test}: missing {} ({hint})", missing.join(", "));
    if required() {
        panic!("{msg} (required: {REQUIRE_VAR}=1 or CI=true)");
    }
    eprintln!("\n!!!!!!!! SKIPPED: {msg} !!!!!!!!\n");
    false
}

/// `name` in this test process's own folder under the temp directory.
pub fn tmp(folder: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("{folder}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// How many of the first `steps` frames of `trace` step when every frame arrives in time:
/// policy-core alone, on the host, steps the trace's frames in order the way the controller
/// does (each episode started by the trace's goal, the policy's own previous action fed back),
/// and a stop action ends the episode until the next goal, so the frames until then do not
/// step. No link, no firmware-bridge, no clock: the count a session on time must match.
pub fn frames_that_step(blob: &Path, trace: &Path, steps: usize) -> u64 {
    let blob = AlignedBuf::from_bytes(&std::fs::read(blob).unwrap());
    let model = policy_core::Model::from_bytes(blob.as_bytes()).unwrap();
    let c = *model.config();
    let trace = Trace::load(trace, &TraceDims::of(&c)).unwrap();
    let req = model.requirements();
    let (mut scratch, mut hidden) = (vec![0f32; req.scratch_f32], vec![0f32; req.hidden_f32]);
    let mut episode = Episode::new(&c, &mut hidden).unwrap();
    let frame_bytes = 2 * c.tokens * c.embed_dim;
    let mut running = false;
    let mut stepped = 0;
    for t in 0..steps.min(trace.steps) {
        if trace.episode_start[t] {
            let [r, phi] = trace.goal[t];
            episode.start(PolarGoal { r, phi }).unwrap();
            running = true;
        }
        if !running {
            continue;
        }
        let mut frame = model.begin_frame(&mut scratch).unwrap();
        let features = &trace.features[t * frame_bytes..(t + 1) * frame_bytes];
        frame.push(Features::F16Le(features)).unwrap();
        let [x, y, theta, v, w] = trace.odometry[t];
        let out = frame
            .step(&mut episode, &Odometry { x, y, theta, v, w })
            .unwrap();
        stepped += 1;
        running = !model.is_stop(out.action);
    }
    stepped
}

/// Every step the firmware took is the host's, and so is every supervised output it gave:
/// the replay recomputes the firmware's own rounds (its bytes, polls and milliseconds, from
/// its poll log), so none of this depends on how fast QEMU ran. At least `min_steps` steps.
pub fn assert_on_target_equals_host(report: &Value, out: &str, min_steps: u64) {
    let host = report["host_steps"].as_u64().unwrap_or(0);
    assert!(host >= min_steps, "only {host} steps compared\n{out}");
    assert_eq!(report["target_steps"], report["host_steps"], "{out}");
    assert_eq!(report["actions_equal"].as_u64(), Some(host), "{out}");
    assert_eq!(report["commands_equal"].as_u64(), Some(host), "{out}");
    assert_eq!(report["frame_mismatches"], serde_json::json!([]), "{out}");
    let changes = &report["supervised_changes"];
    let target = changes["target"].as_u64().unwrap_or(0);
    // Each step ramps the wheels over tens of rounds: far more changes than steps.
    assert!(target > host, "only {target} supervised changes\n{out}");
    assert_eq!(changes["host"].as_u64(), Some(target), "{out}");
    assert_eq!(changes["equal"].as_u64(), Some(target), "{out}");
    assert_eq!(report["unanswered"], serde_json::json!([]), "{out}");
    assert_eq!(report["on_target_pass"], true, "{out}");
}

/// A lockstep session: the host equals the target as above, and exactly the frames the trace
/// implies step, not one fewer (the firmware's time does not depend on the host's).
pub fn assert_lockstep_steps(report: &Value, out: &str, expected: u64) {
    assert_on_target_equals_host(report, out, expected);
    assert_eq!(report["host_steps"].as_u64(), Some(expected), "{out}");
}
