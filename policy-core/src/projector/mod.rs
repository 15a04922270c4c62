//! The projectors between the ViT tokens and the GRU. Each consumes tokens one at a time into
//! its work area and the bottleneck (the vector its final linear layer reads), then finishes the
//! bottleneck once all P tokens are in. The final linear layer is shared (see `step`).

mod cross_attention;
mod patchwise;
mod pure_attention;
mod self_attention;

use crate::blob::ProjectorWeights as W;
use crate::config::Config;

/// Clears the accumulators before the first token of a frame.
pub(crate) fn begin(w: &W<'_>, c: &Config, work: &mut [f32]) {
    if let W::CrossAttention { .. } = w {
        cross_attention::begin(c, work)
    }
}

pub(crate) use cross_attention::work_len as cap_work_len;
pub(crate) use pure_attention::BLOCK as PAP_BLOCK;
pub(crate) use self_attention::ROWS as SAP_ROWS;

/// Folds tokens `index..` (whole tokens of E finite values each) into the frame.
pub(crate) fn push_tokens(
    w: &W<'_>,
    c: &Config,
    index: usize,
    tokens: &[f32],
    bottleneck: &mut [f32],
    work: &mut [f32],
) {
    let e = c.embed_dim;
    if e == 0 {
        return;
    }
    match w {
        W::CrossAttention { scores, .. } => cross_attention::push_tokens(c, scores, tokens, work),
        W::Patchwise { reduce } => patchwise::push_tokens(reduce, index, tokens, bottleneck),
        W::SelfAttention { query, key, value } => {
            self_attention::push_tokens(c, query, key, value, index, tokens, work)
        }
        W::PureAttention { scores } => {
            pure_attention::push_tokens(c, scores, index, tokens, bottleneck, work)
        }
    }
}

/// Turns the accumulated state into the bottleneck vector.
pub(crate) fn finish(w: &W<'_>, c: &Config, bottleneck: &mut [f32], work: &mut [f32]) {
    match w {
        W::CrossAttention { value, .. } => cross_attention::finish(c, value, bottleneck, work),
        W::PureAttention { .. } => pure_attention::finish(c, bottleneck),
        W::Patchwise { .. } => {}
        W::SelfAttention { .. } => self_attention::finish(c, bottleneck, work),
    }
}
