//! `quantize --precision auto --trace TRACE`: a dtype per weight matrix chosen by measured
//! sensitivity, and the check that a fixed plan (`--precision int8 --trace`) passes.
//!
//! Sensitivity: starting from every matrix in f32, each matrix alone is rounded to f16 and to
//! int8 and the trace replayed; its drift is the worst logits max-abs and hidden relative L2
//! against the f32 replay, each over verify's tolerance. Plan: the moves (a matrix to a
//! narrower dtype) are tried in order of bytes saved per unit of drift, and one is kept only
//! if the whole plan still passes verify on the trace. Rounding errors do not add up linearly
//! (they cancel, or compound through the GRU), so every kept move is verified with all the
//! earlier ones in place: the final plan passes by construction, and a plan that cannot pass
//! is refused with the tensors named.
//!
//! int8 comes in two products over the same bytes: int8q (integer activations, exact integer
//! sums, the same bits on every target) and int8 (f32 activations). A move to int8 tries
//! int8q first and keeps it if the plan passes, int8 only if int8q does not: a plan the
//! planner picks is then bit-identical between the host and the Cortex-M wherever it can be.

use policy_core::blob::{expected_tensors, Dtype, TensorId};
use policy_core::{AlignedBuf, Model};
use serde_json::{json, Value};

use blob_files::tensor_name;
use checkpoint_import::{Folded, ModelSpec};
use trace_parity::trace_replay::{max_abs, record, rel_l2, Recording};
use trace_parity::verify::{self, near_one, Bound, Report, Tolerances};
use trace_parity::Trace;

use crate::{quantize_folded, Plan, QuantizeError};

/// How far one rounding moves the outputs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Drift {
    /// Logits max abs against the trainer's trace (what verify checks).
    pub logits_vs_trace: f64,
    /// Logits max abs against the all-f32 replay.
    pub logits_vs_f32: f64,
    /// Worst step and layer's hidden relative L2 against the all-f32 replay.
    pub hidden_vs_f32: f64,
}

impl Drift {
    /// The larger of the two drifts, each as a share of its tolerance.
    pub fn score(&self, t: &Tolerances) -> f64 {
        (self.logits_vs_f32 / t.logits_max_abs).max(self.hidden_vs_f32 / t.hidden_rel_l2)
    }

    fn json(&self, t: &Tolerances) -> Value {
        json!({"logits_max_abs_vs_trace": self.logits_vs_trace, "logits_max_abs_vs_f32": self.logits_vs_f32,
               "hidden_rel_l2_vs_f32": self.hidden_vs_f32, "share_of_tolerance": self.score(t)})
    }
}

/// One weight matrix of the plan.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorRow {
    pub id: TensorId,
    pub name: String,
    pub rows: usize,
    pub cols: usize,
    /// The dtype the plan gives it.
    pub dtype: Dtype,
    pub bytes: usize,
    /// Alone in f16 / alone in int8, the rest in f32.
    pub f16: Drift,
    pub int8: Drift,
}

/// A measured plan and what it was measured with.
#[derive(Clone, Debug)]
pub struct Measured {
    pub plan: Plan,
    /// The weight matrices, in blob order.
    pub rows: Vec<TensorRow>,
    /// Verify on the trace with the plan.
    pub report: Report,
    pub blob: Vec<u8>,
    pub f16_bytes: usize,
    pub tolerances: Tolerances,
}

/// Why no plan is given.
#[derive(Clone, Debug)]
pub struct Refusal {
    pub reason: String,
    /// The tensors at fault, each with what to do about it.
    pub tensors: Vec<String>,
    pub rows: Vec<TensorRow>,
    pub report: Report,
}

/// The outcome of a measured quantisation.
#[derive(Clone, Debug)]
pub enum Outcome {
    Plan(Box<Measured>),
    Refused(Box<Refusal>),
}

struct Search<'a> {
    spec: &'a ModelSpec,
    folded: &'a [Folded],
    trace: &'a Trace,
    tolerances: Tolerances,
}

impl<'a> Search<'a> {
    fn new(
        spec: &'a ModelSpec,
        folded: &'a [Folded],
        trace: &'a Trace,
        tolerances: Tolerances,
    ) -> Self {
        Search {
            spec,
            folded,
            trace,
            tolerances,
        }
    }

    fn blob(&self, plan: &Plan) -> Result<Vec<u8>, QuantizeError> {
        Ok(quantize_folded(self.spec, self.folded, plan)?.blob)
    }

    fn verify(&self, blob: &[u8]) -> Result<Report, QuantizeError> {
        let buf = AlignedBuf::from_bytes(blob);
        let model = Model::from_bytes(buf.as_bytes())?;
        Ok(verify::run(&model, self.trace, self.tolerances.clone())?)
    }

    fn record(&self, blob: &[u8]) -> Result<Recording, QuantizeError> {
        let buf = AlignedBuf::from_bytes(blob);
        Ok(record(&Model::from_bytes(buf.as_bytes())?, self.trace)?)
    }

    fn drift(&self, plan: &Plan, wide: &Recording) -> Result<Drift, QuantizeError> {
        let r = self.record(&self.blob(plan)?)?;
        let c = &self.spec.config;
        let h = c.hidden_size;
        let hidden_vs_f32 = r
            .hidden
            .chunks(h)
            .zip(wide.hidden.chunks(h))
            .map(|(a, b)| rel_l2(a, b))
            .fold(0.0, f64::max);
        Ok(Drift {
            logits_vs_trace: max_abs(&r.logits, &self.trace.logits),
            logits_vs_f32: max_abs(&r.logits, &wide.logits),
            hidden_vs_f32,
        })
    }

    /// Every weight matrix's drift alone in f16 and alone in int8.
    fn sensitivities(&self) -> Result<Vec<TensorRow>, QuantizeError> {
        let c = &self.spec.config;
        let wide = Plan::f32(c);
        let reference = self.record(&self.blob(&wide)?)?;
        let mut rows = Vec::new();
        for s in expected_tensors(c).as_slice() {
            if s.dtype != Dtype::F16 {
                continue; // biases, score vectors, actions: f32 in every plan
            }
            rows.push(TensorRow {
                id: s.id,
                name: tensor_name(s.id),
                rows: s.rows,
                cols: s.cols,
                dtype: Dtype::F32,
                bytes: s.with_dtype(Dtype::F32).bytes(),
                f16: self.drift(&wide.with(s.id, Dtype::F16), &reference)?,
                int8: self.drift(&wide.with(s.id, Dtype::I8), &reference)?,
            });
        }
        Ok(rows)
    }
}

fn bytes_of(rows: usize, cols: usize, d: Dtype) -> usize {
    d.bytes(rows, cols).unwrap_or(usize::MAX)
}

/// How narrow a dtype is: int8 (either product) < f16 < f32.
fn width(d: Dtype) -> u8 {
    match d {
        Dtype::I8 | Dtype::I8Q => 1,
        Dtype::F16 => 2,
        Dtype::F32 => 4,
    }
}

/// `--precision auto --trace`: the smallest plan found that passes verify on `trace`.
pub fn choose(
    spec: &ModelSpec,
    folded: &[Folded],
    trace: &Trace,
    tolerances: Tolerances,
) -> Result<Outcome, QuantizeError> {
    let search = Search::new(spec, folded, trace, tolerances);
    let c = &spec.config;
    let mut plan = Plan::f32(c);
    let mut blob = search.blob(&plan)?;
    let mut report = search.verify(&blob)?;
    let mut rows = search.sensitivities()?;
    if !report.passed() {
        return Ok(Outcome::Refused(Box::new(Refusal {
            reason: format!(
                "every weight matrix in f32 already fails verify on the trace ({}): no precision \
                 plan can pass it; the trace or the checkpoint is at fault",
                failed_checks(&report)
            ),
            tensors: Vec::new(),
            rows,
            report,
        })));
    }
    let t = &search.tolerances;
    // (row, dtype, bytes saved per unit of drift)
    let mut moves: Vec<(usize, Dtype, f64)> = Vec::new();
    for (i, r) in rows.iter().enumerate() {
        for (d, drift) in [(Dtype::F16, r.f16), (Dtype::I8, r.int8)] {
            let saved = (r.bytes - bytes_of(r.rows, r.cols, d)) as f64;
            moves.push((i, d, saved / drift.score(t).max(1e-12)));
        }
    }
    moves.sort_by(|a, b| b.2.total_cmp(&a.2));
    for (i, d, _) in moves {
        let (id, r, c) = (rows[i].id, rows[i].rows, rows[i].cols);
        if width(d) >= width(rows[i].dtype) {
            continue;
        }
        // int8: integer activations first (bit-identical on every target), then f32 ones.
        let tries: &[Dtype] = if d == Dtype::I8 {
            &[Dtype::I8Q, Dtype::I8]
        } else {
            &[d]
        };
        for &d in tries {
            let trial = plan.with(id, d);
            let trial_blob = search.blob(&trial)?;
            let trial_report = search.verify(&trial_blob)?;
            if trial_report.passed() {
                (plan, blob, report) = (trial, trial_blob, trial_report);
                rows[i].dtype = d;
                rows[i].bytes = bytes_of(r, c, d);
                break;
            }
        }
    }
    let f16_bytes = search.blob(&Plan::f16(c))?.len();
    Ok(Outcome::Plan(Box::new(Measured {
        plan,
        rows,
        report,
        blob,
        f16_bytes,
        tolerances: search.tolerances,
    })))
}

/// `--precision int8 --trace` (or any fixed plan): the blob if it passes verify on `trace`;
/// otherwise refused, naming the int8 tensors to widen to f16 (most sensitive first) until it
/// would pass.
pub fn check_fixed(
    spec: &ModelSpec,
    folded: &[Folded],
    trace: &Trace,
    tolerances: Tolerances,
    plan: &Plan,
) -> Result<Outcome, QuantizeError> {
    let search = Search::new(spec, folded, trace, tolerances);
    let blob = search.blob(plan)?;
    let report = search.verify(&blob)?;
    let mut rows = search.sensitivities()?;
    for r in &mut rows {
        r.dtype = plan.dtype(r.id).unwrap_or(Dtype::F16);
        r.bytes = bytes_of(r.rows, r.cols, r.dtype);
    }
    let f16_bytes = search.blob(&Plan::f16(&spec.config))?.len();
    if report.passed() {
        return Ok(Outcome::Plan(Box::new(Measured {
            plan: plan.clone(),
            rows,
            report,
            blob,
            f16_bytes,
            tolerances: search.tolerances,
        })));
    }
    let t = &search.tolerances;
    let mut narrow: Vec<&TensorRow> = rows.iter().filter(|r| r.dtype.is_int8()).collect();
    narrow.sort_by(|a, b| b.int8.score(t).total_cmp(&a.int8.score(t)));
    let mut widened = plan.clone();
    let mut named = Vec::new();
    for r in &narrow {
        widened.set(r.id, Dtype::F16);
        named.push(format!(
            "{} ({}; alone in int8: {:.0}% of the tolerance)",
            r.name,
            r.dtype,
            100.0 * r.int8.score(t)
        ));
        if search.verify(&search.blob(&widened)?)?.passed() {
            break;
        }
    }
    Ok(Outcome::Refused(Box::new(Refusal {
        reason: format!(
            "the plan fails verify on the trace ({}); widen to f16",
            failed_checks(&report)
        ),
        tensors: named,
        rows,
        report,
    })))
}

/// `logits max abs 9.1e-2 > 5.0e-2, ...`
pub fn failed_checks(r: &Report) -> String {
    r.checks()
        .iter()
        .filter(|c| !c.pass)
        .map(|c| match c.bound {
            Bound::Max => format!("{} {:.3e} > {:.3e}", c.name, c.measured, c.limit),
            // Shares and cosines near 1 need their digits.
            Bound::Min => format!("{} {} < {}", c.name, near_one(c.measured), c.limit),
        })
        .collect::<Vec<_>>()
        .join(", ")
}

fn rows_json(rows: &[TensorRow], t: &Tolerances) -> Value {
    rows.iter()
        .map(|r| {
            json!({"name": r.name, "id": format!("{:#06x}", r.id.0), "shape": [r.rows, r.cols],
                   "dtype": r.dtype.name(), "bytes": r.bytes,
                   "bytes_f16": bytes_of(r.rows, r.cols, Dtype::F16),
                   "sensitivity": {"f16": r.f16.json(t), "int8": r.int8.json(t)}})
        })
        .collect()
}

impl Outcome {
    /// The per-tensor table and the verdict, for `--plan-json`.
    pub fn json(&self) -> Value {
        match self {
            Outcome::Plan(m) => json!({
                "accepted": true,
                "blob_bytes": m.blob.len(), "f16_blob_bytes": m.f16_bytes,
                "saved_vs_f16_bytes": m.f16_bytes as i64 - m.blob.len() as i64,
                "tensors": rows_json(&m.rows, &m.tolerances),
                "verify": m.report.json(),
            }),
            Outcome::Refused(r) => json!({
                "accepted": false, "reason": r.reason, "widen": r.tensors,
                "tensors": rows_json(&r.rows, &r.report.tolerances),
                "verify": r.report.json(),
            }),
        }
    }

    /// The per-tensor table for the terminal.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let (rows, t) = match self {
            Outcome::Plan(m) => (&m.rows, &m.tolerances),
            Outcome::Refused(r) => (&r.rows, &r.report.tolerances),
        };
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:<22} {:>11} {:>5} {:>10} {:>14} {:>14}",
            "matrix", "shape", "dtype", "bytes", "f16 drift", "int8 drift"
        );
        for r in rows {
            let _ = writeln!(
                s,
                "{:<22} {:>11} {:>5} {:>10} {:>13.1}% {:>13.1}%",
                r.name,
                format!("{}x{}", r.rows, r.cols),
                r.dtype.name(),
                r.bytes,
                100.0 * r.f16.score(t),
                100.0 * r.int8.score(t)
            );
        }
        let _ = writeln!(
            s,
            "drift: alone at that dtype (the rest f32), the larger of logits max abs and hidden\n\
             relative L2 against the all-f32 replay, as a share of verify's tolerance."
        );
        s
    }
}
