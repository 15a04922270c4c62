//! CAP, cross-attention pooling with folded queries and an online softmax.
//!
//! Each (query k, head h) pair has a folded score vector `u_kh` (the whole query path and the
//! key projection, weights/README.md). Per token p: `s = u_kh . F_p`, and the running max `m`,
//! running sum `l` and pooled sum `G = sum_p exp(s_p - m) F_p` are updated, rescaling when the
//! max grows. At the end `G / l` is the attention-weighted mean token, and the value projection
//! of head h applies to it once (`W_v` is linear), so a frame never has to be stored.
//!
//! Tokens are taken in blocks of up to [`BLOCK`]: all scores of a block at once (each load of
//! a score vector or a token feeds several FMAs), then the block pooled into each `G` in one
//! pass over it. The arithmetic is exactly that of token by token, so a frame gives the same
//! bits however it is chunked.

use crate::blob::{MatF16, MatF32};
use crate::config::{Config, Projector};
use crate::kernels;

/// Tokens per block.
pub(crate) const BLOCK: usize = 8;

fn dims(c: &Config) -> (usize, usize) {
    match c.projector {
        Projector::CrossAttention { queries, heads } => (queries, heads),
        _ => (0, 0),
    }
}

/// Work length: see [`split`].
pub(crate) fn work_len(queries: usize, heads: usize, embed_dim: usize) -> usize {
    queries * heads * (2 + BLOCK + embed_dim)
}

/// Work layout: `max[R] | sum[R] | score[R * BLOCK] | pooled[R * E]`, R = queries x heads,
/// score pair-major, pooled head-major (`h * queries + q`), so one head's pooled tokens are
/// contiguous for the value projection.
fn split<'a>(
    c: &Config,
    work: &'a mut [f32],
) -> (&'a mut [f32], &'a mut [f32], &'a mut [f32], &'a mut [f32]) {
    let (k, h) = dims(c);
    let r = k * h;
    let (max, rest) = work.split_at_mut(r);
    let (sum, rest) = rest.split_at_mut(r);
    let (score, pooled) = rest.split_at_mut(r * BLOCK);
    (max, sum, score, pooled)
}

pub(super) fn begin(c: &Config, work: &mut [f32]) {
    let (max, sum, _, pooled) = split(c, work);
    max.fill(f32::NEG_INFINITY);
    sum.fill(0.0);
    pooled.fill(0.0);
}

/// Folds whole tokens (`tokens.len()` a multiple of E, checked by the caller) into the frame.
pub(super) fn push_tokens(c: &Config, scores: &MatF32<'_>, tokens: &[f32], work: &mut [f32]) {
    let e = c.embed_dim;
    if e == 0 {
        return;
    }
    for block in tokens.chunks(BLOCK * e) {
        push_block(c, scores, block, work);
    }
}

fn push_block(c: &Config, scores: &MatF32<'_>, block: &[f32], work: &mut [f32]) {
    let (queries, heads) = dims(c);
    let e = c.embed_dim;
    let n = block.len() / e;
    let (max, sum, score, pooled) = split(c, work);
    let pairs = queries * heads;
    // score[r * n + t] = u_r . F_t
    kernels::scores(&scores.data[..pairs * e], block, e, &mut score[..pairs * n]);
    for q in 0..queries {
        for h in 0..heads {
            let r = q * heads + h;
            // Token by token, as a stream would: each token either raises the max (the old
            // terms shrink by exp(m_old - s), zero on the first token; its weight is 1) or is
            // weighted by exp(s - m). The exponents first, then all exps at once (each value
            // the same wherever it sits in the block), then the sums in order.
            let (mut arg, mut raises) = ([0f32; BLOCK], [false; BLOCK]);
            let mut m = max[r];
            for t in 0..n {
                let s = score[r * n + t];
                raises[t] = s > m;
                arg[t] = if raises[t] { m - s } else { s - m };
                m = m.max(s);
            }
            kernels::exp_shifted(&mut arg[..n], 0.0);
            let (mut shrink, mut weight) = ([1f32; BLOCK], [0f32; BLOCK]);
            for t in 0..n {
                if raises[t] {
                    shrink[t] = arg[t];
                    weight[t] = 1.0;
                    sum[r] = sum[r] * shrink[t] + 1.0;
                } else {
                    weight[t] = arg[t];
                    sum[r] += weight[t];
                }
            }
            max[r] = m;
            let g = &mut pooled[(h * queries + q) * e..(h * queries + q + 1) * e];
            kernels::pool(g, &shrink[..n], &weight[..n], block);
        }
    }
}

pub(super) fn finish(c: &Config, value: &MatF16<'_>, bottleneck: &mut [f32], work: &mut [f32]) {
    let (k, heads) = dims(c);
    let e = c.embed_dim;
    let hd = e / heads.max(1);
    let (_, sum, _, pooled) = split(c, work);
    for q in 0..k {
        for h in 0..heads {
            let inv = 1.0 / sum[q * heads + h];
            let g = &mut pooled[(h * k + q) * e..(h * k + q + 1) * e];
            g.iter_mut().for_each(|x| *x *= inv);
        }
    }
    // Head h of query q: W_v[h rows] (hd x E) times the pooled token of (q, h), written to
    // bottleneck[q * E + h * hd..]; one head's block of W_v against all queries at once.
    for h in 0..heads {
        let block = value.rows_slice(h * hd, hd);
        let g = &pooled[h * k * e..(h + 1) * k * e];
        kernels::gemm(block.data, hd, e, g, k, &[], &mut bottleneck[h * hd..], e);
    }
}
