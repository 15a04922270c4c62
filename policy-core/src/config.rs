//! The model configuration: every dimension and choice the firmware must agree on with the
//! trainer. It travels inside the blob, so the firmware never hard-codes what the trainer chose.

use crate::error::ConfigError;

pub use crate::limits::{
    AUX_OUTPUTS, GOAL_INPUTS, MAX_ACTIONS, MAX_CONV_CHANNELS, MAX_CONV_KERNEL, MAX_CONV_LAYERS,
    MAX_CONV_STRIDE, MAX_EMBED, MAX_HEADS, MAX_LAYERS, MAX_READOUTS, MAX_TOKENS, MAX_WIDTH,
    ODOM_INPUTS,
};

/// How PAP scores a token against a query.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AttentionScore {
    /// `(W_q q + b_q) . (W_k F_p + b_k) / sqrt(E)`, the paper's main form.
    Dot,
    /// `logit_scale * cos(q, F_p)`, the supplementary's variant.
    Cosine,
}

/// One 1D convolution of the lidar encoder: `channels` outputs, an odd `kernel` padded by
/// `kernel / 2` on both sides (circularly), `stride`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Conv1d {
    pub channels: usize,
    pub kernel: usize,
    pub stride: usize,
}

impl Conv1d {
    /// Output length over `length` inputs: `floor((L + 2 (k / 2) - k) / s) + 1`.
    pub const fn output_length(&self, length: usize) -> usize {
        match (length + 2 * (self.kernel / 2)).checked_sub(self.kernel) {
            Some(span) if self.stride > 0 => span / self.stride + 1,
            _ => 0,
        }
    }
}

/// The lidar encoder's convolutions, in order (at most [`MAX_CONV_LAYERS`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvStack {
    layers: [Conv1d; MAX_CONV_LAYERS],
    len: usize,
}

impl ConvStack {
    /// The stack of `layers`; `None` for more than [`MAX_CONV_LAYERS`] (the values are
    /// checked by [`Config::validate`]).
    pub fn new(layers: &[Conv1d]) -> Option<Self> {
        let mut out = ConvStack {
            layers: [Conv1d::default(); MAX_CONV_LAYERS],
            len: layers.len(),
        };
        out.layers.get_mut(..layers.len())?.copy_from_slice(layers);
        Some(out)
    }

    pub fn layers(&self) -> &[Conv1d] {
        &self.layers[..self.len.min(MAX_CONV_LAYERS)]
    }

    /// (channels, length) after the last layer, for a scan of `beams`.
    pub fn output(&self, beams: usize) -> (usize, usize) {
        self.layers()
            .iter()
            .fold((1, beams), |(_, l), c| (c.channels, c.output_length(l)))
    }
}

/// The projector between the ViT tokens and the GRU, with its own parameters. Each kind's
/// sizes, tensors, record and weights live in its own module under `projector/`.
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
    /// Lidar: a 1D CNN with circular padding over a scan of P beams (E = 1 range each), the
    /// last conv's output flattened channel-major. Needs the whole scan.
    Lidar { convs: ConvStack },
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
    pub fn bottleneck(&self) -> usize {
        self.projector.bottleneck(self)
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
        self.projector.validate(self)?;
        if !(self.reset_radius.is_finite() && self.reset_radius >= 0.0) {
            return Err(ConfigError::BadResetRadius);
        }
        Ok(())
    }
}
