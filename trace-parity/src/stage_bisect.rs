//! When verify fails: which stage of the step first drifts from the checkpoint's f32 weights,
//! and which of its tensors to widen.
//!
//! The blob under test and a blob of the same checkpoint with every weight matrix in f32 are
//! replayed on the same trace; at every step their projector outputs, each GRU layer's hidden
//! state and the logits are compared. Each stage may add one share of the error budget: with
//! `n = layers + 1` relative stages, the projector may reach `hidden_rel_l2 / n`, GRU layer `l`
//! `(l + 2) / n` of it (the top layer the whole tolerance verify checks), the heads the whole
//! logits tolerance. The first stage over its share is where the precision was lost; its
//! narrower-than-f32 tensors are the ones to widen (int8 first, then the larger).

use blob_files::tensor_name;
use policy_core::blob::{Dtype, TensorId};
use policy_core::Model;
use serde_json::{json, Value};

use crate::error::ParityError;
use crate::trace::Trace;
use crate::trace_replay::{max_abs, record, rel_l2};
use crate::verify::{self, Tolerances};

/// A part of the step, in data-flow order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// The projector and its output layer.
    Projector,
    /// A GRU layer (layer 0 with the state encoders that feed it).
    Gru(usize),
    /// Policy, auxiliary and value heads.
    Heads,
}

impl Stage {
    pub fn name(self) -> String {
        match self {
            Stage::Projector => "projector output".to_string(),
            Stage::Gru(0) => "GRU layer 0 (with the state encoders)".to_string(),
            Stage::Gru(l) => format!("GRU layer {l}"),
            Stage::Heads => "heads".to_string(),
        }
    }

    /// The stage a tensor belongs to.
    pub fn of(id: TensorId) -> Stage {
        match (id.gru_layer(), id.0) {
            (Some(l), _) => Stage::Gru(l),
            (None, 0x0000..=0x000F) => Stage::Projector,
            (None, 0x0010..=0x001F) => Stage::Gru(0),
            _ => Stage::Heads,
        }
    }
}

/// One stage's error against the f32 replay.
#[derive(Clone, Debug, PartialEq)]
pub struct StageError {
    pub stage: Stage,
    /// `rel_l2` (projector, GRU) or `max_abs` (heads' logits).
    pub metric: &'static str,
    /// The worst step's value and that step.
    pub measured: f64,
    pub step: usize,
    pub share: f64,
}

impl StageError {
    pub fn exceeds(&self) -> bool {
        self.measured.is_nan() || self.measured > self.share
    }
}

/// The bisection of a failed verify.
#[derive(Clone, Debug, PartialEq)]
pub struct Bisection {
    pub stages: Vec<StageError>,
    /// Index into `stages` of the first over its share.
    pub first: Option<usize>,
    /// That stage's tensors narrower than f32, in the order to widen them.
    pub widen: Vec<String>,
    /// Whether the all-f32 blob passes verify (if not, precision is not the cause).
    pub reference_passes: bool,
}

/// Compares `model` with `reference` (the checkpoint with every weight matrix in f32) on
/// `trace`, stage by stage.
pub fn bisect(
    model: &Model<'_>,
    reference: &Model<'_>,
    trace: &Trace,
    tolerances: &Tolerances,
) -> Result<Bisection, ParityError> {
    let c = *model.config();
    let ours = record(model, trace)?;
    let wide = record(reference, trace)?;
    let reference_passes = verify::run(reference, trace, tolerances.clone())?.passed();
    let (h, l, v, a) = (c.hidden_size, c.num_layers, c.visual_dim, c.num_actions);
    let n = (l + 1) as f64;
    let worst = |per_step: &dyn Fn(usize) -> f64| {
        (0..ours.steps).fold((0.0, 0), |(m, at), t| {
            let e = per_step(t);
            if e > m || (e.is_nan() && !m.is_nan()) {
                (e, t)
            } else {
                (m, at)
            }
        })
    };
    // The stage's worst step by `per_step`, measured by `metric`, against its `share`.
    let stage = |stage, metric, per_step: &dyn Fn(usize) -> f64, share| {
        let (measured, step) = worst(per_step);
        StageError {
            stage,
            metric,
            measured,
            step,
            share,
        }
    };
    // Step t's values of a per-step record `n` wide.
    let step = |t: usize, n: usize| t * n..(t + 1) * n;
    let mut stages = vec![stage(
        Stage::Projector,
        "rel_l2",
        &|t| rel_l2(&ours.visual[step(t, v)], &wide.visual[step(t, v)]),
        tolerances.hidden_rel_l2 / n,
    )];
    for layer in 0..l {
        let at = |t: usize| (t * l + layer) * h..(t * l + layer + 1) * h;
        stages.push(stage(
            Stage::Gru(layer),
            "rel_l2",
            &|t| rel_l2(&ours.hidden[at(t)], &wide.hidden[at(t)]),
            tolerances.hidden_rel_l2 * (layer + 2) as f64 / n,
        ));
    }
    stages.push(stage(
        Stage::Heads,
        "max_abs",
        &|t| max_abs(&ours.logits[step(t, a)], &wide.logits[step(t, a)]),
        tolerances.logits_max_abs,
    ));
    let first = stages.iter().position(StageError::exceeds);
    let widen = match first {
        Some(i) => to_widen(model, stages[i].stage),
        None => Vec::new(),
    };
    Ok(Bisection {
        stages,
        first,
        widen,
        reference_passes,
    })
}

/// `stage`'s tensors stored narrower than f32: int8 before f16, larger before smaller.
fn to_widen(model: &Model<'_>, stage: Stage) -> Vec<String> {
    let table = model.tensor_table();
    let mut narrow: Vec<_> = table
        .as_slice()
        .iter()
        .filter(|s| Stage::of(s.id) == stage && s.dtype != Dtype::F32)
        .collect();
    narrow.sort_by_key(|s| (s.dtype != Dtype::I8, std::cmp::Reverse(s.rows * s.cols)));
    narrow
        .iter()
        .map(|s| format!("{} ({})", tensor_name(s.id), s.dtype.name()))
        .collect()
}

impl Bisection {
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "\nstage by stage against the checkpoint's f32 weights (worst step):"
        );
        for (i, e) in self.stages.iter().enumerate() {
            let mark = if Some(i) == self.first {
                "  <- first over its share"
            } else {
                ""
            };
            let _ = writeln!(
                s,
                "  {:<38} {:<7} {:>10.3e} at step {:>5}  share {:>9.3e}{mark}",
                e.stage.name(),
                e.metric,
                e.measured,
                e.step,
                e.share
            );
        }
        if !self.reference_passes {
            let _ = writeln!(
                s,
                "the checkpoint with every weight matrix in f32 fails verify as well: the failure \
                 is not (only) the blob's precision"
            );
        }
        match self.first {
            Some(i) if !self.widen.is_empty() => {
                let _ = writeln!(
                    s,
                    "first diverging stage: {}; widen {}",
                    self.stages[i].stage.name(),
                    self.widen.join(", ")
                );
            }
            Some(i) => {
                let _ = writeln!(
                    s,
                    "first diverging stage: {} (all its tensors already f32)",
                    self.stages[i].stage.name()
                );
            }
            None => {
                let _ = writeln!(s, "no stage exceeds its share of the tolerance");
            }
        }
        s
    }

    pub fn json(&self) -> Value {
        json!({
            "stages": self.stages.iter().map(|e| json!({"stage": e.stage.name(), "metric": e.metric,
                "measured": e.measured, "at_step": e.step, "share": e.share, "exceeds": e.exceeds()})).collect::<Vec<_>>(),
            "first_diverging_stage": self.first.map(|i| self.stages[i].stage.name()),
            "widen": self.widen,
            "f32_reference_passes": self.reference_passes,
        })
    }
}
