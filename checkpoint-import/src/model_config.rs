//! `config.json`: the trainer's description of the agent (weights/README.md, section 1), read
//! into a `policy_core::Config` plus the action table.

use std::path::Path;

use policy_core::{Activation, AttentionScore, Config, Conv1d, ConvStack, Projector};
use serde::Deserialize;

use crate::error::{ImportError, SpecError};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    projector: RawProjector,
    tokens: usize,
    embed_dim: usize,
    #[serde(default = "d1024")]
    visual_dim: usize,
    #[serde(default = "d64")]
    odom_dim: usize,
    #[serde(default = "d32")]
    action_embed_dim: usize,
    #[serde(default = "d64")]
    goal_dim: usize,
    hidden_size: usize,
    #[serde(default = "d2")]
    num_layers: usize,
    #[serde(default = "relu")]
    activation: String,
    #[serde(default)]
    has_value_head: bool,
    #[serde(default = "radius")]
    reset_radius: f32,
    actions: Vec<[f32; 2]>,
}

fn d1024() -> usize {
    1024
}
fn d64() -> usize {
    64
}
fn d32() -> usize {
    32
}
fn d2() -> usize {
    2
}
fn relu() -> String {
    "relu".into()
}
fn radius() -> f32 {
    2.0
}
fn four() -> usize {
    4
}
fn dot() -> String {
    "dot".into()
}

#[derive(Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
enum RawProjector {
    Cap {
        queries: usize,
        #[serde(default = "four")]
        heads: usize,
    },
    Pap {
        queries: usize,
        #[serde(default = "dot")]
        score: String,
    },
    Lpr {
        dim: usize,
    },
    Pca {
        components: usize,
    },
    Sap {
        qk_dim: usize,
        #[serde(default = "four")]
        value_dim: usize,
    },
    Lidar {
        channels: Vec<usize>,
        kernels: Vec<usize>,
        strides: Vec<usize>,
    },
}

/// The lidar encoder's layers from config.json's three parallel lists.
fn conv_stack(
    channels: &[usize],
    kernels: &[usize],
    strides: &[usize],
) -> Result<ConvStack, SpecError> {
    let layers: Vec<Conv1d> = channels
        .iter()
        .zip(kernels)
        .zip(strides)
        .map(|((&channels, &kernel), &stride)| Conv1d {
            channels,
            kernel,
            stride,
        })
        .collect();
    let mismatch = SpecError::ConvLayers {
        channels: channels.len(),
        kernels: kernels.len(),
        strides: strides.len(),
        max: policy_core::config::MAX_CONV_LAYERS,
    };
    if kernels.len() != channels.len() || strides.len() != channels.len() {
        return Err(mismatch);
    }
    ConvStack::new(&layers).ok_or(mismatch)
}

/// A config and its action table: what the trainer chose.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelSpec {
    pub config: Config,
    pub actions: Vec<[f32; 2]>,
}

impl ModelSpec {
    pub fn from_json(text: &str) -> Result<Self, SpecError> {
        let raw: Raw = serde_json::from_str(text)?;
        let projector = match raw.projector {
            RawProjector::Cap { queries, heads } => Projector::CrossAttention { queries, heads },
            RawProjector::Pap { queries, score } => Projector::PureAttention {
                queries,
                score: match score.as_str() {
                    "dot" => AttentionScore::Dot,
                    "cosine" => AttentionScore::Cosine,
                    other => return Err(SpecError::UnknownScore(other.into())),
                },
            },
            RawProjector::Lpr { dim } => Projector::LinearPatchwise { dim },
            RawProjector::Pca { components } => Projector::Pca { components },
            RawProjector::Sap { qk_dim, value_dim } => {
                Projector::SelfAttention { qk_dim, value_dim }
            }
            RawProjector::Lidar {
                channels,
                kernels,
                strides,
            } => Projector::Lidar {
                convs: conv_stack(&channels, &kernels, &strides)?,
            },
        };
        let activation = match raw.activation.as_str() {
            "relu" => Activation::Relu,
            "tanh" => Activation::Tanh,
            "gelu" => Activation::Gelu,
            "identity" => Activation::Identity,
            other => return Err(SpecError::UnknownActivation(other.into())),
        };
        let config = Config {
            projector,
            tokens: raw.tokens,
            embed_dim: raw.embed_dim,
            visual_dim: raw.visual_dim,
            odom_dim: raw.odom_dim,
            num_actions: raw.actions.len(),
            action_embed_dim: raw.action_embed_dim,
            goal_dim: raw.goal_dim,
            hidden_size: raw.hidden_size,
            num_layers: raw.num_layers,
            activation,
            has_value_head: raw.has_value_head,
            reset_radius: raw.reset_radius,
        };
        config.validate().map_err(SpecError::Invalid)?;
        if raw.actions.iter().flatten().any(|v| !v.is_finite()) {
            return Err(SpecError::NonFiniteAction);
        }
        Ok(ModelSpec {
            config,
            actions: raw.actions,
        })
    }

    pub fn load(path: &Path) -> Result<Self, ImportError> {
        let bytes = host_files::read_input("config", path)?;
        let config_error = |source| ImportError::Config {
            path: path.to_path_buf(),
            source,
        };
        let text = String::from_utf8(bytes).map_err(|_| config_error(SpecError::NotUtf8))?;
        Self::from_json(&text).map_err(config_error)
    }

    /// The paper's 28 actions: v in {0, 0.2, 0.4, 0.7} (outer) x w in {-3..3} (inner).
    pub fn paper_actions() -> Vec<[f32; 2]> {
        let mut a = Vec::with_capacity(28);
        for v in [0.0, 0.2, 0.4, 0.7] {
            for w in -3..=3 {
                a.push([v, w as f32]);
            }
        }
        a
    }
}
