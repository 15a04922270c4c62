//! # quantize
//!
//! `policy-tools quantize`: checkpoint + config -> folded blob at a precision plan (a dtype per
//! weight matrix), with a rounding summary per tensor; and the plan measured on a trace
//! ([`auto_plan`]). The one crate that knows both the checkpoint (`checkpoint-import`) and the
//! parity check (`trace-parity`): a measured plan is a plan that passes verify.

pub mod auto_plan;
mod error;

use half::f16;
use policy_core::blob::{expected_tensors, Dtype, TensorData, TensorId, TensorSpec};
use policy_core::{Config, Projector};

use blob_files::tensor_name;
use checkpoint_import::{fold, Checkpoint, Folded, ModelSpec};

pub use error::QuantizeError;

/// Per-tensor rounding statistics.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorReport {
    pub name: String,
    pub dtype: Dtype,
    pub rows: usize,
    pub cols: usize,
    /// Bytes in the blob (int8: values, padding and row scales).
    pub bytes: usize,
    /// Largest |stored - folded f64|.
    pub max_abs_error: f64,
    /// f16 / f32: largest |stored - exact| / |exact| over values above f16's normal range
    /// floor (f32: over non-zero values). int8: largest |stored - exact| / max |row|, the
    /// error relative to the row's range (half a step is 1/254).
    pub max_rel_error: f64,
    /// Values beyond f16's range (65504), which would have become Inf.
    pub overflows: usize,
}

pub struct Quantized {
    pub blob: Vec<u8>,
    pub report: Vec<TensorReport>,
}

/// What `--precision` asks for; without it, `quantize` writes [`Plan::safe`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Precision {
    /// Every weight matrix f16 (the version-1 layout), SAP's query and key weights too.
    F16,
    /// The default int8 plan ([`Plan::default_int8`]): int8 weights x f32 activations.
    Int8,
    /// The default int8 plan with integer activations ([`Plan::default_int8q`]): the same
    /// int8 bytes, each product an exact integer sum, bit-identical on every target.
    Int8q,
    /// Chosen per tensor by measured sensitivity on a trace (`--trace`; `crate::auto_plan`),
    /// or without a trace the safe plan ([`Plan::safe`]).
    Auto,
}

/// A dtype for every tensor the config implies.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    pub dtypes: Vec<(TensorId, Dtype)>,
}

impl Plan {
    /// Every tensor at its default dtype: weight matrices f16, the rest f32.
    pub fn f16(c: &Config) -> Plan {
        Plan {
            dtypes: expected_tensors(c)
                .as_slice()
                .iter()
                .map(|s| (s.id, s.dtype))
                .collect(),
        }
    }

    /// The documented default int8 plan (weights/README.md): int8 for the large matrices
    /// that only feed linear maps (both GRU matrices of every layer, the projector's output
    /// matrix, CAP's and SAP's value weights); f32 for SAP's query and key weights, whose
    /// products are attention scores that feed an exp (f16 rounding of them is already too
    /// much on heavy-tailed features); f16 for the rest, which is small (encoders, action
    /// embedding, heads, LPR/PCA reductions). The folded CAP/PAP score vectors stay f32 in
    /// every plan.
    pub fn default_int8(c: &Config) -> Plan {
        let mut plan = Plan::f16(c);
        for (id, dtype) in &mut plan.dtypes {
            let big = id.gru_layer().is_some_and(|_| id.0 % 4 < 2)
                || *id == TensorId::OUT_WEIGHT
                || *id == TensorId::VALUE_WEIGHT
                || *id == TensorId::SAP_VALUE_WEIGHT;
            let scores = matches!(c.projector, Projector::SelfAttention { .. })
                && (*id == TensorId::SAP_QUERY_WEIGHT || *id == TensorId::SAP_KEY_WEIGHT);
            if big {
                *dtype = Dtype::I8;
            } else if scores {
                *dtype = Dtype::F32;
            }
        }
        plan
    }

    /// [`Plan::default_int8`] with its int8 tensors int8q: the same bytes, integer
    /// activations (15 bits, one scale per vector), so host and target products are the
    /// same integer sums.
    pub fn default_int8q(c: &Config) -> Plan {
        let mut plan = Plan::default_int8(c);
        for (_, dtype) in &mut plan.dtypes {
            if *dtype == Dtype::I8 {
                *dtype = Dtype::I8Q;
            }
        }
        plan
    }

    /// Every weight matrix f32 (the widest plan, the reference `auto` and the stage bisection
    /// measure against); biases and the rest f32 as always.
    pub fn f32(c: &Config) -> Plan {
        let mut plan = Plan::f16(c);
        for (_, dtype) in &mut plan.dtypes {
            *dtype = Dtype::F32;
        }
        plan
    }

    /// The safe plan, what `quantize` writes by default (and `--precision auto` without a
    /// trace): f16 everywhere, except SAP's query and key weights in f32 (their products are
    /// attention scores that feed an exp; f16 rounding of them already moves heavy-tailed
    /// scores by ~1, and SAP agents on ViT-like features fail verify in f16). For every other
    /// projector it is [`Plan::f16`], byte for byte. No tensor goes to int8 without a trace
    /// to measure it on: on the committed fixtures no int8 tensor is safe on every one of
    /// them (weights/README.md, "Precision plans").
    pub fn safe(c: &Config) -> Plan {
        let mut plan = Plan::f16(c);
        if matches!(c.projector, Projector::SelfAttention { .. }) {
            plan.set(TensorId::SAP_QUERY_WEIGHT, Dtype::F32);
            plan.set(TensorId::SAP_KEY_WEIGHT, Dtype::F32);
        }
        plan
    }

    pub fn for_precision(c: &Config, p: Precision) -> Plan {
        match p {
            Precision::F16 => Plan::f16(c),
            Precision::Int8 => Plan::default_int8(c),
            Precision::Int8q => Plan::default_int8q(c),
            Precision::Auto => Plan::safe(c),
        }
    }

    /// Sets `id`'s dtype (a tensor the plan does not hold is left out).
    pub fn set(&mut self, id: TensorId, dtype: Dtype) {
        if let Some((_, d)) = self.dtypes.iter_mut().find(|(t, _)| *t == id) {
            *d = dtype;
        }
    }

    /// The same plan with `id` at `dtype`.
    pub fn with(&self, id: TensorId, dtype: Dtype) -> Plan {
        let mut p = self.clone();
        p.set(id, dtype);
        p
    }

    pub fn dtype(&self, id: TensorId) -> Option<Dtype> {
        self.dtypes.iter().find(|(t, _)| *t == id).map(|(_, d)| *d)
    }

    /// The tensors this plan stores narrower than [`Plan::safe`] does: what the plan risks
    /// without a trace to show it passes (empty for `f16` on every projector but SAP).
    pub fn narrower_than_safe(&self, c: &Config) -> Vec<TensorId> {
        let safe = Plan::safe(c);
        let width = |d: Dtype| match d {
            Dtype::I8 | Dtype::I8Q => 1,
            Dtype::F16 => 2,
            Dtype::F32 => 4,
        };
        self.dtypes
            .iter()
            .filter(|(id, d)| safe.dtype(*id).is_some_and(|s| width(*d) < width(s)))
            .map(|(id, _)| *id)
            .collect()
    }
}

/// Folds, rounds and serialises at the default plan, [`Plan::safe`].
pub fn quantize(spec: &ModelSpec, ckpt: &Checkpoint) -> Result<Quantized, QuantizeError> {
    quantize_with(spec, ckpt, &Plan::safe(&spec.config))
}

/// Folds, rounds to `plan` and serialises. Refused, with every offending tensor named: a
/// dtype the tensor cannot take (a bias as int8, say), a tensor the plan leaves out, and a
/// value that overflows its dtype (beyond f16's 65504; int8 rows are scaled to fit, so only a
/// non-finite folded value overflows them).
pub fn quantize_with(
    spec: &ModelSpec,
    ckpt: &Checkpoint,
    plan: &Plan,
) -> Result<Quantized, QuantizeError> {
    quantize_folded(spec, &fold(spec, ckpt)?, plan)
}

/// [`quantize_with`] from tensors already folded (a plan search rounds the same fold many
/// times).
pub fn quantize_folded(
    spec: &ModelSpec,
    folded: &[Folded],
    plan: &Plan,
) -> Result<Quantized, QuantizeError> {
    let specs = expected_tensors(&spec.config);
    let mut refused = Vec::new();
    for s in specs.as_slice() {
        match plan.dtype(s.id) {
            Some(d) if s.accepts(d, policy_core::blob::FORMAT_VERSION) => {}
            Some(d) => refused.push(format!("{} cannot be {d}", tensor_name(s.id))),
            None => refused.push(format!("{} has no dtype in the plan", tensor_name(s.id))),
        }
    }
    if !refused.is_empty() {
        return Err(QuantizeError::PlanRefused { tensors: refused });
    }
    let mut tensors = Vec::new();
    let mut report = Vec::new();
    for f in folded {
        let default = specs
            .as_slice()
            .iter()
            .find(|s| s.id == f.id)
            .ok_or(QuantizeError::NotInBlobLayout { tensor: f.id })?;
        let dtype = plan.dtype(f.id).unwrap_or(default.dtype);
        let (data, r) = round(&f.values, default.with_dtype(dtype));
        report.push(r);
        tensors.push((f.id, data));
    }
    let overflowing: Vec<&TensorReport> = report.iter().filter(|r| r.overflows > 0).collect();
    if let [only @ TensorReport {
        dtype: Dtype::F16, ..
    }] = overflowing[..]
    {
        // One f16 tensor: the error callers (and scripts) already know.
        return Err(QuantizeError::F16Overflow {
            path: None,
            tensor: only.name.clone(),
            count: only.overflows,
        });
    }
    if !overflowing.is_empty() {
        return Err(QuantizeError::PlanRefused {
            tensors: overflowing
                .iter()
                .map(|r| format!("{}: {} values overflow {}", r.name, r.overflows, r.dtype))
                .collect(),
        });
    }
    let blob = policy_core::blob::write(&spec.config, &tensors)?;
    Ok(Quantized { blob, report })
}

/// One tensor rounded to `spec.dtype`, and its rounding statistics.
fn round(values: &[f64], spec: TensorSpec) -> (TensorData, TensorReport) {
    let (rows, cols) = (spec.rows, spec.cols);
    let mut max_abs: f64 = 0.0;
    let mut max_rel: f64 = 0.0;
    let mut overflows = 0;
    let data = match spec.dtype {
        Dtype::F16 => {
            let values_h: Vec<f16> = values.iter().map(|&x| f16::from_f64(x)).collect();
            for (&x, h) in values.iter().zip(&values_h) {
                if !h.is_finite() {
                    overflows += 1;
                    continue;
                }
                let err = (h.to_f64() - x).abs();
                max_abs = max_abs.max(err);
                if x.abs() >= f16::MIN_POSITIVE.to_f64() {
                    max_rel = max_rel.max(err / x.abs());
                }
            }
            TensorData::F16 {
                rows,
                cols,
                values: values_h,
            }
        }
        Dtype::F32 => {
            let values_s: Vec<f32> = values.iter().map(|&x| x as f32).collect();
            for (&x, &v) in values.iter().zip(&values_s) {
                if !v.is_finite() {
                    overflows += 1;
                    continue;
                }
                let err = (v as f64 - x).abs();
                max_abs = max_abs.max(err);
                if x != 0.0 {
                    max_rel = max_rel.max(err / x.abs());
                }
            }
            TensorData::F32 {
                rows,
                cols,
                values: values_s,
            }
        }
        Dtype::I8 | Dtype::I8Q => {
            let (mut q, mut scales) = (Vec::with_capacity(values.len()), Vec::new());
            for row in values.chunks(cols.max(1)).take(rows) {
                let top = row.iter().fold(0f64, |m, x| m.max(x.abs()));
                if !top.is_finite() {
                    overflows += row.iter().filter(|x| !x.is_finite()).count();
                }
                // Symmetric: +-127 is the row's largest magnitude; the scale is stored as
                // f32 and the values rounded against that stored scale.
                let scale = (top / 127.0) as f32;
                let inv = if scale > 0.0 { 1.0 / scale as f64 } else { 0.0 };
                for &x in row {
                    let v = (x * inv).round().clamp(-127.0, 127.0) as i8;
                    let err = (scale as f64 * v as f64 - x).abs();
                    if err.is_finite() {
                        max_abs = max_abs.max(err);
                        if top > 0.0 {
                            max_rel = max_rel.max(err / top);
                        }
                    }
                    q.push(v);
                }
                scales.push(if scale.is_finite() { scale } else { 0.0 });
            }
            if spec.dtype == Dtype::I8Q {
                TensorData::I8Q {
                    rows,
                    cols,
                    values: q,
                    scales,
                }
            } else {
                TensorData::I8 {
                    rows,
                    cols,
                    values: q,
                    scales,
                }
            }
        }
    };
    let report = TensorReport {
        name: tensor_name(spec.id),
        dtype: spec.dtype,
        rows,
        cols,
        bytes: spec.bytes(),
        max_abs_error: max_abs,
        max_rel_error: max_rel,
        overflows,
    };
    (data, report)
}
