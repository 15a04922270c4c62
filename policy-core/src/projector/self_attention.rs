//! SAP, self-attention pooling: `softmax(Q K^T / sqrt(d)) V` over all tokens. Every token
//! attends to every other, so the output exists only once the whole frame is in. Tokens still
//! arrive one at a time, but only their projections are kept (P x (2d + value_dim)), never
//! the frame itself.

use crate::blob::Linear;
use crate::config::{Config, Projector};
use crate::kernels;
use crate::math::softmax;

fn dims(c: &Config) -> (usize, usize) {
    match c.projector {
        Projector::SelfAttention { qk_dim, value_dim } => (qk_dim, value_dim),
        _ => (0, 0),
    }
}

/// Query rows scored at once in `finish`.
pub(crate) const ROWS: usize = 4;

/// Work layout: `Q[P x d] | K[P x d] | V[P x dv] | rows[ROWS x P]`.
fn split<'a>(
    c: &Config,
    work: &'a mut [f32],
) -> (&'a mut [f32], &'a mut [f32], &'a mut [f32], &'a mut [f32]) {
    let (d, dv) = dims(c);
    let p = c.tokens;
    let (q, rest) = work.split_at_mut(p * d);
    let (k, rest) = rest.split_at_mut(p * d);
    let (v, row) = rest.split_at_mut(p * dv);
    (q, k, v, row)
}

/// Projects tokens `index..` (whole tokens) to their rows of Q, K and V, all tokens of the
/// chunk against each weight matrix at once.
pub(super) fn push_tokens(
    c: &Config,
    query: &Linear<'_>,
    key: &Linear<'_>,
    value: &Linear<'_>,
    index: usize,
    tokens: &[f32],
    work: &mut [f32],
) {
    let (d, dv) = dims(c);
    let e = c.embed_dim;
    if e == 0 {
        return;
    }
    let n = tokens.len() / e;
    let (q, k, v, _) = split(c, work);
    for (m, out, width) in [(query, q, d), (key, k, d), (value, v, dv)] {
        let out = &mut out[index * width..(index + n) * width];
        kernels::gemm(m.weight.data, width, e, tokens, n, m.bias, out, width);
    }
}

pub(super) fn finish(c: &Config, bottleneck: &mut [f32], work: &mut [f32]) {
    let (d, dv) = dims(c);
    let p = c.tokens;
    if d == 0 || dv == 0 || p == 0 {
        return;
    }
    let (q, k, v, rows) = split(c, work);
    let scale = 1.0 / crate::math::sqrt(d as f32);
    // ROWS queries at a time against all keys (each key load feeds several queries).
    for (b, outs) in bottleneck[..p * dv].chunks_mut(ROWS * dv).enumerate() {
        let n = outs.len() / dv;
        let qb = &q[b * ROWS * d..(b * ROWS + n) * d];
        kernels::scores(qb, &k[..p * d], d, &mut rows[..n * p]);
        for (row, out) in rows.chunks_exact_mut(p).zip(outs.chunks_exact_mut(dv)) {
            row.iter_mut().for_each(|a| *a *= scale);
            softmax(row);
            out.fill(0.0);
            kernels::pool(out, &[], row, &v[..p * dv]);
        }
    }
}
