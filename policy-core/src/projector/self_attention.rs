//! SAP, self-attention pooling: `softmax(Q K^T / sqrt(d)) V` over all tokens. Every token
//! attends to every other, so the output exists only once the whole frame is in. Tokens still
//! arrive one at a time, but only their projections are kept (P x (2d + value_dim)), never
//! the frame itself.

use core::fmt;

use super::kind::{check_range, check_readouts, Areas, Kind, KindRecord, Stream};
use crate::blob::tensor_id::TensorId;
use crate::blob::tensors::{Dtype, TensorList};
use crate::blob::views::{Linear, Tensors};
use crate::config::{Config, Projector, MAX_EMBED};
use crate::error::{BlobError, ConfigError};
use crate::kernels;
use crate::math::{softmax, sqrt};

/// Query rows scored at once in `finish`.
pub(crate) const ROWS: usize = 4;

/// SAP's parameters: the query/key width d and the values kept per token.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct SelfAttention {
    pub qk_dim: usize,
    pub value_dim: usize,
}

impl From<SelfAttention> for Projector {
    fn from(k: SelfAttention) -> Self {
        Projector::SelfAttention {
            qk_dim: k.qk_dim,
            value_dim: k.value_dim,
        }
    }
}

impl Kind for SelfAttention {
    const CODE: u8 = 5;
    const NAME: &'static str = "sap";
    const STREAMS: bool = false;

    /// P x value_dim, token-major.
    fn bottleneck(&self, c: &Config) -> usize {
        c.tokens * self.value_dim
    }

    /// Q and K (P x d each), V (P x value_dim), a few attention rows (P each); see [`split`].
    fn work_len(&self, c: &Config) -> usize {
        c.tokens * (2 * self.qk_dim + self.value_dim + ROWS)
    }

    fn validate(&self, _: &Config) -> Result<(), ConfigError> {
        check_readouts("value_dim", self.value_dim)?;
        check_range("qk_dim", self.qk_dim, MAX_EMBED)
    }

    fn tensors(&self, c: &Config, list: &mut TensorList) {
        let (d, dv, e) = (self.qk_dim, self.value_dim, c.embed_dim);
        list.push(TensorId::SAP_QUERY_WEIGHT, Dtype::F16, d, e);
        list.push(TensorId::SAP_QUERY_BIAS, Dtype::F32, 1, d);
        list.push(TensorId::SAP_KEY_WEIGHT, Dtype::F16, d, e);
        list.push(TensorId::SAP_KEY_BIAS, Dtype::F32, 1, d);
        list.push(TensorId::SAP_VALUE_WEIGHT, Dtype::F16, dv, e);
        list.push(TensorId::SAP_VALUE_BIAS, Dtype::F32, 1, dv);
    }

    fn encode(&self) -> KindRecord {
        KindRecord {
            qk_dim: self.qk_dim,
            ..KindRecord::readouts(self.value_dim)
        }
    }

    fn decode(r: &KindRecord) -> Result<Self, ConfigError> {
        r.expect_one_head()?;
        Ok(SelfAttention {
            qk_dim: r.qk_dim,
            value_dim: r.readouts,
        })
    }

    type Weights<'a> = Weights<'a>;

    fn weights<'a>(&self, t: &Tensors<'a>) -> Result<Weights<'a>, BlobError> {
        Ok(Weights {
            qk_dim: self.qk_dim,
            value_dim: self.value_dim,
            query: t.linear(TensorId::SAP_QUERY_WEIGHT, TensorId::SAP_QUERY_BIAS)?,
            key: t.linear(TensorId::SAP_KEY_WEIGHT, TensorId::SAP_KEY_BIAS)?,
            value: t.linear(TensorId::SAP_VALUE_WEIGHT, TensorId::SAP_VALUE_BIAS)?,
        })
    }

    fn describe(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let SelfAttention { qk_dim, value_dim } = self;
        write!(
            f,
            "SAP (self-attention pooling), d={qk_dim}, value_dim={value_dim}"
        )
    }
}

/// SAP's projections (the 1/sqrt(d) scale is applied at run time, in f32).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Weights<'a> {
    pub qk_dim: usize,
    pub value_dim: usize,
    pub query: Linear<'a>,
    pub key: Linear<'a>,
    pub value: Linear<'a>,
}

/// Work layout: `Q[P x d] | K[P x d] | V[P x dv] | rows[ROWS x P]`.
fn split<'a>(
    w: &Weights<'_>,
    tokens: usize,
    work: &'a mut [f32],
) -> (&'a mut [f32], &'a mut [f32], &'a mut [f32], &'a mut [f32]) {
    let (d, dv, p) = (w.qk_dim, w.value_dim, tokens);
    let (q, rest) = work.split_at_mut(p * d);
    let (k, rest) = rest.split_at_mut(p * d);
    let (v, row) = rest.split_at_mut(p * dv);
    (q, k, v, row)
}

impl Stream for Weights<'_> {
    /// Projects tokens `index..` (whole tokens) to their rows of Q, K and V, all tokens of the
    /// chunk against each weight matrix at once.
    fn push(&self, c: &Config, index: usize, tokens: &[f32], areas: Areas<'_>) {
        let work = areas.work;
        let (d, dv) = (self.qk_dim, self.value_dim);
        let e = c.embed_dim;
        if e == 0 {
            return;
        }
        let n = tokens.len() / e;
        let (q, k, v, _) = split(self, c.tokens, work);
        for (m, out, width) in [(&self.query, q, d), (&self.key, k, d), (&self.value, v, dv)] {
            let out = &mut out[index * width..(index + n) * width];
            m.weight.gemm(tokens, n, m.bias, out, width);
        }
    }

    fn finish(&self, c: &Config, areas: Areas<'_>) {
        let Areas { bottleneck, work } = areas;
        let (d, dv) = (self.qk_dim, self.value_dim);
        let p = c.tokens;
        // No validated config has a zero width; the guard keeps `chunks_mut` from panicking.
        if d == 0 || dv == 0 || p == 0 {
            return;
        }
        let (q, k, v, rows) = split(self, p, work);
        let scale = 1.0 / sqrt(d as f32);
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
}
