//! Shared pieces of the integration tests: random checkpoints, the config space of the
//! property tests, one model of each projector kind, a model's buffers, the f64 reference, and
//! (in [`blobs`]) what the blob-refusal tests share.

#![allow(dead_code)]

pub mod blobs;
pub mod reference;

use checkpoint_import::model_config::ModelSpec;
use checkpoint_import::trainer_checkpoint::{expected_names, Array, Checkpoint};
use policy_core::{Activation, AttentionScore, Config, Conv1d, ConvStack, Model, Projector};
use test_support::Rng;

fn f16_round(x: f64) -> f64 {
    half::f16::from_f64(x).to_f64()
}

/// A random unfolded checkpoint for `spec`, values exact in f16 so that only the folding and
/// the arithmetic separate the runtime from the reference. Scales follow a trainer's init
/// (1/sqrt(fan-in)), with the queries and the cosine scale larger so the softmax is peaked.
pub fn random_checkpoint(spec: &ModelSpec, seed: u64) -> Checkpoint {
    let mut rng = Rng::new(seed);
    let mut ckpt = Checkpoint::default();
    for (name, shape) in expected_names(spec) {
        let n: usize = shape.iter().product();
        let fan_in = shape.last().copied().unwrap_or(1).max(1) as f64;
        let scale = if name.ends_with("queries") || name.ends_with("mean") {
            1.0
        } else if name.ends_with("logit_scale") {
            8.0
        } else if name.contains("memory") {
            2.0 / fan_in.sqrt()
        } else {
            1.5 / fan_in.sqrt()
        };
        let data = (0..n)
            .map(|_| f16_round(rng.uniform() as f64 * scale))
            .collect();
        ckpt.tensors.insert(name, Array::new(shape, data));
    }
    ckpt
}

/// One of each projector kind (PAP with both scores), the streaming kinds first, SAP last.
pub const KINDS: [Projector; 6] = [
    Projector::CrossAttention {
        queries: 2,
        heads: 4,
    },
    Projector::PureAttention {
        queries: 3,
        score: AttentionScore::Dot,
    },
    Projector::PureAttention {
        queries: 1,
        score: AttentionScore::Cosine,
    },
    Projector::LinearPatchwise { dim: 4 },
    Projector::Pca { components: 4 },
    Projector::SelfAttention {
        qk_dim: 8,
        value_dim: 2,
    },
];

/// The kinds of [`KINDS`] that take tokens one at a time: all but SAP.
pub const STREAMING: &[Projector] = KINDS.split_at(5).0;

/// The agent the step tests run with `projector`: 10 tokens of 16, a GRU of 12.
pub fn step_config(projector: Projector) -> Config {
    Config {
        tokens: 10,
        embed_dim: 16,
        visual_dim: 20,
        odom_dim: 8,
        action_embed_dim: 4,
        goal_dim: 8,
        hidden_size: 12,
        ..Config::paper(projector)
    }
}

/// The scratch and the hidden state `model` asks for, zeroed.
pub fn buffers(model: &Model<'_>) -> (Vec<f32>, Vec<f32>) {
    let req = model.requirements();
    (vec![0f32; req.scratch_f32], vec![0f32; req.hidden_f32])
}

/// ViT-like features: smooth per-token values plus a few large outlier channels.
pub fn vit_like_frame(config: &Config, rng: &mut Rng) -> Vec<f32> {
    let (p, e) = (config.tokens, config.embed_dim);
    let mut f = vec![0f32; p * e];
    for t in 0..p {
        for c in 0..e {
            let outlier = if c % 7 == 3 { 12.0 } else { 1.0 };
            f[t * e + c] = rng.uniform() * outlier;
        }
    }
    f
}

/// The config space the property tests draw from.
/// A draw of the property tests: (projector kind, E, P, readouts K/D/C, H, layers, activation,
/// value head).
pub type Draw = (u8, usize, usize, usize, usize, usize, u8, bool);

/// A lidar encoder of 1..=3 convs drawn from `k`, over `beams`: kernels narrowed where the
/// circular padding would exceed the input (as PyTorch refuses it).
fn lidar_convs(k: usize, beams: usize) -> ConvStack {
    let mut len = beams;
    let layers: Vec<Conv1d> = (0..1 + k % 3)
        .map(|i| {
            let kernel = [5, 3, 1, 7][(k + i) % 4].min(2 * len + 1);
            let conv = Conv1d {
                channels: [3, k + 1, 2 * k, 4][(k + i) % 4],
                kernel,
                stride: [1, 2, 3][(k + 2 * i) % 3],
            };
            len = conv.output_length(len);
            conv
        })
        .collect();
    ConvStack::new(&layers).expect("at most 3 layers")
}

pub fn config_from((kind, e, p, k, h, layers, act, value): Draw) -> Config {
    // The lidar encoder reads one range per beam; its scans are longer than a ViT frame.
    let (e, p) = if kind % 7 == 6 {
        (1, 6 * p + 2)
    } else {
        (e, p)
    };
    let projector = match kind % 7 {
        0 => Projector::CrossAttention {
            queries: k,
            heads: [1, 2, 4][k % 3],
        },
        1 => Projector::PureAttention {
            queries: k,
            score: AttentionScore::Dot,
        },
        2 => Projector::PureAttention {
            queries: k,
            score: AttentionScore::Cosine,
        },
        3 => Projector::LinearPatchwise { dim: k },
        4 => Projector::Pca { components: k },
        5 => Projector::SelfAttention {
            qk_dim: [4, 16, 6][k % 3],
            value_dim: k,
        },
        _ => Projector::Lidar {
            convs: lidar_convs(k, p),
        },
    };
    Config {
        projector,
        tokens: p,
        embed_dim: e,
        visual_dim: 12 + h,
        odom_dim: 6,
        num_actions: 28,
        action_embed_dim: 5,
        goal_dim: 7,
        hidden_size: h,
        num_layers: layers,
        activation: [
            Activation::Relu,
            Activation::Tanh,
            Activation::Gelu,
            Activation::Identity,
        ][act as usize % 4],
        has_value_head: value,
        reset_radius: 2.0,
    }
}

pub fn spec_for(config: Config) -> ModelSpec {
    ModelSpec {
        config,
        actions: ModelSpec::paper_actions(),
    }
}
