//! `policy-tools verify`: replays a trainer trace through policy-core, step by step with its
//! episode starts and resets, and compares every output with the trainer's.

use std::path::{Path, PathBuf};

use policy_core::{Activation, AttentionScore, Config, Model, Projector};
use serde_json::{json, Value};

use crate::error::ParityError;
use crate::input_check::InputCheck;
use crate::trace::Trace;
use crate::trace_replay::replay;

/// Pass/fail thresholds, each with a default a CI run can override.
#[derive(Clone, Debug, PartialEq)]
pub struct Tolerances {
    pub logits_max_abs: f64,
    pub aux_max_abs: f64,
    /// The value, per element as numpy's `allclose`: `|ours - trainer| <= value_atol +
    /// value_rtol * |trainer|`. The value is in units of the return (with the paper's reward
    /// up to ~30 over a 12 m path), so a step's allowance grows with its own value, not with
    /// the trace's largest one.
    pub value_atol: f64,
    /// See `value_atol`. It is a linear readout of the top hidden state, so its error follows
    /// that state's (bounded by `hidden_rel_l2`): the trained lidar agent's f16 blob, its top
    /// layer 0.79 % off at step 226, moves that step's value of 5.539 by 0.070, the most any
    /// committed fixture needs (3.6e-3 beyond `value_atol`); its value head scaled by 1.01 or
    /// 0.99 needs 6.6e-3 or 1.3e-2, and fails.
    pub value_rtol: f64,
    /// Per step and layer: |h - h_ref| / |h_ref|.
    pub hidden_rel_l2: f64,
    pub min_cosine: f64,
    /// Share of steps whose action must match.
    pub action_agreement: f64,
    /// A disagreement is acceptable only where the trainer's top-2 logits are this close.
    pub near_tie_margin: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Tolerances {
            logits_max_abs: 5e-2,
            aux_max_abs: 5e-2,
            value_atol: 5e-2,
            value_rtol: 5e-3,
            hidden_rel_l2: 1e-2,
            min_cosine: 0.9999,
            action_agreement: 0.995,
            near_tie_margin: 0.05,
        }
    }
}

/// Elements whose |reference| is below this share of their step's largest |reference| are left
/// out of [`ErrorStats::max_rel_large`]: the relative error of a value near zero says nothing
/// (a logit of 0.001 off by 0.008 is "800 %" off and changes no action).
pub const REL_FLOOR_SHARE: f64 = 0.1;

/// Error statistics of one output over the whole trace (Polygraphy-style).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ErrorStats {
    /// Elements compared.
    pub count: usize,
    /// Steps compared (calls of [`ErrorStats::add`]).
    pub steps: usize,
    pub max_abs: f64,
    sum_abs: f64,
    /// The worst step's relative L2 error, `|ours - ref| / |ref|` of the step's vector.
    pub max_rel_l2: f64,
    /// The step of `max_rel_l2`.
    pub max_rel_l2_step: usize,
    /// The largest `|ours - ref| / |ref|` over elements with `|ref|` at least
    /// [`REL_FLOOR_SHARE`] of their step's largest `|ref|`.
    pub max_rel_large: f64,
    /// The largest |reference| element.
    pub ref_max_abs: f64,
    sum_sq: f64,
    dot: f64,
    norm_ours: f64,
    norm_ref: f64,
}

impl ErrorStats {
    /// Adds one step's output.
    pub fn add(&mut self, ours: &[f32], reference: &[f32]) {
        let peak = reference.iter().fold(0f64, |m, &b| m.max((b as f64).abs()));
        let floor = REL_FLOOR_SHARE * peak;
        let (mut step_sq, mut step_ref_sq) = (0f64, 0f64);
        for (&a, &b) in ours.iter().zip(reference) {
            let (a, b) = (a as f64, b as f64);
            let err = (a - b).abs();
            self.count += 1;
            self.max_abs = self.max_abs.max(err);
            self.ref_max_abs = self.ref_max_abs.max(b.abs());
            self.sum_abs += err;
            if b.abs() >= floor && b != 0.0 {
                self.max_rel_large = self.max_rel_large.max(err / b.abs());
            }
            step_sq += err * err;
            step_ref_sq += b * b;
            self.dot += a * b;
            self.norm_ours += a * a;
            self.norm_ref += b * b;
        }
        self.sum_sq += step_sq;
        let rel_l2 = if step_ref_sq > 0.0 {
            (step_sq / step_ref_sq).sqrt()
        } else if step_sq > 0.0 {
            f64::INFINITY
        } else {
            0.0
        };
        if rel_l2 > self.max_rel_l2 {
            self.max_rel_l2 = rel_l2;
            self.max_rel_l2_step = self.steps;
        }
        self.steps += 1;
    }

    pub fn mean_abs(&self) -> f64 {
        self.sum_abs / self.count.max(1) as f64
    }

    pub fn rmse(&self) -> f64 {
        (self.sum_sq / self.count.max(1) as f64).sqrt()
    }

    pub fn cosine(&self) -> f64 {
        let d = (self.norm_ours * self.norm_ref).sqrt();
        if d == 0.0 {
            if self.norm_ours == self.norm_ref {
                1.0
            } else {
                0.0
            }
        } else {
            self.dot / d
        }
    }

    fn json(&self) -> Value {
        json!({"max_abs": self.max_abs, "mean_abs": self.mean_abs(), "rmse": self.rmse(),
               "max_step_rel_l2": self.max_rel_l2, "max_step_rel_l2_at_step": self.max_rel_l2_step,
               "max_rel_above_floor": self.max_rel_large, "rel_floor_share_of_step_max": REL_FLOOR_SHARE,
               "cosine": self.cosine(), "count": self.count, "steps": self.steps})
    }
}

/// The worst element against a per-element limit `atol + rtol * |trainer|` (numpy's
/// `allclose` rule).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Closeness {
    /// The largest `|ours - trainer| / (atol + rtol * |trainer|)`: at most 1 passes.
    pub worst_share: f64,
    /// Where it is, and the two values there.
    pub step: usize,
    pub ours: f64,
    pub trainer: f64,
}

impl Closeness {
    pub fn add(&mut self, step: usize, ours: f32, trainer: f32, atol: f64, rtol: f64) {
        let (a, b) = (f64::from(ours), f64::from(trainer));
        let err = (a - b).abs();
        let allowed = atol + rtol * b.abs();
        let share = if allowed > 0.0 {
            err / allowed
        } else if err > 0.0 {
            f64::INFINITY
        } else {
            0.0
        };
        if share > self.worst_share {
            *self = Closeness {
                worst_share: share,
                step,
                ours: a,
                trainer: b,
            };
        }
    }
}

/// One step where the actions differ.
#[derive(Clone, Debug, PartialEq)]
pub struct Disagreement {
    pub step: usize,
    pub ours: usize,
    pub trainer: usize,
    /// Trainer's top-1 minus top-2 logit.
    pub margin: f64,
}

/// Hidden-state error by position in the episode, in buckets of `GROWTH_BUCKET` steps.
pub const GROWTH_BUCKET: usize = 10;

/// The top layer's relative L2 error over the steps that are `GROWTH_BUCKET * i ..` steps
/// into their episode (or since its last reset).
#[derive(Clone, Debug, PartialEq)]
pub struct GrowthBucket {
    pub mean: f64,
    pub max: f64,
    /// Steps that fell in the bucket.
    pub steps: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    pub steps: usize,
    pub episodes: usize,
    pub resets: usize,
    pub logits: ErrorStats,
    pub aux_goal: ErrorStats,
    pub value: Option<ErrorStats>,
    /// The value against `value_atol + value_rtol * |trainer|`, element by element.
    pub value_close: Option<Closeness>,
    pub hidden: Vec<ErrorStats>,
    /// Per layer: the worst step's relative L2 error and that step.
    pub hidden_rel_l2_max: Vec<(f64, usize)>,
    /// Per bucket of steps since the episode started (or reset).
    pub hidden_growth: Vec<GrowthBucket>,
    pub agreement: f64,
    pub disagreements: Vec<Disagreement>,
    /// Steps where the reset rule fired on one side only.
    pub reset_mismatches: Vec<usize>,
    /// The trace's recorded encoder inputs against policy-core's (when the trace has them).
    pub inputs: Option<InputCheck>,
    pub tolerances: Tolerances,
}

fn top2_margin(logits: &[f32]) -> f64 {
    let mut s: Vec<f32> = logits.to_vec();
    s.sort_by(|a, b| b.total_cmp(a));
    (s[0] - s.get(1).copied().unwrap_or(f32::NEG_INFINITY)) as f64
}

fn argmax(v: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > v[best] {
            best = i;
        }
    }
    best
}

/// Replays `trace` through `model`.
pub fn run(
    model: &Model<'_>,
    trace: &Trace,
    tolerances: Tolerances,
) -> Result<Report, ParityError> {
    let c = *model.config();
    let (a, h, l) = (c.num_actions, c.hidden_size, c.num_layers);
    let mut r = Report {
        steps: trace.steps,
        episodes: 0,
        resets: 0,
        logits: ErrorStats::default(),
        aux_goal: ErrorStats::default(),
        value: trace.value.as_ref().map(|_| ErrorStats::default()),
        value_close: trace.value.as_ref().map(|_| Closeness::default()),
        hidden: vec![ErrorStats::default(); l],
        hidden_rel_l2_max: vec![(0.0, 0); l],
        hidden_growth: Vec::new(),
        agreement: 1.0,
        disagreements: Vec::new(),
        reset_mismatches: Vec::new(),
        inputs: None,
        tolerances,
    };
    let recorded_inputs = trace.odom_input.as_ref().zip(trace.goal_input.as_ref());
    let mut inputs = recorded_inputs.map(|_| InputCheck::default());
    let mut growth: Vec<(f64, f64, usize)> = Vec::new();
    let mut since_start = 0usize;
    replay(model, trace, |s| {
        let (t, out) = (s.t, s.out);
        if trace.episode_start[t] {
            r.episodes += 1;
            since_start = 0;
        }
        if let (Some(check), Some((odom, goal))) = (inputs.as_mut(), recorded_inputs) {
            check.add(t, &s.inputs, &odom[t], &goal[t]);
        }
        if out.reset != trace.reset[t] {
            r.reset_mismatches.push(t);
        }
        if trace.reset[t] {
            r.resets += 1;
            since_start = 0;
        }
        let ref_logits = &trace.logits[t * a..(t + 1) * a];
        r.logits.add(out.logits(), ref_logits);
        r.aux_goal.add(&out.aux_goal, &trace.aux_goal[t]);
        if let (Some(stats), Some(close), Some(values), Some(ours)) = (
            r.value.as_mut(),
            r.value_close.as_mut(),
            trace.value.as_ref(),
            out.value,
        ) {
            stats.add(&[ours], &values[t..t + 1]);
            let tol = &r.tolerances;
            close.add(t, ours, values[t], tol.value_atol, tol.value_rtol);
        }
        let trainer_action = argmax(ref_logits);
        if out.action != trainer_action {
            r.disagreements.push(Disagreement {
                step: t,
                ours: out.action,
                trainer: trainer_action,
                margin: top2_margin(ref_logits),
            });
        }
        for layer in 0..l {
            let ours = &s.hidden[layer * h..(layer + 1) * h];
            let theirs = &trace.hidden[(t * l + layer) * h..(t * l + layer + 1) * h];
            r.hidden[layer].add(ours, theirs);
            let num: f64 = ours
                .iter()
                .zip(theirs)
                .map(|(a, b)| ((a - b) as f64).powi(2))
                .sum::<f64>()
                .sqrt();
            let den: f64 = theirs
                .iter()
                .map(|b| (*b as f64).powi(2))
                .sum::<f64>()
                .sqrt()
                .max(1e-12);
            let rel = num / den;
            if rel > r.hidden_rel_l2_max[layer].0 {
                r.hidden_rel_l2_max[layer] = (rel, t);
            }
            if layer == l - 1 {
                let bucket = since_start / GROWTH_BUCKET;
                if growth.len() <= bucket {
                    growth.resize(bucket + 1, (0.0, 0.0, 0));
                }
                let g = &mut growth[bucket];
                g.0 += rel;
                g.1 = g.1.max(rel);
                g.2 += 1;
            }
        }
        since_start += 1;
    })?;
    r.inputs = inputs;
    r.agreement = 1.0 - r.disagreements.len() as f64 / trace.steps.max(1) as f64;
    r.hidden_growth = growth
        .iter()
        .map(|&(sum, max, steps)| GrowthBucket {
            mean: sum / steps.max(1) as f64,
            max,
            steps,
        })
        .collect();
    Ok(r)
}

/// Whether a check's limit is the most it may measure or the least.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bound {
    Max,
    Min,
}

impl Bound {
    pub fn name(self) -> &'static str {
        match self {
            Bound::Max => "max",
            Bound::Min => "min",
        }
    }

    fn symbol(self) -> &'static str {
        match self {
            Bound::Max => "<=",
            Bound::Min => ">=",
        }
    }
}

/// One check of the report against its tolerance.
pub struct Check {
    pub name: String,
    pub measured: f64,
    pub limit: f64,
    pub bound: Bound,
    pub pass: bool,
}

impl Check {
    /// Shares and cosines near 1 are printed so that one below 1 never reads as 1.
    fn shows_as_share(&self) -> bool {
        self.bound == Bound::Min && (0.0..=1.0).contains(&self.limit)
    }
}

/// A value in 0..=1 with enough digits to tell it from 1: `0.999999871`, or `1 - 3.2e-12`.
pub fn near_one(x: f64) -> String {
    let s = format!("{x:.9}");
    if x < 1.0 && s == "1.000000000" {
        format!("1 - {:.1e}", 1.0 - x)
    } else {
        s
    }
}

/// The name of the value's check in the table and the JSON.
pub const VALUE_CHECK: &str = "value |error| / limit (worst)";

/// The value's per-element rule with `t`'s numbers, as the report prints it.
pub fn value_rule(t: &Tolerances) -> String {
    format!(
        "|ours - trainer| <= {:.1e} + {:.1e} * |trainer|, per element (numpy's allclose)",
        t.value_atol, t.value_rtol
    )
}

impl Report {
    pub fn checks(&self) -> Vec<Check> {
        let t = &self.tolerances;
        let mut v = Vec::new();
        let mut le = |name: &str, measured: f64, limit: f64| {
            v.push(Check {
                name: name.into(),
                measured,
                limit,
                bound: Bound::Max,
                pass: measured <= limit,
            })
        };
        le("logits max abs", self.logits.max_abs, t.logits_max_abs);
        le("aux_goal max abs", self.aux_goal.max_abs, t.aux_max_abs);
        if let Some(c) = &self.value_close {
            le(VALUE_CHECK, c.worst_share, 1.0);
        }
        for (layer, (rel, _)) in self.hidden_rel_l2_max.iter().enumerate() {
            le(
                &format!("hidden[{layer}] rel L2 (worst step)"),
                *rel,
                t.hidden_rel_l2,
            );
        }
        // Only a run with disagreements has a margin to check.
        if !self.disagreements.is_empty() {
            let worst_tie = self
                .disagreements
                .iter()
                .map(|d| d.margin)
                .fold(0.0, f64::max);
            le(
                "disagreement top-2 margin (max)",
                worst_tie,
                t.near_tie_margin,
            );
        }
        le("reset mismatches", self.reset_mismatches.len() as f64, 0.0);
        if let Some(inputs) = &self.inputs {
            le(
                "encoder input steps differing",
                inputs.diverging_steps as f64,
                0.0,
            );
        }
        let mut ge = |name: &str, measured: f64, limit: f64| {
            v.push(Check {
                name: name.into(),
                measured,
                limit,
                bound: Bound::Min,
                pass: measured >= limit,
            })
        };
        ge("action agreement", self.agreement, t.action_agreement);
        ge("logits cosine", self.logits.cosine(), t.min_cosine);
        for (layer, s) in self.hidden.iter().enumerate() {
            ge(&format!("hidden[{layer}] cosine"), s.cosine(), t.min_cosine);
        }
        v
    }

    pub fn passed(&self) -> bool {
        self.checks().iter().all(|c| c.pass)
    }

    /// The human-readable table.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{} steps, {} episodes, {} resets",
            self.steps, self.episodes, self.resets
        );
        let _ = writeln!(
            s,
            "\n{:<14} {:>11} {:>11} {:>11} {:>12} {:>11} {:>14}",
            "output", "max abs", "mean abs", "rmse", "step rel L2", "rel (big)", "cosine"
        );
        let mut row = |name: &str, e: &ErrorStats| {
            let _ = writeln!(
                s,
                "{:<14} {:>11.3e} {:>11.3e} {:>11.3e} {:>12.3e} {:>11.3e} {:>14}",
                name,
                e.max_abs,
                e.mean_abs(),
                e.rmse(),
                e.max_rel_l2,
                e.max_rel_large,
                near_one(e.cosine())
            );
        };
        row("logits", &self.logits);
        row("aux_goal", &self.aux_goal);
        if let Some(v) = &self.value {
            row("value", v);
        }
        for (layer, e) in self.hidden.iter().enumerate() {
            row(&format!("hidden[{layer}]"), e);
        }
        let _ = writeln!(
            s,
            "step rel L2: |ours - trainer| / |trainer| of one step's vector, the worst step.\n\
             rel (big): the largest |ours - trainer| / |trainer| of an element at least {:.0}% of\n\
             its step's largest |trainer| (elements near zero are left out: their relative error\n\
             says nothing). Both are shown, not checked; the checks are below.",
            100.0 * REL_FLOOR_SHARE
        );
        let _ = writeln!(
            s,
            "\nactions: {:.2}% agree ({} of {} steps differ)",
            100.0 * self.agreement,
            self.disagreements.len(),
            self.steps
        );
        for d in self.disagreements.iter().take(20) {
            let _ = writeln!(
                s,
                "  step {:>6}: ours {:>2}, trainer {:>2}, trainer top-2 margin {:.4}",
                d.step, d.ours, d.trainer, d.margin
            );
        }
        if let Some(inputs) = &self.inputs {
            let _ = writeln!(s, "\n{}", inputs.summary());
        }
        let _ = writeln!(
            s,
            "\nhidden-state error growth (top layer, relative L2, by steps since start/reset):"
        );
        for (i, b) in self.hidden_growth.iter().enumerate() {
            let _ = writeln!(
                s,
                "  steps {:>4}-{:<4} ({:>6} steps)  mean {:.3e}  max {:.3e}",
                i * GROWTH_BUCKET,
                (i + 1) * GROWTH_BUCKET - 1,
                b.steps,
                b.mean,
                b.max
            );
        }
        let _ = writeln!(
            s,
            "\n{:<38} {:>14} {:>17}  result",
            "check", "measured", "limit"
        );
        for c in self.checks() {
            let (measured, limit) = if c.shows_as_share() {
                (near_one(c.measured), format!("{:.9}", c.limit))
            } else {
                (format!("{:.4e}", c.measured), format!("{:.4e}", c.limit))
            };
            let _ = writeln!(
                s,
                "{:<38} {:>14} {:>3} {:>13}  {}",
                c.name,
                measured,
                c.bound.symbol(),
                limit,
                if c.pass { "ok" } else { "FAIL" }
            );
        }
        if let Some(c) = &self.value_close {
            let t = &self.tolerances;
            let _ = writeln!(
                s,
                "value limit: {}; worst at step {}: trainer {:.4}, ours {:.4}, off by {:.3e} of {:.3e}",
                value_rule(t),
                c.step,
                c.trainer,
                c.ours,
                (c.ours - c.trainer).abs(),
                t.value_atol + t.value_rtol * c.trainer.abs()
            );
        }
        if self.disagreements.is_empty() {
            let _ = writeln!(
                s,
                "(no action disagreements: the top-2 margin check does not apply)"
            );
        }
        let _ = writeln!(s, "\n{}", if self.passed() { "PASS" } else { "FAIL" });
        s
    }

    pub fn json(&self) -> Value {
        json!({
            "steps": self.steps, "episodes": self.episodes, "resets": self.resets,
            "logits": self.logits.json(), "aux_goal": self.aux_goal.json(),
            "value": self.value.as_ref().map(|v| v.json()),
            "value_rule": self.value_close.as_ref().map(|c| json!({
                "rule": value_rule(&self.tolerances),
                "atol": self.tolerances.value_atol, "rtol": self.tolerances.value_rtol,
                "worst": {"share_of_limit": c.worst_share, "step": c.step, "ours": c.ours, "trainer": c.trainer},
            })),
            "hidden": self.hidden.iter().map(|h| h.json()).collect::<Vec<_>>(),
            "hidden_rel_l2_max": self.hidden_rel_l2_max.iter().map(|(r, s)| json!({"rel_l2": r, "step": s})).collect::<Vec<_>>(),
            "hidden_growth": self.hidden_growth.iter().enumerate().map(|(i, b)| json!({"from_step": i * GROWTH_BUCKET, "steps": b.steps, "mean_rel_l2": b.mean, "max_rel_l2": b.max})).collect::<Vec<_>>(),
            "action_agreement": self.agreement,
            "disagreements": self.disagreements.iter().map(|d| json!({"step": d.step, "ours": d.ours, "trainer": d.trainer, "trainer_margin": d.margin})).collect::<Vec<_>>(),
            "reset_mismatches": self.reset_mismatches,
            "encoder_inputs": self.inputs.as_ref().map(|i| i.json()),
            "checks": self.checks().iter().map(|c| json!({"name": c.name, "measured": c.measured, "limit": c.limit, "bound": c.bound.name(), "pass": c.pass})).collect::<Vec<_>>(),
            "pass": self.passed(),
        })
    }
}

/// What a report checked, so that a saved report can be traced to its inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct Provenance {
    pub blob: PathBuf,
    /// SHA-256 of the blob file's bytes.
    pub blob_sha256: String,
    pub trace: PathBuf,
    /// The model config the blob carries.
    pub config: Value,
    pub tool_version: &'static str,
    pub command_line: Vec<String>,
}

impl Provenance {
    /// The blob at `blob` (its bytes `blob_bytes`, its config `config`) against the trace at
    /// `trace`, checked by this process's command line.
    pub fn new(blob: &Path, blob_bytes: &[u8], config: &Config, trace: &Path) -> Self {
        // Absolute paths: a saved report is read from elsewhere than where it was made.
        let absolute = |p: &Path| p.canonicalize().unwrap_or_else(|_| p.to_path_buf());
        Provenance {
            blob: absolute(blob),
            blob_sha256: blob_files::sha256_hex(blob_bytes),
            trace: absolute(trace),
            config: config_json(config),
            tool_version: env!("CARGO_PKG_VERSION"),
            command_line: std::env::args().collect(),
        }
    }

    pub fn json(&self) -> Value {
        json!({
            "blob": self.blob.display().to_string(),
            "blob_sha256": self.blob_sha256,
            "trace": self.trace.display().to_string(),
            "config": self.config,
            "tool": format!("policy-tools {}", self.tool_version),
            "command_line": self.command_line,
        })
    }
}

impl Report {
    /// [`Report::json`] with what was checked, under `"input"`.
    pub fn json_with(&self, provenance: &Provenance) -> Value {
        let mut v = self.json();
        v["input"] = provenance.json();
        v
    }
}

/// A blob's config in the names of config.json (weights/README.md, section 1).
pub fn config_json(c: &Config) -> Value {
    let projector = match c.projector {
        Projector::CrossAttention { queries, heads } => {
            json!({"kind": "cap", "queries": queries, "heads": heads})
        }
        Projector::PureAttention { queries, score } => json!({"kind": "pap", "queries": queries,
            "score": match score { AttentionScore::Dot => "dot", AttentionScore::Cosine => "cosine" }}),
        Projector::LinearPatchwise { dim } => json!({"kind": "lpr", "dim": dim}),
        Projector::Pca { components } => json!({"kind": "pca", "components": components}),
        Projector::SelfAttention { qk_dim, value_dim } => {
            json!({"kind": "sap", "qk_dim": qk_dim, "value_dim": value_dim})
        }
        Projector::Lidar { convs } => {
            let layers = convs.layers();
            json!({"kind": "lidar",
                "channels": layers.iter().map(|l| l.channels).collect::<Vec<_>>(),
                "kernels": layers.iter().map(|l| l.kernel).collect::<Vec<_>>(),
                "strides": layers.iter().map(|l| l.stride).collect::<Vec<_>>()})
        }
    };
    let activation = match c.activation {
        Activation::Relu => "relu",
        Activation::Tanh => "tanh",
        Activation::Gelu => "gelu",
        Activation::Identity => "identity",
    };
    json!({
        "projector": projector, "tokens": c.tokens, "embed_dim": c.embed_dim,
        "visual_dim": c.visual_dim, "odom_dim": c.odom_dim, "num_actions": c.num_actions,
        "action_embed_dim": c.action_embed_dim, "goal_dim": c.goal_dim,
        "hidden_size": c.hidden_size, "num_layers": c.num_layers, "activation": activation,
        "has_value_head": c.has_value_head, "reset_radius": c.reset_radius,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn elements_near_zero_do_not_make_the_relative_error() {
        let mut e = ErrorStats::default();
        // 0.001 off by 0.008 is 800 %, but it is below 10 % of the step's largest value.
        e.add(&[10.0, 0.009], &[10.1, 0.001]);
        assert!((e.max_rel_large - 0.1 / 10.1).abs() < 1e-6, "{e:?}");
        assert!(e.max_rel_l2 < 0.011, "{e:?}");
        e.add(&[2.0, 0.0], &[1.0, 0.0]);
        assert_eq!(e.max_rel_l2_step, 1);
        assert!((e.max_rel_l2 - 1.0).abs() < 1e-12);
        assert_eq!(e.steps, 2);
    }

    /// Per element: 0.07 off is fine at a value of 20 but not at 1, although the trace's
    /// largest value (which the old limit scaled with) is the same; and every value 1 % off
    /// fails once a value is large enough for the relative part to matter.
    #[test]
    fn the_value_limit_is_per_element_absolute_plus_relative() {
        let t = Tolerances::default();
        let share = |pairs: &[(f32, f32)]| {
            let mut c = Closeness::default();
            for (step, &(ours, trainer)) in pairs.iter().enumerate() {
                c.add(step, ours, trainer, t.value_atol, t.value_rtol);
            }
            c
        };
        let c = share(&[(20.07, 20.0), (-25.0, -25.0), (1.02, 1.0)]);
        assert!(c.worst_share <= 1.0, "{c:?}");
        assert_eq!(c.step, 0);
        assert!(
            (c.worst_share - 0.07 / (0.05 + 0.005 * 20.0)).abs() < 1e-4,
            "{c:?}"
        );
        let c = share(&[(20.0, 20.0), (-25.0, -25.0), (1.07, 1.0)]);
        assert!(c.worst_share > 1.0, "{c:?}");
        assert_eq!((c.step, c.trainer), (2, 1.0));
        let returns = [0.5f32, 3.0, 12.0, 20.0, -25.0];
        let one_percent: Vec<(f32, f32)> = returns.iter().map(|&v| (1.01 * v, v)).collect();
        let c = share(&one_percent);
        assert!(c.worst_share > 1.0, "{c:?}");
        assert_eq!(c.trainer, -25.0);
        assert_eq!(share(&[(0.0, 0.0)]).worst_share, 0.0);
    }

    #[test]
    fn a_value_just_below_one_is_not_printed_as_one() {
        assert_eq!(near_one(1.0), "1.000000000");
        assert_eq!(near_one(0.99999), "0.999990000");
        assert!(
            near_one(1.0 - 1e-12).starts_with("1 - 1.0e-12"),
            "{}",
            near_one(1.0 - 1e-12)
        );
    }
}
