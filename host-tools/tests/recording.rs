//! `drive --record` and `sim --record` write MCAP recordings that the `mcap` crate's reader
//! reads back, every channel with its JSON Schema, the channel set the README lists;
//! `policy-tools replay` agrees with every recorded decision of an in-process run; a
//! recording cut short or replayed with another blob is bad input (exit 2), and a run that
//! fails leaves no recording, not even its partial file. With QEMU and the M7 firmware
//! (`scripts/test.sh`; skipped loudly without them, `common::ready`), the firmware's decisions
//! are recorded and replay agrees with every one.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use common::cli::{assert_bad_input, repo, text, tools};
use common::firmware::{firmware, fixture_blob, BOARDS};
use common::tmp;
use serde_json::Value;

const FOLDER: &str = "policy-tools-recording";

fn lidar_blob() -> PathBuf {
    fixture_blob(FOLDER, "lidar_agent")
}

/// `CMD --blob B --seed 900000 --generate 2 --episodes 2 --record REC` (and `extra`).
fn recorded(cmd: &[&str], rec: &Path, extra: &[&str]) -> Command {
    let mut c = tools();
    c.args(cmd)
        .arg("--blob")
        .arg(lidar_blob())
        .args(["--seed", "900000", "--generate", "2", "--episodes", "2"])
        .arg("--record")
        .arg(rec)
        .args(extra);
    c
}

/// Each message's JSON, by topic, in the order read.
fn messages(bytes: &[u8]) -> BTreeMap<String, Vec<Value>> {
    let mut by_topic: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    for m in mcap::MessageStream::new(bytes).unwrap() {
        let m = m.unwrap();
        let v: Value = serde_json::from_slice(&m.data).unwrap();
        by_topic.entry(m.channel.topic.clone()).or_default().push(v);
    }
    by_topic
}

#[test]
fn a_drive_recording_reads_back_every_channel_with_its_schema_and_replays_to_full_agreement() {
    let (rec, json) = (tmp(FOLDER, "drive.mcap"), tmp(FOLDER, "drive.json"));
    let o = recorded(&["drive", "--sim"], &rec, &[])
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let bytes = std::fs::read(&rec).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    let mut topics: Vec<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    topics.sort_unstable();
    let mut expected: Vec<&str> = recording::TOPICS.iter().map(|t| t.0).collect();
    expected.sort_unstable();
    assert_eq!(topics, expected);
    for c in summary.channels.values() {
        let s = c
            .schema
            .as_ref()
            .unwrap_or_else(|| panic!("{}: no schema", c.topic));
        assert_eq!(s.encoding, "jsonschema", "{}", c.topic);
        assert_eq!(c.message_encoding, "json", "{}", c.topic);
        let schema: Value = serde_json::from_slice(&s.data).unwrap();
        assert_eq!(schema["title"], s.name.as_str(), "{}", c.topic);
    }
    // The README's section lists exactly these channels.
    let readme = std::fs::read_to_string(repo("README.md")).unwrap();
    let section = readme
        .split("### Recordings")
        .nth(1)
        .and_then(|s| s.split("\n##").next())
        .expect("a Recordings section in the README");
    for (topic, schema, _) in recording::TOPICS {
        assert!(
            section.contains(&format!("`{topic}`")) && section.contains(schema),
            "{topic} ({schema}) not in the README's Recordings section"
        );
    }
    let m = messages(&bytes);
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let steps: u64 = report["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["steps"].as_u64().unwrap())
        .sum();
    assert_eq!(m["/decision"].len() as u64, steps, "one /decision per step");
    assert_eq!(m["/episode"].len(), 2);
    assert_eq!(m["/episode_result"].len(), 2);
    // Everything but faults (a clean link raises none) and camera frames (a lidar agent
    // has none) was recorded.
    for (topic, _, _) in recording::TOPICS
        .iter()
        .filter(|t| t.0 != "/fault" && t.0 != "/camera")
    {
        assert!(
            m.get(*topic).is_some_and(|v| !v.is_empty()),
            "nothing on {topic}"
        );
    }
    let d = &m["/decision"][0];
    assert_eq!(d["input_mm"].as_array().unwrap().len(), 72, "{d}");
    assert!(d["margin"].as_f64().unwrap() >= 0.0 && d["hidden_norm"].as_f64().unwrap() > 0.0);
    assert!(!rec.with_extension("mcap.partial").exists());

    let mut replay = tools();
    replay
        .arg("replay")
        .arg(&rec)
        .arg("--blob")
        .arg(lidar_blob());
    let r = replay.output().unwrap();
    let out = text(&r);
    assert!(r.status.success(), "{out}");
    assert!(
        out.contains(&format!("{steps} decisions: {steps} agree (100.00%)")),
        "{out}"
    );
}

#[test]
fn sim_record_records_the_decisions_drive_records() {
    let (a, b) = (tmp(FOLDER, "sim.mcap"), tmp(FOLDER, "drive2.mcap"));
    let o = recorded(&["sim", "--agent", "policy"], &a, &[])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let o = recorded(&["drive", "--sim"], &b, &[]).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let (a, b) = (
        messages(&std::fs::read(&a).unwrap()),
        messages(&std::fs::read(&b).unwrap()),
    );
    // The decisions' age is the controller's clock, not the host's: the same in both.
    assert_eq!(a["/decision"], b["/decision"]);
    assert_eq!(a["/episode"], b["/episode"]);
    assert_ne!(a["/session"][0]["source"], b["/session"][0]["source"]);
}

#[test]
fn a_recording_cut_short_or_of_another_blob_is_bad_input_and_a_failed_run_leaves_none() {
    let rec = tmp(FOLDER, "whole.mcap");
    let o = recorded(&["drive", "--sim"], &rec, &[]).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let bytes = std::fs::read(&rec).unwrap();
    let cut = tmp(FOLDER, "cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let replay = |rec: &Path, blob: &Path| {
        let mut c = tools();
        c.arg("replay").arg(rec).arg("--blob").arg(blob);
        c.output().unwrap()
    };
    assert_bad_input(&replay(&cut, &lidar_blob()), "recording cut short");
    let not = tmp(FOLDER, "not.mcap");
    std::fs::write(&not, b"{}").unwrap();
    assert_bad_input(&replay(&not, &lidar_blob()), "not an MCAP file");
    let demo = fixture_blob(FOLDER, "demo");
    assert_bad_input(&replay(&rec, &demo), "recorded with model");

    // A sim config whose lidar does not reduce to the blob's beams fails in the first
    // episode, after the recording was opened: neither it nor its partial file stays.
    let config = tmp(FOLDER, "bad_beams.json");
    std::fs::write(&config, r#"{"lidar": {"beams": 361}}"#).unwrap();
    let failed = tmp(FOLDER, "failed.mcap");
    let o = recorded(&["drive", "--sim"], &failed, &["--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert_bad_input(&o, "lidar beams");
    assert!(!failed.exists());
    assert!(!failed.with_extension("mcap.partial").exists());
}

#[test]
fn a_firmware_recording_has_its_decisions_and_replay_agrees_with_every_one() {
    let test = "a_firmware_recording_has_its_decisions";
    if !common::ready(
        test,
        &[firmware(BOARDS[0].1)],
        "run scripts/test.sh, which installs QEMU and builds the firmware",
    ) {
        return;
    }
    let (rec, json) = (tmp(FOLDER, "pil.mcap"), tmp(FOLDER, "pil.json"));
    let o = recorded(&["drive", "--sim", "--board", BOARDS[0].0], &rec, &[])
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let m = messages(&std::fs::read(&rec).unwrap());
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let episodes = report["episodes"].as_array().unwrap();
    let stopped = episodes.iter().filter(|e| e["stopped"] == true).count();
    let steps: usize = episodes
        .iter()
        .map(|e| e["steps"].as_u64().unwrap() as usize)
        .sum();
    // An episode cut off at its step limit counts max_steps, however many the firmware took.
    if stopped == episodes.len() {
        assert_eq!(m["/decision"].len(), steps);
    }
    assert!(!m["/decision"].is_empty());
    assert!(m["/episode"].iter().all(|e| e["goal_r"].is_number()));
    let mut replay = tools();
    replay
        .arg("replay")
        .arg(&rec)
        .arg("--blob")
        .arg(lidar_blob());
    let r = replay.output().unwrap();
    let out = text(&r);
    assert!(r.status.success(), "{out}");
    let n = m["/decision"].len();
    assert!(
        out.contains(&format!("{n} decisions: {n} agree (100.00%)")),
        "{out}"
    );
}
