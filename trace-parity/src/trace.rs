//! `trace.safetensors`: a trainer run, step by step (weights/README.md, section 4).

use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use crate::error::{ParityError, TraceError};

/// A trace, checked against the model's dimensions.
#[derive(Clone, Debug)]
pub struct Trace {
    pub steps: usize,
    /// Raw little-endian f16 bytes, T x P x E.
    pub features: Vec<u8>,
    pub odometry: Vec<[f32; 5]>,
    pub episode_start: Vec<bool>,
    pub goal: Vec<[f32; 2]>,
    pub prev_action: Vec<usize>,
    pub reset: Vec<bool>,
    pub logits: Vec<f32>,
    pub aux_goal: Vec<[f32; 2]>,
    pub value: Option<Vec<f32>>,
    /// T x L x H.
    pub hidden: Vec<f32>,
    /// What the trainer's encoders received, when the trace records it.
    pub odom_input: Option<Vec<[f32; 5]>>,
    pub goal_input: Option<Vec<[f32; 3]>>,
}

/// Dimensions a trace must have.
pub struct TraceDims {
    pub tokens: usize,
    pub embed_dim: usize,
    pub num_actions: usize,
    pub num_layers: usize,
    pub hidden_size: usize,
    pub has_value: bool,
}

impl TraceDims {
    /// The dimensions a trace of `config`'s model has.
    pub fn of(c: &policy_core::Config) -> Self {
        TraceDims {
            tokens: c.tokens,
            embed_dim: c.embed_dim,
            num_actions: c.num_actions,
            num_layers: c.num_layers,
            hidden_size: c.hidden_size,
            has_value: c.has_value_head,
        }
    }
}

fn view<'a>(
    st: &'a SafeTensors<'a>,
    name: &'static str,
    dtype: Dtype,
    shape: &[usize],
) -> Result<&'a [u8], TraceError> {
    let t = st.tensor(name).map_err(|_| TraceError::Missing(name))?;
    if t.dtype() != dtype {
        return Err(TraceError::WrongDtype {
            name,
            got: t.dtype(),
            expected: dtype,
        });
    }
    if t.shape() != shape {
        return Err(TraceError::WrongShape {
            name,
            got: t.shape().to_vec(),
            expected: shape.to_vec(),
        });
    }
    Ok(t.data())
}

fn f32s(name: &'static str, b: &[u8]) -> Result<Vec<f32>, TraceError> {
    let v: Vec<f32> = b
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(TraceError::NonFinite { name, index: i });
    }
    Ok(v)
}

fn pairs<const N: usize>(v: &[f32]) -> Vec<[f32; N]> {
    v.chunks_exact(N)
        .map(|c| std::array::from_fn(|i| c[i]))
        .collect()
}

impl Trace {
    pub fn load(path: &Path, d: &TraceDims) -> Result<Self, ParityError> {
        let bytes = host_files::read_input("trace", path)?;
        Self::parse(&bytes, d).map_err(|source| ParityError::Trace {
            path: path.to_path_buf(),
            source,
        })
    }

    pub fn parse(bytes: &[u8], d: &TraceDims) -> Result<Self, TraceError> {
        let st = SafeTensors::deserialize(bytes).map_err(TraceError::Unreadable)?;
        let logits = st
            .tensor("logits")
            .map_err(|_| TraceError::Missing("logits"))?;
        let t = *logits.shape().first().ok_or(TraceError::NoSteps)?;
        let features = view(&st, "features", Dtype::F16, &[t, d.tokens, d.embed_dim])?;
        if let Some(i) = features.chunks_exact(2).position(|h| h[1] & 0x7C == 0x7C) {
            let per_step = d.tokens * d.embed_dim;
            return Err(TraceError::NonFiniteFeature {
                step: i / per_step,
                token: (i % per_step) / d.embed_dim,
            });
        }
        let odometry = pairs::<5>(&f32s(
            "odometry",
            view(&st, "odometry", Dtype::F32, &[t, 5])?,
        )?);
        let episode_start: Vec<bool> = view(&st, "episode_start", Dtype::U8, &[t])?
            .iter()
            .map(|&b| b != 0)
            .collect();
        let goal = pairs::<2>(&f32s("goal", view(&st, "goal", Dtype::F32, &[t, 2])?)?);
        let prev = view(&st, "prev_action", Dtype::I64, &[t])?;
        let mut prev_action = Vec::with_capacity(t);
        for (i, c) in prev.chunks_exact(8).enumerate() {
            let a = i64::from_le_bytes(c.try_into().unwrap_or([0; 8]));
            if a < 0 || a as usize > d.num_actions {
                return Err(TraceError::ActionOutOfRange {
                    step: i,
                    value: a,
                    max: d.num_actions,
                });
            }
            prev_action.push(a as usize);
        }
        let reset: Vec<bool> = view(&st, "reset", Dtype::U8, &[t])?
            .iter()
            .map(|&b| b != 0)
            .collect();
        let logits = f32s(
            "logits",
            view(&st, "logits", Dtype::F32, &[t, d.num_actions])?,
        )?;
        let aux_goal = pairs::<2>(&f32s(
            "aux_goal",
            view(&st, "aux_goal", Dtype::F32, &[t, 2])?,
        )?);
        let value = if d.has_value {
            Some(f32s("value", view(&st, "value", Dtype::F32, &[t, 1])?)?)
        } else {
            None
        };
        let hidden = f32s(
            "hidden",
            view(&st, "hidden", Dtype::F32, &[t, d.num_layers, d.hidden_size])?,
        )?;
        // Optional: older traces do not record them.
        let recorded = |name: &'static str, cols: usize| -> Result<Option<Vec<f32>>, TraceError> {
            match st.tensor(name) {
                Ok(_) => Ok(Some(f32s(name, view(&st, name, Dtype::F32, &[t, cols])?)?)),
                Err(_) => Ok(None),
            }
        };
        let odom_input = recorded("odom_input", 5)?.map(|v| pairs::<5>(&v));
        let goal_input = recorded("goal_input", 3)?.map(|v| pairs::<3>(&v));
        if t > 0 && !episode_start[0] {
            return Err(TraceError::FirstStepNotStart);
        }
        Ok(Trace {
            steps: t,
            features: features.to_vec(),
            odometry,
            episode_start,
            goal,
            prev_action,
            reset,
            logits,
            aux_goal,
            value,
            hidden,
            odom_input,
            goal_input,
        })
    }
}
