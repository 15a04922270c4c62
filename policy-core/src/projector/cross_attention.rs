//! CAP, cross-attention pooling with folded queries and an online softmax.
//!
//! Each (query k, head h) pair has a folded score vector `u_kh` (the whole query path and the
//! key projection, weights/README.md). Per token p: `s = u_kh . F_p`, and the running max `m`,
//! running sum `l` and pooled sum `G = sum_p exp(s_p - m) F_p` are updated, rescaling when the
//! max grows. At the end `G / l` is the attention-weighted mean token, and the value projection
//! of head h applies to it once (`W_v` is linear), so a frame never has to be stored.

use crate::blob::{MatF16, MatF32};
use crate::config::{Config, Projector};
use crate::kernels;
use crate::math::exp;

fn dims(c: &Config) -> (usize, usize) {
    match c.projector {
        Projector::CrossAttention { queries, heads } => (queries, heads),
        _ => (0, 0),
    }
}

/// Work layout: `max[R] | sum[R] | score[R] | pooled[R * E]`, R = queries x heads.
fn split<'a>(
    c: &Config,
    work: &'a mut [f32],
) -> (&'a mut [f32], &'a mut [f32], &'a mut [f32], &'a mut [f32]) {
    let (k, h) = dims(c);
    let r = k * h;
    let (max, rest) = work.split_at_mut(r);
    let (sum, rest) = rest.split_at_mut(r);
    let (score, pooled) = rest.split_at_mut(r);
    (max, sum, score, pooled)
}

pub(super) fn begin(c: &Config, work: &mut [f32]) {
    let (max, sum, _, pooled) = split(c, work);
    max.fill(f32::NEG_INFINITY);
    sum.fill(0.0);
    pooled.fill(0.0);
}

pub(super) fn push_token(c: &Config, scores: &MatF32<'_>, token: &[f32], work: &mut [f32]) {
    let e = c.embed_dim;
    let (max, sum, score, pooled) = split(c, work);
    for (r, s) in score.iter_mut().enumerate() {
        *s = kernels::dot_f32(scores.row(r), token);
    }
    for (r, g) in pooled.chunks_exact_mut(e).enumerate() {
        let s = score[r];
        if s > max[r] {
            // New max: the old terms shrink by exp(m_old - s) (zero on the first token).
            let shrink = exp(max[r] - s);
            sum[r] = sum[r] * shrink + 1.0;
            kernels::scale_add(g, shrink, 1.0, token);
            max[r] = s;
        } else {
            let weight = exp(s - max[r]);
            sum[r] += weight;
            kernels::scale_add(g, 1.0, weight, token);
        }
    }
}

pub(super) fn finish(c: &Config, value: &MatF16<'_>, bottleneck: &mut [f32], work: &mut [f32]) {
    let (k, heads) = dims(c);
    let e = c.embed_dim;
    let hd = e / heads.max(1);
    let (_, sum, _, pooled) = split(c, work);
    for (g, l) in pooled.chunks_exact_mut(e).zip(sum.iter()) {
        let inv = 1.0 / *l;
        g.iter_mut().for_each(|x| *x *= inv);
    }
    // Head h of query q: W_v[h rows] (hd x E) times the pooled token of (q, h). Looping heads
    // outside keeps one head's block of W_v hot in cache for all queries.
    for h in 0..heads {
        let block = value.rows_slice(h * hd, hd);
        for q in 0..k {
            let g = &pooled[(q * heads + h) * e..(q * heads + h + 1) * e];
            let out = &mut bottleneck[q * e + h * hd..q * e + (h + 1) * hd];
            kernels::gemv(block.data, hd, e, g, &[], out);
        }
    }
}
