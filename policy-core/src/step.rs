//! One decision step: the projector's bottleneck, then `[visual, odometry, action, goal]`
//! through the GRU, then the heads. Everything runs in the caller's scratch buffer; the
//! episode is changed only at the very end, after every output was checked finite, so a
//! refused step leaves it exactly as it was.

use crate::episode::{Episode, Odometry};
use crate::error::StepError;
use crate::kernels;
use crate::model::Model;
use crate::projector::kind::Areas;

use crate::recurrent::{run_from_bottleneck, StepOutput};
use crate::sizing::{Requirements, ScratchLayout};

/// A frame's features, in either form a host sends.
#[derive(Clone, Copy, Debug)]
pub enum Features<'a> {
    F32(&'a [f32]),
    /// Raw little-endian f16 bytes, as the ViT's half-precision output crosses the link.
    F16Le(&'a [u8]),
}

impl Features<'_> {
    fn values(&self) -> usize {
        match self {
            Features::F32(v) => v.len(),
            Features::F16Le(b) => b.len() / 2,
        }
    }

    fn ragged(&self) -> bool {
        matches!(self, Features::F16Le(b) if b.len() % 2 != 0)
    }
}

/// A frame being streamed in, token by token or chunk by chunk, into the caller's scratch.
pub struct Frame<'s, 'w> {
    model: &'s Model<'w>,
    scratch: &'s mut [f32],
    tokens: usize,
}

fn check_scratch(model: &Model<'_>, scratch: &[f32]) -> Result<(), StepError> {
    let needed = model.requirements().scratch_f32;
    if scratch.len() < needed {
        return Err(StepError::BufferTooSmall {
            buffer: "scratch",
            needed,
            got: scratch.len(),
        });
    }
    Ok(())
}

/// Index of the first token of `chunk` holding NaN or Inf, checked before anything is used.
fn first_bad_token(chunk: &Features<'_>, e: usize) -> Option<usize> {
    match chunk {
        Features::F32(v) => v.chunks_exact(e).position(|t| !kernels::all_finite(t)),
        // An f16 is Inf or NaN when its five exponent bits are all set.
        Features::F16Le(b) => b
            .chunks_exact(2 * e)
            .position(|t| t.chunks_exact(2).any(|h| h[1] & 0x7C == 0x7C)),
    }
}

impl<'s, 'w> Frame<'s, 'w> {
    /// Tokens received so far.
    pub fn tokens(&self) -> usize {
        self.tokens
    }

    /// Adds whole tokens (any number, in order). A chunk with a NaN or Inf, a ragged length or
    /// too many tokens is refused whole, and the frame stays as it was.
    pub fn push(&mut self, chunk: Features<'_>) -> Result<(), StepError> {
        let c = &self.model.config;
        let e = c.embed_dim;
        if chunk.ragged() || !chunk.values().is_multiple_of(e) {
            return Err(StepError::RaggedTokens {
                len: chunk.values(),
                embed_dim: e,
            });
        }
        let n = chunk.values() / e;
        if self.tokens + n > c.tokens {
            return Err(StepError::TooManyTokens { tokens: c.tokens });
        }
        if let Some(bad) = first_bad_token(&chunk, e) {
            return Err(StepError::NonFiniteFeature {
                token: self.tokens + bad,
            });
        }
        let layout = ScratchLayout::new(c);
        let r = layout.split(self.scratch);
        match chunk {
            // Whole tokens already in f32: the projector takes them as a block.
            Features::F32(v) => {
                let areas = Areas {
                    bottleneck: r.bottleneck,
                    work: r.work,
                };
                self.model.projector.stream().push(c, self.tokens, v, areas)
            }
            Features::F16Le(b) => {
                let p = self.model.projector.stream();
                for i in 0..n {
                    kernels::f16_le_to_f32(&b[2 * i * e..2 * (i + 1) * e], r.token);
                    let areas = Areas {
                        bottleneck: &mut *r.bottleneck,
                        work: &mut *r.work,
                    };
                    p.push(c, self.tokens + i, r.token, areas);
                }
            }
        }
        self.tokens += n;
        Ok(())
    }

    /// Completes the frame's projection; the bottleneck is then readable (the PAP maps, the
    /// LPR values), and the step can run.
    pub fn finish(self) -> Result<Projected<'s, 'w>, StepError> {
        let c = &self.model.config;
        if self.tokens != c.tokens {
            return Err(StepError::MissingTokens {
                got: self.tokens,
                expected: c.tokens,
            });
        }
        let layout = ScratchLayout::new(c);
        let r = layout.split(self.scratch);
        let areas = Areas {
            bottleneck: &mut *r.bottleneck,
            work: r.work,
        };
        self.model.projector.stream().finish(c, areas);
        if r.bottleneck.iter().any(|x| !x.is_finite()) {
            return Err(StepError::NumericalFault {
                output: "projector",
            });
        }
        Ok(Projected {
            model: self.model,
            scratch: self.scratch,
        })
    }

    /// `finish` then `Projected::step`.
    pub fn step(self, episode: &mut Episode<'_>, odom: &Odometry) -> Result<StepOutput, StepError> {
        self.finish()?.step(episode, odom)
    }
}

/// A frame whose projection is complete.
pub struct Projected<'s, 'w> {
    model: &'s Model<'w>,
    scratch: &'s mut [f32],
}

impl<'s, 'w> Projected<'s, 'w> {
    /// The projector's bottleneck: CAP K x E pooled values, PAP K x P attention maps
    /// (query-major), LPR/PCA P x D values and SAP P x value_dim (token-major).
    pub fn bottleneck(&self) -> &[f32] {
        let layout = ScratchLayout::new(&self.model.config);
        &self.scratch[layout.bottleneck]
    }

    pub(crate) fn into_parts(self) -> (&'s Model<'w>, &'s mut [f32]) {
        (self.model, self.scratch)
    }

    /// Runs encoders, GRU and heads on the projected frame.
    pub fn step(self, episode: &mut Episode<'_>, odom: &Odometry) -> Result<StepOutput, StepError> {
        run_from_bottleneck(self.model, self.scratch, episode, odom, None)
    }
}

impl<'w> Model<'w> {
    /// Buffer sizes this model needs.
    pub fn requirements(&self) -> Requirements {
        Requirements::for_config(&self.config)
    }

    /// Starts streaming a frame into `scratch`. SAP attends every token to every other and
    /// refuses to stream: give it the whole frame with [`Model::step`].
    pub fn begin_frame<'s>(&'s self, scratch: &'s mut [f32]) -> Result<Frame<'s, 'w>, StepError> {
        if !self.config.projector.streams() {
            return Err(StepError::NeedsWholeFrame);
        }
        self.begin_any(scratch)
    }

    fn begin_any<'s>(&'s self, scratch: &'s mut [f32]) -> Result<Frame<'s, 'w>, StepError> {
        check_scratch(self, scratch)?;
        let layout = ScratchLayout::new(&self.config);
        self.projector.stream().begin(&mut scratch[layout.work]);
        Ok(Frame {
            model: self,
            scratch,
            tokens: 0,
        })
    }

    /// Projects a whole frame (P x E values), for any projector including SAP.
    pub fn project<'s>(
        &'s self,
        scratch: &'s mut [f32],
        features: Features<'_>,
    ) -> Result<Projected<'s, 'w>, StepError> {
        let mut frame = self.begin_any(scratch)?;
        frame.push(features)?;
        frame.finish()
    }

    /// One whole step from a whole frame (P x E values).
    pub fn step(
        &self,
        scratch: &mut [f32],
        episode: &mut Episode<'_>,
        features: Features<'_>,
        odom: &Odometry,
    ) -> Result<StepOutput, StepError> {
        self.project(scratch, features)?.step(episode, odom)
    }

    /// One step from a bottleneck computed elsewhere (the host ran the projector's bottleneck,
    /// the controller runs the rest).
    pub fn step_bottleneck(
        &self,
        scratch: &mut [f32],
        episode: &mut Episode<'_>,
        bottleneck: &[f32],
        odom: &Odometry,
    ) -> Result<StepOutput, StepError> {
        check_scratch(self, scratch)?;
        let expected = self.config.bottleneck();
        if bottleneck.len() != expected {
            return Err(StepError::WrongBottleneck {
                expected,
                got: bottleneck.len(),
            });
        }
        if bottleneck.iter().any(|x| !x.is_finite()) {
            return Err(StepError::NonFiniteInput {
                input: "bottleneck",
            });
        }
        let layout = ScratchLayout::new(&self.config);
        scratch[layout.bottleneck].copy_from_slice(bottleneck);
        run_from_bottleneck(self, scratch, episode, odom, None)
    }
}
