//! `drive`'s RGB path (issue 24): the ViT on the host, the PAP bottleneck computed there and
//! sent over the link, the controller deciding on it. On the committed frame set
//! (`host-tools/tests/frames`, from `scripts/make_test_frames.py`), `drive --images` decides
//! exactly as `extract`'s features stepped through policy-core offline; its bad inputs are
//! refused by name with nothing written; `drive --sim --encoder --record` carries the camera
//! frames that `maps --recording` draws on, and the host's bottleneck drives the same
//! episodes as the controller's own projector.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::cli::{assert_bad_input, extract_cmd, repo, text, tools};
use half::f16;
use policy_core::Projector;
use policy_core::{AlignedBuf, AttentionScore, Episode, Features, Model, Odometry, PolarGoal};
use safetensors::SafeTensors;
use serde_json::Value;
use sim::config::{EpisodeConfig, SimConfig};
use test_support::Init;

fn vit(file: &str) -> PathBuf {
    repo("weights/vit").join(file)
}

fn tmp(name: &str) -> PathBuf {
    common::tmp("policy-tools-drive-vit", name)
}

fn frames() -> PathBuf {
    repo("host-tools/tests/frames")
}

/// A PAP K=4 agent for the fixture ViT's frames: 56 x 84 input, 14-pixel patches -> 24
/// tokens of 32.
fn blob() -> PathBuf {
    let config = test_support::small_agent(
        Projector::PureAttention {
            queries: 4,
            score: AttentionScore::Dot,
        },
        24,
        32,
    );
    let path = tmp("pap_k4.blob");
    std::fs::write(
        &path,
        test_support::random_blob(&config, 24, &Init::DRIVING),
    )
    .unwrap();
    path
}

/// `drive` with the fixture ViT and `blob`, then `args`.
fn drive(blob: &Path, args: &[&str]) -> Output {
    tools()
        .arg("drive")
        .args(args)
        .args(["--encoder", "dinov2-fixture", "--weights"])
        .arg(vit("dinov2.safetensors"))
        .arg("--vit-config")
        .arg(vit("dinov2_config.json"))
        .arg("--blob")
        .arg(blob)
        .output()
        .unwrap()
}

/// `extract`'s features of one image as the link carries them (f16 little-endian).
fn extracted(image: &Path) -> Vec<u8> {
    let out = tmp(&format!(
        "{}.safetensors",
        image.file_stem().unwrap().to_string_lossy()
    ));
    let o = extract_cmd(
        "dinov2-fixture",
        Some(&vit("dinov2_config.json")),
        &vit("dinov2.safetensors"),
        image,
        &out,
    )
    .output()
    .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let bytes = std::fs::read(&out).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let f = st.tensor("features").unwrap();
    assert_eq!(f.shape(), &[1, 24, 32]);
    f.data()
        .chunks_exact(4)
        .flat_map(|c| f16::from_f32(f32::from_le_bytes([c[0], c[1], c[2], c[3]])).to_le_bytes())
        .collect()
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn drive_on_frames_decides_as_extract_and_policy_core_offline() {
    let blob = blob();
    let out = tmp("images.json");
    let o = drive(
        &blob,
        &[
            "--images",
            frames().to_str().unwrap(),
            "--goal",
            "4,0.5",
            "--json",
            out.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("bottleneck (the projector on the host)"),
        "{}",
        text(&o)
    );
    // Every frame decided on in its window: no DecisionMissed, nor any other fault.
    assert!(!text(&o).contains("fault raised"), "{}", text(&o));
    let report = json(&out);
    assert_eq!(report["host_bottleneck"], true);
    let decisions = report["decisions"].as_array().unwrap();
    let images: Vec<PathBuf> = report["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| frames().join(n.as_str().unwrap()))
        .collect();
    assert_eq!(images.len(), 4);
    assert_eq!(decisions.len(), 4, "one decision a frame");

    // Offline: extract's features of each frame, stepped through policy-core in order from
    // the same goal with the odometry drive sent (zero).
    let bytes = AlignedBuf::from_bytes(&std::fs::read(&blob).unwrap());
    let model = Model::from_bytes(bytes.as_bytes()).unwrap();
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut episode = Episode::new(model.config(), &mut hidden).unwrap();
    episode.start(PolarGoal { r: 4.0, phi: 0.5 }).unwrap();
    let zero = Odometry {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
        v: 0.0,
        w: 0.0,
    };
    let mut actions = Vec::new();
    for (k, (image, d)) in images.iter().zip(decisions).enumerate() {
        assert_eq!(d["frame"], k as u64);
        let features = extracted(image);
        let step = model
            .step(
                &mut scratch,
                &mut episode,
                Features::F16Le(&features),
                &zero,
            )
            .unwrap();
        assert_eq!(d["action"], step.action as u64, "frame {k}");
        let logits: Vec<f32> = d["logits"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        assert_eq!(logits, step.logits(), "frame {k}: the logits, bit for bit");
        actions.push(step.action);
    }

    // The features over the link instead (the controller runs the projector): the same.
    let out2 = tmp("images_features.json");
    let o = drive(
        &blob,
        &[
            "--images",
            frames().to_str().unwrap(),
            "--goal",
            "4,0.5",
            "--features-on-link",
            "--json",
            out2.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    let again = json(&out2);
    assert_eq!(again["host_bottleneck"], false);
    assert_eq!(again["decisions"], report["decisions"]);
}

#[test]
fn bad_frame_sources_are_named_and_nothing_is_written() {
    let blob = blob();
    let out = tmp("bad.json");
    let missing = tmp("no_such_dir");
    let o = drive(
        &blob,
        &[
            "--images",
            missing.to_str().unwrap(),
            "--json",
            out.to_str().unwrap(),
        ],
    );
    assert_bad_input(&o, "--images");
    assert_bad_input(&o, "no_such_dir");

    let empty = tmp("empty_dir");
    std::fs::create_dir_all(&empty).unwrap();
    std::fs::write(empty.join("notes.txt"), "not a frame").unwrap();
    let o = drive(
        &blob,
        &[
            "--images",
            empty.to_str().unwrap(),
            "--json",
            out.to_str().unwrap(),
        ],
    );
    assert_bad_input(&o, "no frames");

    // The third of four frames does not decode: the run ends there, exit 2, no JSON.
    let broken = tmp("broken_dir");
    std::fs::create_dir_all(&broken).unwrap();
    for f in ["frame_00.png", "frame_01.png", "frame_03.png"] {
        std::fs::copy(frames().join(f), broken.join(f)).unwrap();
    }
    std::fs::write(broken.join("frame_02.png"), b"\x89PNG\r\n\x1a\ncut short").unwrap();
    let o = drive(
        &blob,
        &[
            "--images",
            broken.to_str().unwrap(),
            "--json",
            out.to_str().unwrap(),
        ],
    );
    assert_bad_input(&o, "frame 2");
    assert_bad_input(&o, "frame_02.png");
    assert!(!out.exists(), "a JSON was written");
    assert!(!out.with_extension("json.partial").exists());

    // A file where the directory should be.
    let o = drive(
        &blob,
        &["--images", frames().join("frame_00.png").to_str().unwrap()],
    );
    assert_bad_input(&o, "not a directory");
    // The ViT needs its weights.
    let o = tools()
        .args(["drive", "--images"])
        .arg(frames())
        .args(["--encoder", "dinov2-vits14", "--blob"])
        .arg(&blob)
        .output()
        .unwrap();
    assert_bad_input(&o, "--weights FILE or --random-vit");
}

fn sim_config() -> PathBuf {
    let config = SimConfig {
        episode: EpisodeConfig {
            max_steps: 6,
            ..Default::default()
        },
        ..SimConfig::default()
    };
    let path = tmp("sim_config.json");
    std::fs::write(&path, config.to_json()).unwrap();
    path
}

#[test]
fn a_sim_drive_records_its_camera_and_maps_draws_from_the_recording() {
    let blob = blob();
    let config = sim_config();
    let rec = tmp("rgb.mcap");
    let report = tmp("rgb.json");
    let sim_args = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = [
            "--sim",
            "--episodes",
            "1",
            "--generate",
            "1",
            "--seed",
            "3",
            "--config",
            config.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let args = sim_args(&[
        "--record",
        rec.to_str().unwrap(),
        "--json",
        report.to_str().unwrap(),
    ]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = drive(&blob, &args);
    assert!(o.status.success(), "{}", text(&o));
    let out = text(&o);
    for row in [
        "ViT (candle",
        "bottleneck (the projector on the host)",
        "frame sent",
    ] {
        assert!(out.contains(row), "no `{row}` in:\n{out}");
    }
    let frames = recording::camera_frames(&rec).unwrap();
    let steps = json(&report)["episodes"][0]["steps"].as_u64().unwrap() as usize;
    assert!(
        steps >= 1 && frames.len() >= steps,
        "{} frames, {steps} steps",
        frames.len()
    );
    assert!(frames
        .iter()
        .all(|f| f.rgb.len() == (f.width * f.height * 3) as usize));

    // The controller running the projector on the features decides the same episode.
    let report2 = tmp("rgb_features.json");
    let args = sim_args(&["--features-on-link", "--json", report2.to_str().unwrap()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = drive(&blob, &args);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(json(&report)["episodes"], json(&report2)["episodes"]);

    // Paced to the wall clock (2 s here), the ViT on its own thread: the run completes and
    // reports its deadlines (what they are depends on the machine; nothing here asserts it).
    let args = sim_args(&["--real-time"]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = drive(&blob, &args);
    assert!(o.status.success(), "{}", text(&o));
    for line in ["real-time pacing: ", "the ViT on its own thread: "] {
        assert!(text(&o).contains(line), "no `{line}` in:\n{}", text(&o));
    }

    let maps = tmp("maps_out");
    let o = tools()
        .args(["maps", "--blob"])
        .arg(&blob)
        .args(["--encoder", "dinov2-fixture", "--weights"])
        .arg(vit("dinov2.safetensors"))
        .arg("--config")
        .arg(vit("dinov2_config.json"))
        .arg("--recording")
        .arg(&rec)
        .arg("-o")
        .arg(&maps)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let drawn = format!("{} frame(s), 4 map(s) each", frames.len());
    assert!(text(&o).contains(&drawn), "{}", text(&o));
    let pngs = std::fs::read_dir(maps.join("frames")).unwrap().count();
    assert_eq!(pngs, frames.len());

    // A recording cut short is refused by name.
    let cut = tmp("cut.mcap");
    let bytes = std::fs::read(&rec).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let o = tools()
        .args(["maps", "--blob"])
        .arg(&blob)
        .args(["--encoder", "dinov2-fixture", "--weights"])
        .arg(vit("dinov2.safetensors"))
        .arg("--config")
        .arg(vit("dinov2_config.json"))
        .arg("--recording")
        .arg(&cut)
        .arg("-o")
        .arg(tmp("maps_cut"))
        .output()
        .unwrap();
    assert_bad_input(&o, "cut short");
}
