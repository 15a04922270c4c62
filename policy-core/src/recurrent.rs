//! The recurrent half of a step, from the bottleneck on: the final projection, the state
//! encoders, the GRU layers and the heads, and what it decides ([`StepOutput`]). Both the
//! one-core step (`step.rs`) and the two-core split (`two_core.rs`, which hands it the
//! hidden-to-hidden products computed on another core, [`HiddenProducts`]) end here.

use crate::blob::views::GruLayer;
use crate::config::{Config, AUX_OUTPUTS, MAX_ACTIONS};
use crate::episode::{Episode, Odometry, StepPlan};
use crate::error::StepError;
use crate::kernels;
use crate::math::{activate, argmax};
use crate::model::Model;
use crate::sizing::{Regions, ScratchLayout};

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

/// The hidden-to-hidden products of every GRU layer (layers x 3H), for one episode state.
#[derive(Debug)]
pub struct HiddenProducts<'p> {
    pub(crate) gates: &'p [f32],
    pub(crate) key: ProductsKey,
}

/// What products were computed for: the blob, the episode's hidden state and whether the
/// step resets (then the products are just the biases).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ProductsKey {
    blob: (usize, usize),
    hidden: (usize, u32),
    reset: bool,
}

impl ProductsKey {
    pub(crate) fn of(model: &Model<'_>, episode: &Episode<'_>, plan: &StepPlan) -> Self {
        let blob = model.bytes();
        ProductsKey {
            blob: (blob.as_ptr() as usize, blob.len()),
            hidden: episode.identity(),
            reset: plan.reset,
        }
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
