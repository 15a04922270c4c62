//! PAP, pure attention projection: K attention maps over the tokens are the whole visual
//! representation. Scores stream in (one per query per token) straight into the bottleneck,
//! which is the K x P map itself; the softmax normalises each map when the frame is complete.

use core::fmt;

use super::kind::{check_readouts, Areas, Kind, KindRecord, Stream};
use crate::blob::tensor_id::TensorId;
use crate::blob::tensors::{Dtype, TensorList};
use crate::blob::views::{MatF32, Tensors};
use crate::config::{AttentionScore, Config, Projector};
use crate::error::{BlobError, ConfigError};
use crate::kernels;
use crate::math::{softmax, sqrt};

/// `F.normalize`-style floor on a token's norm.
const NORM_EPS: f32 = 1e-8;

/// Tokens scored per call of the score kernel.
pub(crate) const BLOCK: usize = 8;

/// Bit 0 of the record's projector flags: the cosine score.
const COSINE: u8 = 1;

/// PAP's parameters: K single-head attention maps, no values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct PureAttention {
    pub queries: usize,
    pub score: AttentionScore,
}

impl From<PureAttention> for Projector {
    fn from(k: PureAttention) -> Self {
        Projector::PureAttention {
            queries: k.queries,
            score: k.score,
        }
    }
}

impl Kind for PureAttention {
    const CODE: u8 = 2;
    const NAME: &'static str = "pap";
    const FLAGS: u8 = COSINE;

    /// K x P maps.
    fn bottleneck(&self, c: &Config) -> usize {
        self.queries * c.tokens
    }

    /// Raw scores go into the bottleneck; the work area holds one block of them.
    fn work_len(&self, _: &Config) -> usize {
        self.queries * BLOCK
    }

    fn validate(&self, _: &Config) -> Result<(), ConfigError> {
        check_readouts("queries", self.queries)
    }

    fn tensors(&self, c: &Config, list: &mut TensorList) {
        list.push(
            TensorId::SCORE_VECTORS,
            Dtype::F32,
            self.queries,
            c.embed_dim,
        );
    }

    fn encode(&self) -> KindRecord {
        KindRecord {
            flags: match self.score {
                AttentionScore::Dot => 0,
                AttentionScore::Cosine => COSINE,
            },
            ..KindRecord::readouts(self.queries)
        }
    }

    fn decode(r: &KindRecord) -> Result<Self, ConfigError> {
        let queries = r.single_head_readouts()?;
        let score = if r.flags & COSINE != 0 {
            AttentionScore::Cosine
        } else {
            AttentionScore::Dot
        };
        Ok(PureAttention { queries, score })
    }

    type Weights<'a> = Weights<'a>;

    fn weights<'a>(&self, t: &Tensors<'a>) -> Result<Weights<'a>, BlobError> {
        Ok(Weights {
            queries: self.queries,
            score: self.score,
            scores: t.mat_f32(TensorId::SCORE_VECTORS)?,
        })
    }

    fn describe(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let PureAttention { queries, score } = self;
        write!(
            f,
            "PAP (pure attention projection), K={queries}, score={score:?}"
        )
    }
}

/// PAP's folded score vectors, one row per query.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Weights<'a> {
    pub queries: usize,
    pub score: AttentionScore,
    pub scores: MatF32<'a>,
}

impl Stream for Weights<'_> {
    /// Scores tokens `index..` (whole tokens) into their columns of the maps; `work` holds one
    /// block of scores (`queries x BLOCK`).
    fn push(&self, c: &Config, index: usize, tokens: &[f32], areas: Areas<'_>) {
        let Areas { bottleneck, work } = areas;
        let queries = self.queries;
        let e = c.embed_dim;
        if e == 0 {
            return;
        }
        for (b, block) in tokens.chunks(BLOCK * e).enumerate() {
            let n = block.len() / e;
            let out = &mut work[..queries * n];
            kernels::scores(&self.scores.data[..queries * e], block, e, out);
            for t in 0..n {
                let inv_norm = match self.score {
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

    fn finish(&self, c: &Config, areas: Areas<'_>) {
        for map in areas.bottleneck.chunks_exact_mut(c.tokens) {
            softmax(map);
        }
    }
}
