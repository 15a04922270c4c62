//! The model configuration: every dimension and choice the firmware must agree on with the
//! trainer. It travels inside the blob, so the firmware never hard-codes what the trainer chose.

use crate::error::ConfigError;

/// Odometry input: x, y, theta, v, w relative to the episode start.
pub const ODOM_INPUTS: usize = 5;
/// Goal input: r, cos phi, sin phi.
pub const GOAL_INPUTS: usize = 3;
/// The auxiliary head estimates the relative goal (2 values).
pub const AUX_OUTPUTS: usize = 2;

/// Upper bounds that keep every size computation far from overflow and let callers size
/// fixed arrays. They are far above the paper's configuration.
pub const MAX_LAYERS: usize = 4;
pub const MAX_ACTIONS: usize = 64;
pub const MAX_TOKENS: usize = 4096;
pub const MAX_EMBED: usize = 4096;
pub const MAX_WIDTH: usize = 8192;
pub const MAX_READOUTS: usize = 64;
pub const MAX_HEADS: usize = 64;

/// How PAP scores a token against a query.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AttentionScore {
    /// `(W_q q + b_q) . (W_k F_p + b_k) / sqrt(E)`, the paper's main form.
    Dot,
    /// `logit_scale * cos(q, F_p)`, the supplementary's variant.
    Cosine,
}

/// The projector between the ViT tokens and the GRU, with its own parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Projector {
    /// CAP: K learned queries, multi-head cross-attention, values pooled.
    CrossAttention { queries: usize, heads: usize },
    /// PAP: K single-head attention maps, no values.
    PureAttention {
        queries: usize,
        score: AttentionScore,
    },
    /// LPR: a linear map E -> D per token.
    LinearPatchwise { dim: usize },
    /// PCA: each centred token projected on C fixed components.
    Pca { components: usize },
    /// SAP: self-attention over the tokens, values of `value_dim` per token. Needs the whole frame.
    SelfAttention { qk_dim: usize, value_dim: usize },
}

impl Projector {
    /// Blob code of the kind (weights/README.md, config record).
    pub const fn code(&self) -> u8 {
        match self {
            Projector::CrossAttention { .. } => 1,
            Projector::PureAttention { .. } => 2,
            Projector::LinearPatchwise { .. } => 3,
            Projector::Pca { .. } => 4,
            Projector::SelfAttention { .. } => 5,
        }
    }

    pub const fn name(&self) -> &'static str {
        match self {
            Projector::CrossAttention { .. } => "cap",
            Projector::PureAttention { .. } => "pap",
            Projector::LinearPatchwise { .. } => "lpr",
            Projector::Pca { .. } => "pca",
            Projector::SelfAttention { .. } => "sap",
        }
    }

    /// Whether tokens can be consumed one at a time. SAP compares every token with every other.
    pub const fn streams(&self) -> bool {
        !matches!(self, Projector::SelfAttention { .. })
    }
}

/// Activation of the odometry and goal MLPs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    Relu,
    Tanh,
    /// The erf form, as `nn.GELU()` computes it.
    Gelu,
    Identity,
}

impl Activation {
    pub const fn code(self) -> u8 {
        match self {
            Activation::Relu => 0,
            Activation::Tanh => 1,
            Activation::Gelu => 2,
            Activation::Identity => 3,
        }
    }

    pub const fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Activation::Relu),
            1 => Some(Activation::Tanh),
            2 => Some(Activation::Gelu),
            3 => Some(Activation::Identity),
            _ => None,
        }
    }
}

/// Everything about the agent's shape. Built by the quantizer, read back from the blob.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Config {
    pub projector: Projector,
    /// P: tokens per frame (patch + register tokens).
    pub tokens: usize,
    /// E: width of a token.
    pub embed_dim: usize,
    /// Width of the projector's output (1024 in the paper).
    pub visual_dim: usize,
    pub odom_dim: usize,
    pub num_actions: usize,
    pub action_embed_dim: usize,
    pub goal_dim: usize,
    /// H of the GRU.
    pub hidden_size: usize,
    pub num_layers: usize,
    pub activation: Activation,
    pub has_value_head: bool,
    /// Distance to the goal below which the episode resets (2 m in the paper).
    pub reset_radius: f32,
}

impl Config {
    /// The paper's CAP K=4 agent (E=768, P=256, H=1024), with the given projector.
    pub const fn paper(projector: Projector) -> Self {
        Config {
            projector,
            tokens: 256,
            embed_dim: 768,
            visual_dim: 1024,
            odom_dim: 64,
            num_actions: 28,
            action_embed_dim: 32,
            goal_dim: 64,
            hidden_size: 1024,
            num_layers: 2,
            activation: Activation::Relu,
            has_value_head: true,
            reset_radius: 2.0,
        }
    }

    /// Width of the GRU's first-layer input: [visual, odometry, action, goal].
    pub const fn gru_input(&self) -> usize {
        self.visual_dim + self.odom_dim + self.action_embed_dim + self.goal_dim
    }

    /// Width of the projector's bottleneck: the vector its final linear layer reads.
    /// CAP: K x E pooled values; PAP: K x P maps; LPR/PCA: P x D; SAP: P x value_dim.
    pub const fn bottleneck(&self) -> usize {
        match self.projector {
            Projector::CrossAttention { queries, .. } => queries * self.embed_dim,
            Projector::PureAttention { queries, .. } => queries * self.tokens,
            Projector::LinearPatchwise { dim } => self.tokens * dim,
            Projector::Pca { components } => self.tokens * components,
            Projector::SelfAttention { value_dim, .. } => self.tokens * value_dim,
        }
    }

    /// Checks every field against the limits, so later size arithmetic cannot overflow.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let dims = [
            ("tokens", self.tokens, MAX_TOKENS),
            ("embed_dim", self.embed_dim, MAX_EMBED),
            ("visual_dim", self.visual_dim, MAX_WIDTH),
            ("odom_dim", self.odom_dim, MAX_WIDTH),
            ("num_actions", self.num_actions, MAX_ACTIONS),
            ("action_embed_dim", self.action_embed_dim, MAX_WIDTH),
            ("goal_dim", self.goal_dim, MAX_WIDTH),
            ("hidden_size", self.hidden_size, MAX_WIDTH),
            ("num_layers", self.num_layers, MAX_LAYERS),
        ];
        for (field, value, max) in dims {
            if value == 0 || value > max {
                return Err(ConfigError::OutOfRange { field, value, max });
            }
        }
        let readout = |field, value| {
            if value == 0 || value > MAX_READOUTS {
                Err(ConfigError::OutOfRange {
                    field,
                    value,
                    max: MAX_READOUTS,
                })
            } else {
                Ok(())
            }
        };
        match self.projector {
            Projector::CrossAttention { queries, heads } => {
                readout("queries", queries)?;
                if heads == 0 || heads > MAX_HEADS {
                    return Err(ConfigError::OutOfRange {
                        field: "heads",
                        value: heads,
                        max: MAX_HEADS,
                    });
                }
                if !self.embed_dim.is_multiple_of(heads) {
                    return Err(ConfigError::HeadsDoNotDivide {
                        embed_dim: self.embed_dim,
                        heads,
                    });
                }
            }
            Projector::PureAttention { queries, .. } => readout("queries", queries)?,
            Projector::LinearPatchwise { dim } => readout("dim", dim)?,
            Projector::Pca { components } => readout("components", components)?,
            Projector::SelfAttention { qk_dim, value_dim } => {
                readout("value_dim", value_dim)?;
                if qk_dim == 0 || qk_dim > MAX_EMBED {
                    return Err(ConfigError::OutOfRange {
                        field: "qk_dim",
                        value: qk_dim,
                        max: MAX_EMBED,
                    });
                }
            }
        }
        if !(self.reset_radius.is_finite() && self.reset_radius >= 0.0) {
            return Err(ConfigError::BadResetRadius);
        }
        Ok(())
    }
}
