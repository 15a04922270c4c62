//! `policy-tools drive --sim`: the lidar agent in-process gives `sim --blob`'s JSON byte for
//! byte; with `--board` the firmware under QEMU (lockstep) drives navsim's plant, its episode
//! listed against the in-process one and equal to `--rounds`' (the firmware's rounds emulated
//! in-process) byte for byte; a firmware or board that does not exist is bad input; Ctrl-C
//! (here the hidden `--stop-after-ticks`) sends a Stop the controller confirms, exit 2.
//!
//! The QEMU test needs `qemu-system-arm` and the M7 firmware (`scripts/test.sh`); skipped
//! loudly without them, failed under `scripts/test.sh` or CI=true (`common::ready`).

mod common;

use std::path::PathBuf;
use std::process::Command;

use common::cli::{assert_bad_input, stderr, text, tools};
use common::firmware::{firmware, fixture_blob, BOARDS};
use common::tmp;
use serde_json::Value;

const FOLDER: &str = "policy-tools-drive";

/// The lidar agent's blob, quantised from its fixture (once per process).
fn lidar_blob() -> PathBuf {
    fixture_blob(FOLDER, "lidar_agent")
}

/// The README's evaluation protocol: exact odometry.
/// Written to a file of the calling thread's own, then renamed: tests run in parallel and one
/// must never read the file while another truncates it.
fn paper_config() -> PathBuf {
    let path = tmp(FOLDER, "paper.json");
    let own = tmp(
        FOLDER,
        &format!("paper.json.{:?}", std::thread::current().id()),
    );
    std::fs::write(&own, r#"{"odometry": {"scale_std": 0.0, "yaw_bias": 0.0}}"#).unwrap();
    std::fs::rename(&own, &path).unwrap();
    path
}

/// `CMD --blob B --seed 900000 --generate 2 --episodes N --config paper.json --json OUT`.
fn world_args(c: &mut Command, episodes: &str, out: &PathBuf) {
    c.arg("--blob")
        .arg(lidar_blob())
        .args([
            "--seed",
            "900000",
            "--generate",
            "2",
            "--episodes",
            episodes,
        ])
        .arg("--config")
        .arg(paper_config())
        .arg("--json")
        .arg(out);
}

fn report(path: &PathBuf) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn drive_in_process_writes_sims_json_and_the_stage_table() {
    let (a, b) = (tmp(FOLDER, "drive.json"), tmp(FOLDER, "sim.json"));
    let mut drive = tools();
    drive.args(["drive", "--sim"]);
    world_args(&mut drive, "2", &a);
    let o = drive.output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let mut sim = tools();
    sim.args(["sim", "--agent", "policy"]);
    world_args(&mut sim, "2", &b);
    let s = sim.output().unwrap();
    assert!(s.status.success(), "{}", text(&s));
    assert_eq!(
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        "drive --sim and sim --blob differ"
    );
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    for row in [
        "uplinks: ",
        "| capture",
        "| preprocess",
        "| link send",
        "| decision round trip",
        "| bottleneck",
        "x real time",
    ] {
        assert!(out.contains(row), "no `{row}` in:\n{out}");
    }
    // Decisions were made and counted: a lidar agent decides every 333 ms.
    let commands: u64 = out
        .split("uplinks: ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap();
    let steps: u64 = report(&a)["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["steps"].as_u64().unwrap())
        .sum();
    assert_eq!(commands, steps, "{out}");
}

#[test]
fn the_firmware_under_qemu_drives_the_plant_and_its_episode_is_listed_against_in_process() {
    let test = "the_firmware_under_qemu_drives_the_plant";
    if !common::ready(
        test,
        &[firmware(BOARDS[0].1)],
        "run scripts/test.sh, which installs QEMU and builds the firmware",
    ) {
        return;
    }
    let (inproc, pil) = (tmp(FOLDER, "inproc1.json"), tmp(FOLDER, "pil1.json"));
    let mut d = tools();
    d.args(["drive", "--sim"]);
    world_args(&mut d, "1", &inproc);
    let o = d.output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let mut p = tools();
    p.args(["drive", "--sim", "--board", BOARDS[0].0]);
    world_args(&mut p, "1", &pil);
    p.arg("--compare").arg(&inproc);
    let o = p.output().unwrap();
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    let (a, b) = (report(&inproc), report(&pil));
    let (a, b) = (&a["episodes"][0], &b["episodes"][0]);
    // The same episode (start, goal) from the same seed, and the firmware's output moved the
    // plant towards the goal: the path is most of the geodesic, and the firmware decided.
    assert_eq!(a["start"], b["start"]);
    assert_eq!(a["goal"], b["goal"]);
    let geodesic = b["geodesic"].as_f64().unwrap();
    assert!(
        b["path_length"].as_f64().unwrap() > 0.5 * geodesic,
        "{b}\n{out}"
    );
    assert!(b["steps"].as_u64().unwrap() > 1, "{b}");
    // Listed side by side, and what the firmware decided is what the in-process controller
    // decided on this episode.
    assert!(out.contains("| 0 | "), "{out}");
    assert_eq!(a["success"], b["success"], "{out}");
    assert!(
        out.contains("1 episodes in both: 1 with the same outcome"),
        "{out}"
    );
    // The firmware's rounds emulated in-process (`--rounds`) take the same trajectory as the
    // firmware itself: the same JSON byte for byte.
    let rounds = tmp(FOLDER, "rounds1.json");
    let mut r = tools();
    r.args(["drive", "--sim", "--rounds"]);
    world_args(&mut r, "1", &rounds);
    let o = r.output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        std::fs::read(&rounds).unwrap(),
        std::fs::read(&pil).unwrap(),
        "drive --sim --rounds and drive --sim --board differ"
    );
}

#[test]
fn a_firmware_or_a_board_that_does_not_exist_is_bad_input() {
    let out = tmp(FOLDER, "never.json");
    let mut c = tools();
    c.args(["drive", "--sim", "--board", "mps2-an500"]);
    world_args(&mut c, "1", &out);
    c.args(["--firmware", "/nonexistent/navpolicy-firmware"]);
    assert_bad_input(
        &c.output().unwrap(),
        "no firmware at /nonexistent/navpolicy-firmware",
    );
    assert!(!out.exists(), "a JSON was written");

    let mut c = tools();
    c.args(["drive", "--sim", "--board", "stm32-nosuch"]);
    world_args(&mut c, "1", &out);
    let o = c.output().unwrap();
    assert_bad_input(&o, "invalid value 'stm32-nosuch' for '--board <BOARD>'");
    assert!(stderr(&o).contains("mps2-an500"), "{}", stderr(&o));

    let mut c = tools();
    c.args(["drive"]);
    world_args(&mut c, "1", &out);
    assert_bad_input(
        &c.output().unwrap(),
        "drive needs an observation source: --sim",
    );
    assert!(!out.exists(), "a JSON was written");
}

/// `drive --sim EXTRA --stop-after-ticks 60` on 2 episodes: the first is interrupted 2 s in;
/// the Stop goes down, a status shows the controller stopped within the 200 ms wait, exit 2
/// with the message, no JSON.
fn assert_stops(extra: &[&str], name: &str) {
    let out = tmp(FOLDER, name);
    let _ = std::fs::remove_file(&out);
    let mut c = tools();
    c.args(["drive", "--sim"]).args(extra);
    world_args(&mut c, "2", &out);
    c.args(["--stop-after-ticks", "60"]);
    let o = c.output().unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        err.contains("interrupted (Ctrl-C): Stop sent, the controller reported it stopped"),
        "{err}"
    );
    assert!(
        err.contains("0 episodes finished, no JSON written"),
        "{err}"
    );
    assert!(!out.exists(), "a JSON was written");
}

#[test]
fn ctrl_c_sends_a_stop_the_in_process_controller_confirms() {
    assert_stops(&[], "stopped_inproc.json");
    assert_stops(&["--rounds"], "stopped_rounds.json");
}

#[test]
fn ctrl_c_sends_a_stop_the_firmware_under_qemu_confirms() {
    if !common::ready(
        "ctrl_c_sends_a_stop_the_firmware_under_qemu_confirms",
        &[firmware(BOARDS[0].1)],
        "run scripts/test.sh, which installs QEMU and builds the firmware",
    ) {
        return;
    }
    assert_stops(&["--board", BOARDS[0].0], "stopped_pil.json");
}
