//! PAP, pure attention projection: K attention maps over the tokens are the whole visual
//! representation. Scores stream in (one per query per token) straight into the bottleneck,
//! which is the K x P map itself; the softmax normalises each map when the frame is complete.

use crate::blob::MatF32;
use crate::config::{AttentionScore, Config, Projector};
use crate::kernels;
use crate::math::{softmax, sqrt};

/// `F.normalize`-style floor on a token's norm.
const NORM_EPS: f32 = 1e-8;

/// Tokens scored per call of the score kernel.
pub(crate) const BLOCK: usize = 8;

/// Scores tokens `index..` (whole tokens) into their columns of the maps; `work` holds one
/// block of scores (`queries x BLOCK`).
pub(super) fn push_tokens(
    c: &Config,
    scores: &MatF32<'_>,
    index: usize,
    tokens: &[f32],
    bottleneck: &mut [f32],
    work: &mut [f32],
) {
    let Projector::PureAttention { queries, score } = c.projector else {
        return;
    };
    let e = c.embed_dim;
    if e == 0 {
        return;
    }
    for (b, block) in tokens.chunks(BLOCK * e).enumerate() {
        let n = block.len() / e;
        let out = &mut work[..queries * n];
        kernels::scores(&scores.data[..queries * e], block, e, out);
        for t in 0..n {
            let inv_norm = match score {
                AttentionScore::Dot => 1.0,
                AttentionScore::Cosine => {
                    let token = &block[t * e..(t + 1) * e];
                    1.0 / sqrt(kernels::dot_f32(token, token)).max(NORM_EPS)
                }
            };
            let p = index + b * BLOCK + t;
            for q in 0..queries {
                bottleneck[q * c.tokens + p] = out[q * n + t] * inv_norm;
            }
        }
    }
}

pub(super) fn finish(c: &Config, bottleneck: &mut [f32]) {
    for map in bottleneck.chunks_exact_mut(c.tokens) {
        softmax(map);
    }
}
