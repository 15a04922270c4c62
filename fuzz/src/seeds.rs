//! Seed corpora, from the committed fixtures (`weights/fixtures/*`): blobs quantised from
//! their checkpoints, the checkpoints and traces themselves, and a session recorded from a
//! host talking to a small model.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use checkpoint_import::model_config::ModelSpec;
use checkpoint_import::trainer_checkpoint::Checkpoint;
use firmware_bridge::fec;
use firmware_bridge::host::LinkHost;
use firmware_bridge::wire::{
    BottleneckPart, Downlink, LidarSummary, LIDAR_NO_RETURN, LIDAR_SECTORS,
};
use firmware_bridge::ModelId;
use policy_core::{Activation, Config, Model, Projector};
use seeded::Rng;

pub fn fixtures_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/fixtures")
}

/// The fixture directories, in name order.
pub fn fixture_dirs() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(fixtures_dir())
        .map(|r| r.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    dirs.retain(|d| d.join("config.json").exists());
    dirs.sort();
    dirs
}

/// Every fixture's model spec, in [`fixture_dirs`] order.
pub fn specs() -> &'static [ModelSpec] {
    static SPECS: OnceLock<Vec<ModelSpec>> = OnceLock::new();
    SPECS.get_or_init(|| {
        fixture_dirs()
            .iter()
            .filter_map(|d| ModelSpec::load(&d.join("config.json")).ok())
            .collect()
    })
}

/// Blobs quantised from the fixtures' checkpoints.
pub fn blobs() -> Vec<Vec<u8>> {
    fixture_dirs()
        .iter()
        .filter_map(|d| {
            let spec = ModelSpec::load(&d.join("config.json")).ok()?;
            let ckpt = Checkpoint::load(&d.join("checkpoint.safetensors")).ok()?;
            quantize::quantize(&spec, &ckpt).ok().map(|q| q.blob)
        })
        .collect()
}

/// The checkpoints, prefixed with the byte [`crate::targets::checkpoint`] reads: bit 0 the
/// format, the rest the fixture's index (for the layout check).
pub fn checkpoints() -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    for (i, d) in fixture_dirs().iter().enumerate() {
        for (format, file) in [(0u8, "checkpoint.safetensors"), (1, "checkpoint.pt")] {
            if let Ok(bytes) = std::fs::read(d.join(file)) {
                let mut seed = vec![((i as u8) << 1) | format];
                seed.extend(bytes);
                out.push(seed);
            }
        }
    }
    out
}

/// The traces, prefixed with their fixture's index.
pub fn traces() -> Vec<Vec<u8>> {
    fixture_dirs()
        .iter()
        .enumerate()
        .filter_map(|(i, d)| {
            let bytes = std::fs::read(d.join("trace.safetensors")).ok()?;
            let mut seed = vec![i as u8];
            seed.extend(bytes);
            Some(seed)
        })
        .collect()
}

/// The model of the recorded session: small, CAP, so frames stream in chunks.
pub fn link_config() -> Config {
    Config {
        projector: Projector::CrossAttention {
            queries: 2,
            heads: 2,
        },
        tokens: 8,
        embed_dim: 16,
        visual_dim: 16,
        odom_dim: 8,
        num_actions: 28,
        action_embed_dim: 8,
        goal_dim: 8,
        hidden_size: 16,
        num_layers: 2,
        activation: Activation::Relu,
        has_value_head: false,
        reset_radius: 2.0,
    }
}

/// What a host sends over a short episode: Hello, goal, lidar, then per frame odometry, a
/// heartbeat and the features in chunks of two tokens; a bottleneck frame (whole, then in
/// parts); a model update's begin, chunks and finish; a Stop; a second Hello.
pub fn record_session(model: &Model<'_>, seed: u64) -> Vec<Vec<u8>> {
    let c = model.config();
    let mut rng = Rng::new(seed);
    let mut host = LinkHost::new();
    let id = ModelId::of_model(model);
    let mut p = vec![
        host.hello(1, id).expect("hello"),
        host.goal(1, 4.0, 0.3).expect("goal"),
        host.lidar(LidarSummary {
            ranges_mm: [LIDAR_NO_RETURN; LIDAR_SECTORS],
        })
        .expect("lidar"),
    ];
    for frame in 0..3u32 {
        p.push(
            host.odometry([0.2 * frame as f32, 0.0, 0.05, 0.4, 0.1])
                .expect("odometry"),
        );
        p.push(host.heartbeat(frame * 333).expect("heartbeat"));
        let features: Vec<u8> = (0..c.tokens * c.embed_dim)
            .flat_map(|_| half_bits(rng.symmetric(1.0)).to_le_bytes())
            .collect();
        p.extend(
            host.feature_packets(frame, &features, c.embed_dim, 2)
                .expect("features"),
        );
    }
    let values: Vec<f32> = (0..c.bottleneck().max(1))
        .map(|_| rng.symmetric(1.0))
        .collect();
    p.push(host.bottleneck(9, &values).expect("bottleneck"));
    // The same bottleneck in 3 + 2 parts (schema 6), data part 1 lost: rebuilt from parity.
    let parts = host.bottleneck_parts(10, &values, 3, 2).expect("parts");
    p.extend(
        parts
            .into_iter()
            .enumerate()
            .filter(|(r, _)| *r != 1)
            .map(|(_, x)| x),
    );
    // A model update's messages (schema 8): begin, two chunks, finish; the controller hands
    // each out to whoever holds the storage, the edits reorder and cut them.
    let meta: Vec<u8> = (0..76u8).collect();
    let sig = [0xA5u8; 64];
    p.push(host.update_begin(&meta, &sig).expect("update begin"));
    p.push(host.update_chunk(0, &[7; 300]).expect("update chunk"));
    p.push(host.update_chunk(300, &[9; 40]).expect("update chunk"));
    p.push(host.update_finish().expect("update finish"));
    // The host's stop (schema 7): the edits move it before the goal or the frames.
    p.push(host.stop(1).expect("stop"));
    p.push(host.hello(1, id).expect("hello"));
    p
}

/// Streams for [`crate::targets::parts`]: message bodies of bottleneck parts, each behind its
/// u16 LE length. Observations 1 to 4 of a 128-byte bottleneck in 3 + 2 parts: whole, two
/// parts lost, three lost (dropped), and reordered with a duplicate; one of 4 + 4 over 1 KiB.
pub fn part_streams() -> Vec<Vec<u8>> {
    let body = |frame, index, (k, m): (u8, u8), len: usize, data: &[u8]| {
        let msg = Downlink::BottleneckPart(BottleneckPart {
            frame,
            index,
            data_parts: k,
            parity_parts: m,
            len: len as u16,
            data,
        });
        let mut out = vec![0u8; data.len() + 32];
        let n = msg.emit(&mut out).expect("a part emits");
        let mut rec = (n as u16).to_le_bytes().to_vec();
        rec.extend_from_slice(&out[..n]);
        rec
    };
    let coded = |frame: u32, (k, m): (u8, u8), len: usize| -> Vec<Vec<u8>> {
        let part = BottleneckPart::part_len(len, usize::from(k));
        let mut rng = Rng::new(u64::from(frame));
        let mut buf: Vec<u8> = (0..usize::from(k + m) * part)
            .map(|i| if i < len { rng.next_u64() as u8 } else { 0 })
            .collect();
        fec::encode(usize::from(k), usize::from(m), part, &mut buf).expect("a code");
        buf.chunks(part)
            .enumerate()
            .map(|(r, d)| body(frame, r as u8, (k, m), len, d))
            .collect()
    };
    let pick = |parts: &[Vec<u8>], order: &[usize]| -> Vec<u8> {
        order.iter().flat_map(|&r| parts[r].clone()).collect()
    };
    let mut stream = Vec::new();
    stream.extend(pick(&coded(1, (3, 2), 128), &[0, 1, 2, 3, 4]));
    stream.extend(pick(&coded(2, (3, 2), 128), &[0, 3, 4]));
    stream.extend(pick(&coded(3, (3, 2), 128), &[2, 4]));
    stream.extend(pick(&coded(4, (3, 2), 128), &[4, 1, 1, 0]));
    let wide = pick(&coded(5, (4, 4), 1024), &[7, 6, 5, 4, 0]);
    vec![stream, wide]
}

/// f32 to f16 bits, round to nearest (the features' wire format).
fn half_bits(x: f32) -> u16 {
    half::f16::from_f32(x).to_bits()
}

/// Edit scripts for [`crate::targets::link`]: none (the genuine session) and a few edits.
pub fn link_scripts() -> Vec<Vec<u8>> {
    vec![
        vec![],
        vec![0, 5, 10, 0, 0x40],
        vec![2, 7, 0, 0, 0, 3, 1, 0, 0, 0],
        vec![4, 9, 0, 0, 0, 1, 12, 30, 0, 0xFF],
        vec![0x80, 3, 4, 0, 1, 5, 8, 2, 0, 0],
    ]
}
