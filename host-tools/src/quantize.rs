//! `policy-tools quantize`: checkpoint + config -> folded f16 blob, with a rounding summary.

use half::f16;
use policy_core::blob::{expected_tensors, Dtype, TensorData};

use crate::error::ToolError;
use crate::fold::fold;
use crate::model_config::ModelSpec;
use crate::trainer_checkpoint::Checkpoint;

/// Per-tensor rounding statistics.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorReport {
    pub name: String,
    pub dtype: Dtype,
    pub rows: usize,
    pub cols: usize,
    /// Largest |stored - folded f64|.
    pub max_abs_error: f64,
    /// Largest |stored - exact| / |exact| over values above f16's normal range floor.
    pub max_rel_error: f64,
    /// Values beyond f16's range (65504), which would have become Inf.
    pub overflows: usize,
}

pub struct Quantized {
    pub blob: Vec<u8>,
    pub report: Vec<TensorReport>,
}

/// Folds, rounds and serialises. A value that overflows f16 is an error: it would be Inf on
/// the robot.
pub fn quantize(spec: &ModelSpec, ckpt: &Checkpoint) -> Result<Quantized, ToolError> {
    let folded = fold(spec, ckpt)?;
    let specs = expected_tensors(&spec.config);
    let mut tensors = Vec::new();
    let mut report = Vec::new();
    for f in folded {
        let dtype = specs
            .as_slice()
            .iter()
            .find(|s| s.id == f.id)
            .map(|s| s.dtype)
            .ok_or(ToolError::NotInBlobLayout { tensor: f.id })?;
        let mut max_abs: f64 = 0.0;
        let mut max_rel: f64 = 0.0;
        let mut overflows = 0;
        let data = match dtype {
            Dtype::F16 => {
                let values: Vec<f16> = f.values.iter().map(|&x| f16::from_f64(x)).collect();
                for (&x, h) in f.values.iter().zip(&values) {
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
                    rows: f.rows,
                    cols: f.cols,
                    values,
                }
            }
            Dtype::F32 => {
                let values: Vec<f32> = f.values.iter().map(|&x| x as f32).collect();
                for (&x, &v) in f.values.iter().zip(&values) {
                    let err = (v as f64 - x).abs();
                    max_abs = max_abs.max(err);
                    if x != 0.0 {
                        max_rel = max_rel.max(err / x.abs());
                    }
                }
                TensorData::F32 {
                    rows: f.rows,
                    cols: f.cols,
                    values,
                }
            }
        };
        report.push(TensorReport {
            name: crate::inspect::tensor_name(f.id),
            dtype,
            rows: f.rows,
            cols: f.cols,
            max_abs_error: max_abs,
            max_rel_error: max_rel,
            overflows,
        });
        tensors.push((f.id, data));
    }
    if let Some(bad) = report.iter().find(|r| r.overflows > 0) {
        return Err(ToolError::F16Overflow {
            path: None,
            tensor: bad.name.clone(),
            count: bad.overflows,
        });
    }
    let blob = policy_core::blob::write(&spec.config, &tensors)?;
    Ok(Quantized { blob, report })
}
