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

use core::fmt;

use super::kind::{check_range, check_readouts, Areas, Kind, KindRecord, Stream};
use crate::blob::tensor_id::TensorId;
use crate::blob::tensors::{Dtype, TensorList};
use crate::blob::views::{Mat, MatF32, Tensors};
use crate::config::{Config, Projector, MAX_HEADS};
use crate::error::{BlobError, ConfigError};
use crate::kernels;

/// Tokens per block.
pub(crate) const BLOCK: usize = 8;

/// CAP's parameters: K learned queries, multi-head cross-attention, values pooled.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct CrossAttention {
    pub queries: usize,
    pub heads: usize,
}

impl From<CrossAttention> for Projector {
    fn from(k: CrossAttention) -> Self {
        Projector::CrossAttention {
            queries: k.queries,
            heads: k.heads,
        }
    }
}

impl Kind for CrossAttention {
    const CODE: u8 = 1;
    const NAME: &'static str = "cap";

    /// K x E pooled values.
    fn bottleneck(&self, c: &Config) -> usize {
        self.queries * c.embed_dim
    }

    /// See [`split`].
    fn work_len(&self, c: &Config) -> usize {
        self.queries * self.heads * (2 + BLOCK + c.embed_dim)
    }

    fn validate(&self, c: &Config) -> Result<(), ConfigError> {
        check_readouts("queries", self.queries)?;
        check_range("heads", self.heads, MAX_HEADS)?;
        if !c.embed_dim.is_multiple_of(self.heads) {
            return Err(ConfigError::HeadsDoNotDivide {
                embed_dim: c.embed_dim,
                heads: self.heads,
            });
        }
        Ok(())
    }

    fn tensors(&self, c: &Config, list: &mut TensorList) {
        let (pairs, e) = (self.queries * self.heads, c.embed_dim);
        list.push(TensorId::SCORE_VECTORS, Dtype::F32, pairs, e);
        list.push(TensorId::VALUE_WEIGHT, Dtype::F16, e, e);
    }

    fn encode(&self) -> KindRecord {
        KindRecord {
            heads: self.heads,
            ..KindRecord::readouts(self.queries)
        }
    }

    fn decode(r: &KindRecord) -> Result<Self, ConfigError> {
        r.expect_no_qk_dim()?;
        Ok(CrossAttention {
            queries: r.readouts,
            heads: r.heads,
        })
    }

    type Weights<'a> = Weights<'a>;

    fn weights<'a>(&self, t: &Tensors<'a>) -> Result<Weights<'a>, BlobError> {
        Ok(Weights {
            queries: self.queries,
            heads: self.heads,
            scores: t.mat_f32(TensorId::SCORE_VECTORS)?,
            value: t.mat(TensorId::VALUE_WEIGHT)?,
        })
    }

    fn describe(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let CrossAttention { queries, heads } = self;
        write!(
            f,
            "CAP (cross-attention pooling), K={queries}, heads={heads}"
        )
    }
}

/// CAP's folded weights: the score vectors `u_kh` (rows query-major) and `W_v`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Weights<'a> {
    pub queries: usize,
    pub heads: usize,
    pub scores: MatF32<'a>,
    pub value: Mat<'a>,
}

/// Work layout: `max[R] | sum[R] | score[R * BLOCK] | pooled[R * E]`, R = queries x heads,
/// score pair-major, pooled head-major (`h * queries + q`), so one head's pooled tokens are
/// contiguous for the value projection.
fn split(work: &mut [f32], pairs: usize) -> (&mut [f32], &mut [f32], &mut [f32], &mut [f32]) {
    let (max, rest) = work.split_at_mut(pairs);
    let (sum, rest) = rest.split_at_mut(pairs);
    let (score, pooled) = rest.split_at_mut(pairs * BLOCK);
    (max, sum, score, pooled)
}

impl Stream for Weights<'_> {
    fn begin(&self, work: &mut [f32]) {
        let (max, sum, _, pooled) = split(work, self.queries * self.heads);
        max.fill(f32::NEG_INFINITY);
        sum.fill(0.0);
        pooled.fill(0.0);
    }

    /// Folds whole tokens (`tokens.len()` a multiple of E, checked by the caller; `index` the
    /// frame's tokens before them). Tokens go in groups of [`Weights::group`] aligned on the
    /// frame's token index: a group wholly inside `tokens` is folded from there, the others are
    /// gathered in the bottleneck (unused until `finish`) and folded when complete, so a frame
    /// pushed one token at a time (an f16 frame always is) still gets blocks of several tokens.
    /// The arithmetic is token by token whatever the blocks, so the bits do not change.
    fn push(&self, c: &Config, index: usize, tokens: &[f32], areas: Areas<'_>) {
        let Areas { bottleneck, work } = areas;
        let e = c.embed_dim;
        if e == 0 {
            return;
        }
        let group = self.group(c);
        let mut held = index % group;
        let mut rest = tokens;
        if held > 0 {
            let take = (group - held).min(rest.len() / e);
            let (now, after) = rest.split_at(take * e);
            kernels::copy_f32(&mut bottleneck[held * e..(held + take) * e], now);
            held += take;
            rest = after;
            if held == group {
                self.push_block(e, &bottleneck[..group * e], work);
            }
        }
        // Whole groups straight from `tokens`, as many to a block as BLOCK takes.
        let per_block = BLOCK / group * group;
        while rest.len() >= group * e {
            let n = (rest.len() / e).min(per_block) / group * group;
            let (now, after) = rest.split_at(n * e);
            self.push_block(e, now, work);
            rest = after;
        }
        kernels::copy_f32(&mut bottleneck[..rest.len()], rest);
    }

    fn finish(&self, c: &Config, areas: Areas<'_>) {
        let Areas { bottleneck, work } = areas;
        let (k, heads) = (self.queries, self.heads);
        let e = c.embed_dim;
        let hd = e / heads.max(1);
        // The last, incomplete group (see `push`), before the bottleneck is written.
        let held = c.tokens % self.group(c);
        if held > 0 && e > 0 {
            self.push_block(e, &bottleneck[..held * e], work);
        }
        let (_, sum, _, pooled) = split(work, k * heads);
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
            let block = self.value.rows_slice(h * hd, hd);
            let g = &pooled[h * k * e..(h + 1) * k * e];
            block.gemm(g, k, &[], &mut bottleneck[h * hd..], e);
        }
    }
}

impl Weights<'_> {
    /// Tokens folded together when a frame arrives in pieces: as many as the bottleneck (K
    /// tokens' room) holds, at most [`BLOCK`].
    fn group(&self, c: &Config) -> usize {
        (c.bottleneck() / c.embed_dim.max(1)).clamp(1, BLOCK)
    }

    fn push_block(&self, e: usize, block: &[f32], work: &mut [f32]) {
        let (queries, heads) = (self.queries, self.heads);
        let n = block.len() / e;
        let pairs = queries * heads;
        let (max, sum, score, pooled) = split(work, pairs);
        // score[r * n + t] = u_r . F_t
        kernels::scores(
            &self.scores.data[..pairs * e],
            block,
            e,
            &mut score[..pairs * n],
        );
        for q in 0..queries {
            for h in 0..heads {
                let r = q * heads + h;
                // Token by token, as a stream would: each token either raises the max (the old
                // terms shrink by exp(m_old - s), zero on the first token; its weight is 1) or
                // is weighted by exp(s - m). The exponents first, then all exps at once (each
                // value the same wherever it sits in the block), then the sums in order.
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
}
