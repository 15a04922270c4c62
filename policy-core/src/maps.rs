//! What the projector looks at, for people: CAP's per-token attention weights.
//!
//! PAP's maps *are* its bottleneck ([`crate::Projected::bottleneck`]), and LPR's per-patch
//! values are too. CAP's streaming online softmax never keeps the per-token weights (it only
//! needs their weighted sum), so this recomputes them, off the control path, from the same
//! folded score vectors and the same kernels: `s_{k,h,p} = u_{k,h} . F_p` with the step's
//! score kernel, `a_{k,h} = softmax_p(s_{k,h})` with its exp kernel, averaged over the heads
//! into a K x P map (query-major). Two passes over the frame (max and sum, then the weights),
//! so it needs no P-sized buffer of its own; the frame must be whole.

use core::fmt;

use crate::error::StepError;
use crate::kernels;
use crate::model::Model;
use crate::projector::ProjectorWeights;
use crate::step::Features;

/// Why a map could not be computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapError {
    /// The blob's projector has no per-token attention weights to show (`projector` names it).
    NotCrossAttention { projector: &'static str },
    /// The features, the scratch or the output buffer were refused.
    Step(StepError),
}

impl From<StepError> for MapError {
    fn from(e: StepError) -> Self {
        MapError::Step(e)
    }
}

impl fmt::Display for MapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MapError::NotCrossAttention { projector } => write!(
                f,
                "the blob's projector is {projector}, not CAP: it has no cross-attention weights"
            ),
            MapError::Step(e) => write!(f, "{e}"),
        }
    }
}

impl Model<'_> {
    /// f32 values of the `out` buffer [`Model::cap_attention_map`] fills: K x P for CAP, 0 for
    /// every other projector.
    pub fn cap_map_len(&self) -> usize {
        match &self.projector {
            ProjectorWeights::CrossAttention(w) => w.queries * self.config.tokens,
            _ => 0,
        }
    }

    /// CAP's attention weights of a whole frame (P x E values), averaged over heads, into
    /// `out` (K x P, query-major; each map sums to one). `scratch` is the step's scratch buffer
    /// ([`crate::Requirements::scratch_f32`] values); its contents are overwritten. Refuses a
    /// non-CAP blob, a frame of the wrong size or with NaN/Inf, and short buffers, without
    /// writing `out`.
    pub fn cap_attention_map(
        &self,
        scratch: &mut [f32],
        features: Features<'_>,
        out: &mut [f32],
    ) -> Result<(), MapError> {
        let c = &self.config;
        let ProjectorWeights::CrossAttention(cap) = &self.projector else {
            return Err(MapError::NotCrossAttention {
                projector: c.projector.name(),
            });
        };
        let (e, p) = (c.embed_dim, c.tokens);
        let (scores, heads) = (&cap.scores, cap.heads);
        let rows = scores.rows;
        let needed = self.cap_map_len();
        if out.len() != needed {
            return Err(StepError::WrongBottleneck {
                expected: needed,
                got: out.len(),
            }
            .into());
        }
        // token[E] | max[R] | sum[R] | score[R], R = queries x heads.
        let work = e + 3 * rows;
        let req = self.requirements().scratch_f32.max(work);
        if scratch.len() < req {
            return Err(StepError::BufferTooSmall {
                buffer: "scratch",
                needed: req,
                got: scratch.len(),
            }
            .into());
        }
        let values = match features {
            Features::F32(v) => v.len(),
            Features::F16Le(b) => {
                if b.len() % 2 != 0 {
                    return Err(StepError::RaggedTokens {
                        len: b.len() / 2,
                        embed_dim: e,
                    }
                    .into());
                }
                b.len() / 2
            }
        };
        if e == 0 || !values.is_multiple_of(e) {
            return Err(StepError::RaggedTokens {
                len: values,
                embed_dim: e,
            }
            .into());
        }
        let got = values / e;
        if got > p {
            return Err(StepError::TooManyTokens { tokens: p }.into());
        }
        if got < p {
            return Err(StepError::MissingTokens { got, expected: p }.into());
        }
        let (token, rest) = scratch.split_at_mut(e);
        let (max, rest) = rest.split_at_mut(rows);
        let (sum, rest) = rest.split_at_mut(rows);
        let score = &mut rest[..rows];
        let u = &scores.data[..rows * e];

        // Pass 1: finiteness, the max and the softmax denominator of every (query, head).
        max.fill(f32::NEG_INFINITY);
        sum.fill(0.0);
        for i in 0..p {
            load_token(&features, i, token);
            if token.iter().any(|x| !x.is_finite()) {
                return Err(StepError::NonFiniteFeature { token: i }.into());
            }
            kernels::scores(u, token, e, score);
            for (r, &s) in score.iter().enumerate() {
                if s > max[r] {
                    sum[r] = sum[r] * exp(max[r] - s) + 1.0;
                    max[r] = s;
                } else {
                    sum[r] += exp(s - max[r]);
                }
            }
        }
        if sum.iter().any(|l| !l.is_finite() || *l <= 0.0) {
            return Err(StepError::NumericalFault {
                output: "cap attention map",
            }
            .into());
        }

        // Pass 2: the weights, averaged over heads. Rows of the score matrix are (query, head),
        // query-major, as in the blob.
        out.fill(0.0);
        let inv_heads = 1.0 / heads.max(1) as f32;
        for i in 0..p {
            load_token(&features, i, token);
            kernels::scores(u, token, e, score);
            for (r, &s) in score.iter().enumerate() {
                let a = exp(s - max[r]) / sum[r];
                if let Some(o) = out.get_mut((r / heads.max(1)) * p + i) {
                    *o += a * inv_heads;
                }
            }
        }
        Ok(())
    }
}

/// `e^x` by the softmax kernel itself (vector code on x86, its scalar twin elsewhere), so a
/// map's weights round as the step's online softmax does.
fn exp(x: f32) -> f32 {
    let mut v = [x];
    kernels::exp_shifted(&mut v, 0.0);
    v[0]
}

/// Token `i` of a frame whose length was checked, as f32 (converted as `Frame::push` does).
fn load_token(features: &Features<'_>, i: usize, token: &mut [f32]) {
    let e = token.len();
    match features {
        Features::F32(v) => {
            if let Some(t) = v.get(i * e..(i + 1) * e) {
                token.copy_from_slice(t);
            }
        }
        Features::F16Le(b) => {
            if let Some(t) = b.get(2 * i * e..2 * (i + 1) * e) {
                kernels::f16_le_to_f32(t, token);
            }
        }
    }
}
