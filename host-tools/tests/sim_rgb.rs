//! The RGB path of `policy-tools sim`: the rendered view -> the candle ViT (the repo's small
//! random-weight DINOv2 fixture) -> the features a CAP blob of that shape expects -> link ->
//! Controller. A short closed-loop run is deterministic, its features are `extract`'s on the
//! same rendered image, and the CLI runs the path end to end.

mod common;

use common::cli::{extract_cmd, repo, tools};
use std::path::PathBuf;

use half::f16;
use policy_core::{AlignedBuf, Model, Projector};
use safetensors::SafeTensors;
use sim::config::{EpisodeConfig, SimConfig};
use sim::deployed::FeatureSource;
use sim::episode::sample;
use sim::plant::Plant;
use sim::run::{run_with_features, AgentKind, RunConfig};
use sim::world::generate::{generate, GeneratorConfig};
use sim::world::World;
use sim_camera::{view_of, ViewEncoder};
use test_support::{Init, Rng};

fn vit(file: &str) -> PathBuf {
    repo("weights/vit").join(file)
}

fn tmp(name: &str) -> PathBuf {
    common::tmp("policy-tools-sim-rgb", name)
}

fn encoder() -> ViewEncoder {
    ViewEncoder::load(
        "dinov2-fixture",
        &vit("dinov2.safetensors"),
        Some(&vit("dinov2_config.json")),
    )
    .unwrap()
}

/// A CAP K=2 blob for the fixture ViT's frames: 56 x 84 input, 14-pixel patches, no
/// registers -> 4 x 6 = 24 tokens of 32.
fn blob() -> AlignedBuf {
    let config = test_support::small_agent(
        Projector::CrossAttention {
            queries: 2,
            heads: 2,
        },
        24,
        32,
    );
    AlignedBuf::from_bytes(&test_support::random_blob(&config, 11, &Init::DRIVING))
}

fn sim_config() -> SimConfig {
    SimConfig {
        episode: EpisodeConfig {
            max_steps: 12,
            ..Default::default()
        },
        ..SimConfig::default()
    }
}

#[test]
fn a_closed_loop_run_through_the_vit_is_deterministic() {
    let blob = blob();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let sim = sim_config();
    let worlds = vec![World::new(
        "gen3",
        generate(3, &GeneratorConfig::default()),
        &sim.robot,
    )];
    let rc = RunConfig {
        supervisor: sim.supervisor(),
        sim,
        agent: AgentKind::Policy,
        episodes: 2,
        seed: 5,
        line: None,
        link_faults: Default::default(),
    };
    let mut e = encoder();
    e.check(&model).unwrap();
    let mut run = || {
        run_with_features(&worlds, &rc, Some(&model), Some(&mut e), |_| {})
            .unwrap()
            .to_json()
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b);
    // The policy did step on the ViT's features, and not as on the synthetic ones.
    let synthetic = sim::run::run(&worlds, &rc, Some(&model), |_| {})
        .unwrap()
        .to_json();
    assert!(a.contains("\"steps\""));
    assert_ne!(a, synthetic, "the ViT path changed nothing");
}

#[test]
fn the_loops_features_are_extracts_on_the_same_rendered_image() {
    let sim = sim_config();
    let world = World::new("gen4", generate(4, &GeneratorConfig::default()), &sim.robot);
    let spec = sample(&world, &sim.episode, &mut Rng::new(1)).unwrap();
    let plant = Plant::new(&world, &spec, &sim, Rng::new(2));
    let mut e = encoder();
    let in_loop = e.features(&plant, 0).unwrap();

    let png = tmp("view.png");
    view_of(&plant).save(&png).unwrap();
    let out = tmp("view_features.safetensors");
    let status = extract_cmd(
        "dinov2-fixture",
        Some(&vit("dinov2_config.json")),
        &vit("dinov2.safetensors"),
        &png,
        &out,
    )
    .output()
    .unwrap();
    assert!(status.status.success(), "{status:?}");
    let bytes = std::fs::read(&out).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let f = st.tensor("features").unwrap();
    assert_eq!(f.shape(), &[1, 24, 32]);
    let extracted: Vec<u8> = f
        .data()
        .chunks_exact(4)
        .flat_map(|c| {
            let v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            f16::from_f32(v).to_le_bytes()
        })
        .collect();
    assert_eq!(in_loop.len(), 24 * 32 * 2);
    assert_eq!(in_loop, extracted);
}

#[test]
fn the_cli_runs_the_rgb_path_and_refuses_a_mismatched_blob() {
    let blob_path = tmp("rgb.blob");
    std::fs::write(&blob_path, blob().as_bytes()).unwrap();
    let config = tmp("sim_config.json");
    std::fs::write(&config, sim_config().to_json()).unwrap();
    let run = |weights: &str, vit_config: &str| {
        tools()
            .args(["sim", "--episodes", "1", "--generate", "1", "--blob"])
            .arg(&blob_path)
            .arg("--config")
            .arg(&config)
            .args(["--encoder", &format!("{}-fixture", &weights[..6])])
            .arg("--weights")
            .arg(vit(weights))
            .arg("--vit-config")
            .arg(vit(vit_config))
            .output()
            .unwrap()
    };
    let ok = run("dinov2.safetensors", "dinov2_config.json");
    assert!(ok.status.success(), "{ok:?}");
    assert!(String::from_utf8_lossy(&ok.stdout).contains("| SR |"));
    // DINOv3's fixture gives 3 x 5 patches + 4 registers = 19 tokens: refused, by name.
    let bad = run("dinov3.safetensors", "dinov3_config.json");
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("24 tokens") && err.contains("19"), "{err}");
}
