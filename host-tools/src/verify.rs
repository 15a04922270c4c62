//! `policy-tools verify`: replays a trainer trace through policy-core, step by step with its
//! episode starts and resets, and compares every output with the trainer's.

use policy_core::{Episode, Features, Model, Odometry, PolarGoal};
use serde_json::{json, Value};

use crate::error::ToolError;
use crate::trace::Trace;

/// Pass/fail thresholds, each with a default a CI run can override.
#[derive(Clone, Debug, PartialEq)]
pub struct Tolerances {
    pub logits_max_abs: f64,
    pub aux_max_abs: f64,
    pub value_max_abs: f64,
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
            value_max_abs: 5e-2,
            hidden_rel_l2: 1e-2,
            min_cosine: 0.9999,
            action_agreement: 0.995,
            near_tie_margin: 0.05,
        }
    }
}

/// Error statistics of one output over the whole trace (Polygraphy-style).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ErrorStats {
    pub count: usize,
    pub max_abs: f64,
    sum_abs: f64,
    pub max_rel: f64,
    sum_sq: f64,
    dot: f64,
    norm_ours: f64,
    norm_ref: f64,
}

impl ErrorStats {
    pub fn add(&mut self, ours: &[f32], reference: &[f32]) {
        for (&a, &b) in ours.iter().zip(reference) {
            let (a, b) = (a as f64, b as f64);
            let err = (a - b).abs();
            self.count += 1;
            self.max_abs = self.max_abs.max(err);
            self.sum_abs += err;
            // Relative error with a floor, so values near zero do not dominate.
            self.max_rel = self.max_rel.max(err / b.abs().max(1e-3));
            self.sum_sq += err * err;
            self.dot += a * b;
            self.norm_ours += a * a;
            self.norm_ref += b * b;
        }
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
        json!({"max_abs": self.max_abs, "mean_abs": self.mean_abs(), "max_rel": self.max_rel,
               "rmse": self.rmse(), "cosine": self.cosine(), "count": self.count})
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

#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    pub steps: usize,
    pub episodes: usize,
    pub resets: usize,
    pub logits: ErrorStats,
    pub aux_goal: ErrorStats,
    pub value: Option<ErrorStats>,
    pub hidden: Vec<ErrorStats>,
    /// Per layer: the worst step's relative L2 error and that step.
    pub hidden_rel_l2_max: Vec<(f64, usize)>,
    /// Per bucket of steps since the episode started (or reset): (mean, max) relative L2 of the
    /// top layer.
    pub hidden_growth: Vec<(f64, f64)>,
    pub agreement: f64,
    pub disagreements: Vec<Disagreement>,
    /// Steps where the reset rule fired on one side only.
    pub reset_mismatches: Vec<usize>,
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
pub fn run(model: &Model<'_>, trace: &Trace, tolerances: Tolerances) -> Result<Report, ToolError> {
    let c = *model.config();
    let req = model.requirements();
    let (a, h, l) = (c.num_actions, c.hidden_size, c.num_layers);
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut episode = Episode::new(&c, &mut hidden)?;
    let frame_bytes = 2 * c.tokens * c.embed_dim;
    let mut r = Report {
        steps: trace.steps,
        episodes: 0,
        resets: 0,
        logits: ErrorStats::default(),
        aux_goal: ErrorStats::default(),
        value: trace.value.as_ref().map(|_| ErrorStats::default()),
        hidden: vec![ErrorStats::default(); l],
        hidden_rel_l2_max: vec![(0.0, 0); l],
        hidden_growth: Vec::new(),
        agreement: 1.0,
        disagreements: Vec::new(),
        reset_mismatches: Vec::new(),
        tolerances,
    };
    let mut growth: Vec<(f64, f64, usize)> = Vec::new();
    let mut since_start = 0usize;
    for t in 0..trace.steps {
        let step_err = |error| ToolError::Step {
            step: Some(t),
            error,
        };
        if trace.episode_start[t] {
            let [r0, phi] = trace.goal[t];
            episode.start(PolarGoal { r: r0, phi }).map_err(step_err)?;
            r.episodes += 1;
            since_start = 0;
        }
        // The trainer's "none" is the embedding's extra row, index num_actions.
        let prev = trace.prev_action[t];
        episode
            .set_previous_action((prev != c.num_actions).then_some(prev))
            .map_err(step_err)?;
        let [x, y, theta, v, w] = trace.odometry[t];
        let odom = Odometry { x, y, theta, v, w };
        let features = Features::F16Le(&trace.features[t * frame_bytes..(t + 1) * frame_bytes]);
        let out = model
            .step(&mut scratch, &mut episode, features, &odom)
            .map_err(step_err)?;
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
        if let (Some(stats), Some(values), Some(ours)) =
            (r.value.as_mut(), trace.value.as_ref(), out.value)
        {
            stats.add(&[ours], &values[t..t + 1]);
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
            let ours = &episode.hidden()[layer * h..(layer + 1) * h];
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
    }
    r.agreement = 1.0 - r.disagreements.len() as f64 / trace.steps.max(1) as f64;
    r.hidden_growth = growth
        .iter()
        .map(|(sum, max, n)| (sum / (*n).max(1) as f64, *max))
        .collect();
    Ok(r)
}

/// One check of the report against its tolerance.
pub struct Check {
    pub name: String,
    pub measured: f64,
    pub limit: f64,
    pub pass: bool,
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
                pass: measured <= limit,
            })
        };
        le("logits max abs", self.logits.max_abs, t.logits_max_abs);
        le("aux_goal max abs", self.aux_goal.max_abs, t.aux_max_abs);
        if let Some(s) = &self.value {
            le("value max abs", s.max_abs, t.value_max_abs);
        }
        for (layer, (rel, _)) in self.hidden_rel_l2_max.iter().enumerate() {
            le(
                &format!("hidden[{layer}] rel L2 (worst step)"),
                *rel,
                t.hidden_rel_l2,
            );
        }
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
        le("reset mismatches", self.reset_mismatches.len() as f64, 0.0);
        let mut ge = |name: &str, measured: f64, limit: f64| {
            v.push(Check {
                name: name.into(),
                measured,
                limit,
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
            "\n{:<14} {:>11} {:>11} {:>11} {:>11} {:>10}",
            "output", "max abs", "mean abs", "max rel", "rmse", "cosine"
        );
        let mut row = |name: &str, e: &ErrorStats| {
            let _ = writeln!(
                s,
                "{:<14} {:>11.3e} {:>11.3e} {:>11.3e} {:>11.3e} {:>10.7}",
                name,
                e.max_abs,
                e.mean_abs(),
                e.max_rel,
                e.rmse(),
                e.cosine()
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
        let _ = writeln!(
            s,
            "\nhidden-state error growth (top layer, relative L2, by steps since start/reset):"
        );
        for (i, (mean, max)) in self.hidden_growth.iter().enumerate() {
            let _ = writeln!(
                s,
                "  steps {:>4}-{:<4} mean {:.3e}  max {:.3e}",
                i * GROWTH_BUCKET,
                (i + 1) * GROWTH_BUCKET - 1,
                mean,
                max
            );
        }
        let _ = writeln!(
            s,
            "\n{:<38} {:>12} {:>12}  result",
            "check", "measured", "limit"
        );
        for c in self.checks() {
            let _ = writeln!(
                s,
                "{:<38} {:>12.4e} {:>12.4e}  {}",
                c.name,
                c.measured,
                c.limit,
                if c.pass { "ok" } else { "FAIL" }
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
            "hidden": self.hidden.iter().map(|h| h.json()).collect::<Vec<_>>(),
            "hidden_rel_l2_max": self.hidden_rel_l2_max.iter().map(|(r, s)| json!({"rel_l2": r, "step": s})).collect::<Vec<_>>(),
            "hidden_growth": self.hidden_growth.iter().enumerate().map(|(i, (m, x))| json!({"from_step": i * GROWTH_BUCKET, "mean_rel_l2": m, "max_rel_l2": x})).collect::<Vec<_>>(),
            "action_agreement": self.agreement,
            "disagreements": self.disagreements.iter().map(|d| json!({"step": d.step, "ours": d.ours, "trainer": d.trainer, "trainer_margin": d.margin})).collect::<Vec<_>>(),
            "reset_mismatches": self.reset_mismatches,
            "checks": self.checks().iter().map(|c| json!({"name": c.name, "measured": c.measured, "limit": c.limit, "pass": c.pass})).collect::<Vec<_>>(),
            "pass": self.passed(),
        })
    }
}
