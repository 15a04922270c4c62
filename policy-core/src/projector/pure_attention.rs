//! PAP, pure attention projection: K attention maps over the tokens are the whole visual
//! representation. Scores stream in (one per query per token) straight into the bottleneck,
//! which is the K x P map itself; the softmax normalises each map when the frame is complete.

use crate::blob::MatF32;
use crate::config::{AttentionScore, Config, Projector};
use crate::kernels;
use crate::math::{softmax, sqrt};

/// `F.normalize`-style floor on a token's norm.
const NORM_EPS: f32 = 1e-8;

pub(super) fn push_token(
    c: &Config,
    scores: &MatF32<'_>,
    index: usize,
    token: &[f32],
    bottleneck: &mut [f32],
) {
    let Projector::PureAttention { queries, score } = c.projector else {
        return;
    };
    let inv_norm = match score {
        AttentionScore::Dot => 1.0,
        AttentionScore::Cosine => 1.0 / sqrt(kernels::dot_f32(token, token)).max(NORM_EPS),
    };
    for q in 0..queries {
        bottleneck[q * c.tokens + index] = kernels::dot_f32(scores.row(q), token) * inv_norm;
    }
}

pub(super) fn finish(c: &Config, bottleneck: &mut [f32]) {
    for map in bottleneck.chunks_exact_mut(c.tokens) {
        softmax(map);
    }
}
