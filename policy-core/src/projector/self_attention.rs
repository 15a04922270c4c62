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

/// Work layout: `Q[P x d] | K[P x d] | V[P x dv] | row[P]`.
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

pub(super) fn push_token(
    c: &Config,
    query: &Linear<'_>,
    key: &Linear<'_>,
    value: &Linear<'_>,
    index: usize,
    token: &[f32],
    work: &mut [f32],
) {
    let (d, dv) = dims(c);
    let e = c.embed_dim;
    let (q, k, v, _) = split(c, work);
    kernels::gemv(
        query.weight.data,
        d,
        e,
        token,
        query.bias,
        &mut q[index * d..(index + 1) * d],
    );
    kernels::gemv(
        key.weight.data,
        d,
        e,
        token,
        key.bias,
        &mut k[index * d..(index + 1) * d],
    );
    kernels::gemv(
        value.weight.data,
        dv,
        e,
        token,
        value.bias,
        &mut v[index * dv..(index + 1) * dv],
    );
}

pub(super) fn finish(c: &Config, bottleneck: &mut [f32], work: &mut [f32]) {
    let (d, dv) = dims(c);
    let (q, k, v, row) = split(c, work);
    let scale = 1.0 / crate::math::sqrt(d as f32);
    for (i, out) in bottleneck.chunks_exact_mut(dv).enumerate() {
        let qi = &q[i * d..(i + 1) * d];
        for (j, a) in row.iter_mut().enumerate() {
            *a = kernels::dot_f32(qi, &k[j * d..(j + 1) * d]) * scale;
        }
        softmax(row);
        out.fill(0.0);
        for (a, vj) in row.iter().zip(v.chunks_exact(dv)) {
            kernels::scale_add(out, 1.0, *a, vj);
        }
    }
}
