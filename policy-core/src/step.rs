//! One decision step: the projector's bottleneck, then `[visual, odometry, action, goal]`
//! through the GRU, then the heads. Everything runs in the caller's scratch buffer; the
//! episode is changed only at the very end, after every output was checked finite, so a
//! refused step leaves it exactly as it was.

use crate::blob::{GruLayer, Model};
use crate::config::{Config, AUX_OUTPUTS, MAX_ACTIONS};
use crate::episode::{Episode, Odometry, StepPlan};
use crate::error::StepError;
use crate::kernels;
use crate::math::{activate, argmax};
use crate::sizing::{Regions, Requirements, ScratchLayout};
use crate::two_core::{HiddenProducts, ProductsKey};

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

/// What a step decided.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutput {
    /// argmax of the logits: the action to execute.
    pub action: usize,
    /// (v m/s, w rad/s) of that action, from the blob's action table.
    pub velocity: (f32, f32),
    logits: [f32; MAX_ACTIONS],
    num_actions: usize,
    /// The auxiliary relative-goal estimate.
    pub aux_goal: [f32; AUX_OUTPUTS],
    /// The value head, when the blob has one.
    pub value: Option<f32>,
    /// Whether the reset near the goal fired before this step.
    pub reset: bool,
}

impl StepOutput {
    pub fn logits(&self) -> &[f32] {
        &self.logits[..self.num_actions]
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
                let p = &self.model.projector;
                p.push(c, self.tokens, v, r.bottleneck, r.work)
            }
            Features::F16Le(b) => {
                for i in 0..n {
                    kernels::f16_le_to_f32(&b[2 * i * e..2 * (i + 1) * e], r.token);
                    let p = &self.model.projector;
                    p.push(c, self.tokens + i, r.token, r.bottleneck, r.work);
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
        self.model.projector.finish(c, r.bottleneck, r.work);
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
        self.projector.begin(&mut scratch[layout.work]);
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

pub(crate) fn run_from_bottleneck(
    model: &Model<'_>,
    scratch: &mut [f32],
    episode: &mut Episode<'_>,
    odom: &Odometry,
    products: Option<&HiddenProducts<'_>>,
) -> Result<StepOutput, StepError> {
    let c = &model.config;
    let plan = episode.plan(odom)?;
    // Products computed for another episode state are not used: computed again here below.
    let products = products.filter(|p| p.key == ProductsKey::of(model, episode, &plan));
    let layout = ScratchLayout::new(c);
    let r = layout.split(scratch);
    let out = &model.out;
    out.weight.gemv(r.bottleneck, out.bias, r.visual);
    let Regions {
        visual,
        gru_in,
        gates_ih,
        gates_hh,
        new_hidden,
        ..
    } = r;
    gru_in[..c.visual_dim].copy_from_slice(visual);
    encode_inputs(model, &plan, &mut gru_in[c.visual_dim..]);
    let previous = episode.hidden_for(&plan);
    let h = c.hidden_size;
    for layer in 0..c.num_layers {
        let (done, rest) = new_hidden.split_at_mut(layer * h);
        let x: &[f32] = if layer == 0 {
            gru_in
        } else {
            &done[(layer - 1) * h..]
        };
        let h_prev = previous.map(|p| &p[layer * h..(layer + 1) * h]);
        let g = &model.gru[layer];
        let gh: &[f32] = match products {
            Some(p) => &p.gates[layer * 3 * h..(layer + 1) * 3 * h],
            None => {
                hidden_product(g, h_prev, &mut gates_hh[..3 * h]);
                gates_hh
            }
        };
        gru_cell(g, x, h_prev, gates_ih, gh, &mut rest[..h]);
    }
    let top = &new_hidden[(c.num_layers - 1) * h..];
    let output = heads(model, c, top, plan.reset)?;
    if new_hidden.iter().any(|x| !x.is_finite()) {
        return Err(StepError::NumericalFault {
            output: "hidden state",
        });
    }
    episode.commit(&plan, new_hidden, output.action);
    Ok(output)
}

/// Writes `[act(odom MLP), action embedding, act(goal MLP)]` into `out`, the part of the GRU
/// input after the visual slot.
fn encode_inputs(model: &Model<'_>, plan: &StepPlan, out: &mut [f32]) {
    let c = &model.config;
    let (odom, rest) = out.split_at_mut(c.odom_dim);
    let (action, goal) = rest.split_at_mut(c.action_embed_dim);
    let m = &model.odom;
    m.weight.gemv(&plan.odom_input, m.bias, odom);
    activate(c.activation, odom);
    // Row `num_actions` of the embedding is "no previous action".
    let row = plan
        .previous_action
        .map_or(c.num_actions, |a| a.min(c.num_actions));
    model.action_embedding.row_into(row, action);
    let m = &model.goal;
    m.weight
        .gemv(&plan.goal_input, m.bias, &mut goal[..c.goal_dim]);
    activate(c.activation, &mut goal[..c.goal_dim]);
}

/// `W_hh h + b_hh` of one layer into `gh` (3H): all a layer needs of the previous hidden
/// state, hence what a second core can compute while the projector runs.
pub(crate) fn hidden_product(g: &GruLayer<'_>, h_prev: Option<&[f32]>, gh: &mut [f32]) {
    match h_prev {
        Some(prev) => g.w_hh.gemv(prev, g.b_hh, gh),
        // A zero hidden state (after a reset) contributes only its bias.
        None => gh.copy_from_slice(&g.b_hh[..gh.len()]),
    }
}

/// One `nn.GRU` layer: gates r, z, n; `b_hn` stays inside the reset product. `gh` holds the
/// layer's [`hidden_product`].
fn gru_cell(
    g: &GruLayer<'_>,
    x: &[f32],
    h_prev: Option<&[f32]>,
    gi: &mut [f32],
    gh: &[f32],
    h_new: &mut [f32],
) {
    let h = h_new.len();
    g.w_ih.gemv(x, g.b_ih, &mut gi[..3 * h]);
    // The gates, a whole vector at a time (the activations vectorise): gi becomes
    // [reset | update | candidate].
    let (gi_rz, gi_n) = gi[..3 * h].split_at_mut(2 * h);
    let (gh_rz, gh_n) = gh[..3 * h].split_at(2 * h);
    gi_rz.iter_mut().zip(gh_rz).for_each(|(a, b)| *a += b);
    kernels::sigmoid_in_place(gi_rz);
    let (reset, update) = gi_rz.split_at(h);
    for ((n, r), g) in gi_n.iter_mut().zip(reset).zip(gh_n) {
        *n += r * g;
    }
    kernels::tanh_in_place(gi_n);
    match h_prev {
        Some(prev) => {
            for (((out, &n), &z), &old) in h_new.iter_mut().zip(&*gi_n).zip(update).zip(prev) {
                *out = (1.0 - z) * n + z * old;
            }
        }
        None => {
            for ((out, &n), &z) in h_new.iter_mut().zip(&*gi_n).zip(update) {
                *out = (1.0 - z) * n;
            }
        }
    }
}

fn heads(model: &Model<'_>, c: &Config, top: &[f32], reset: bool) -> Result<StepOutput, StepError> {
    let mut logits = [0f32; MAX_ACTIONS];
    let a = c.num_actions;
    let p = &model.policy;
    p.weight.gemv(top, p.bias, &mut logits[..a]);
    let mut aux_goal = [0f32; AUX_OUTPUTS];
    model.aux.weight.gemv(top, model.aux.bias, &mut aux_goal);
    let value = model.value.map(|v| {
        let mut out = [0f32; 1];
        v.weight.gemv(top, v.bias, &mut out);
        out[0]
    });
    if logits[..a]
        .iter()
        .chain(aux_goal.iter())
        .chain(value.iter())
        .any(|x| !x.is_finite())
    {
        return Err(StepError::NumericalFault { output: "heads" });
    }
    let action = argmax(&logits[..a]);
    let velocity = model.action_velocity(action).unwrap_or((0.0, 0.0));
    Ok(StepOutput {
        action,
        velocity,
        logits,
        num_actions: a,
        aux_goal,
        value,
        reset,
    })
}
