//! The trainer's checkpoint: a state dict read from `.safetensors` or a PyTorch `.pt`/`.pth`
//! (`checkpoint_file`), renamed onto the contract (`name_map`), held as f64 arrays for folding,
//! and checked against the names and shapes the config implies (weights/README.md, section 2).

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{DType, Tensor};
use policy_core::config::{AUX_OUTPUTS, GOAL_INPUTS, ODOM_INPUTS};

use crate::checkpoint_file::StateDict;
use crate::error::{CheckpointError, ImportError, Mismatch};
use crate::model_config::ModelSpec;
use crate::name_map::{closest, NameMap, Rename};

/// One tensor, row-major, in f64.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

impl Array {
    pub fn new(shape: Vec<usize>, data: Vec<f64>) -> Self {
        Array { shape, data }
    }

    pub fn rows(&self) -> usize {
        self.shape.first().copied().unwrap_or(1)
    }

    pub fn cols(&self) -> usize {
        self.shape.iter().skip(1).product()
    }

    pub fn row(&self, r: usize) -> &[f64] {
        let c = self.cols();
        &self.data[r * c..(r + 1) * c]
    }
}

/// A state dict by contract name.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Checkpoint {
    pub tensors: BTreeMap<String, Array>,
    /// The trainer's name of each tensor a name map renamed (by contract name).
    pub trainer_names: BTreeMap<String, String>,
}

fn to_array(name: &str, t: &Tensor) -> Result<Array, CheckpointError> {
    let shape = t.dims().to_vec();
    let data = t
        .to_dtype(DType::F64)
        .and_then(|t| t.flatten_all())
        .and_then(|t| t.to_vec1::<f64>())
        .map_err(|source| CheckpointError::Unreadable {
            name: name.into(),
            source,
        })?;
    if let Some(index) = data.iter().position(|v| !v.is_finite()) {
        return Err(CheckpointError::NonFinite {
            name: name.into(),
            index,
        });
    }
    Ok(Array { shape, data })
}

impl Checkpoint {
    /// Reads `.safetensors`, or a PyTorch pickle (`.pt`, `.pth`, `.bin`) by extension, under
    /// the names it was saved with (wrapper prefixes removed).
    pub fn load(path: &Path) -> Result<Self, ImportError> {
        Self::load_mapped(path, None)
    }

    /// As `load`, with the trainer's names mapped onto the contract by `names`.
    pub fn load_mapped(path: &Path, names: Option<&NameMap>) -> Result<Self, ImportError> {
        StateDict::read(path)
            .and_then(|sd| Ok(Self::from_state_dict(sd, names)?))
            .map_err(|e| e.in_file(path))
    }

    /// Renames (and drops the ignored), converts to f64, and puts a "no previous action" row
    /// that the trainer keeps first where the contract keeps it: last.
    pub fn from_state_dict(
        sd: StateDict,
        names: Option<&NameMap>,
    ) -> Result<Self, CheckpointError> {
        let mut ckpt = Checkpoint::default();
        let mut from: BTreeMap<String, String> = BTreeMap::new();
        for (trainer, t) in sd.tensors {
            let name = match names.map(|m| m.rename(&trainer)) {
                Some(Rename::Ignored) => continue,
                Some(Rename::To(n)) => n,
                None => trainer.clone(),
            };
            if let Some(first) = from.get(&name) {
                return Err(CheckpointError::Duplicate {
                    name,
                    first: first.clone(),
                    second: trainer,
                });
            }
            let mut a = to_array(&trainer, &t)?;
            if names.is_some_and(|m| m.no_action_row_first(&name)) && a.rows() > 1 {
                let c = a.cols();
                a.data.rotate_left(c);
            }
            if trainer != name {
                ckpt.trainer_names.insert(name.clone(), trainer.clone());
            }
            from.insert(name.clone(), trainer);
            ckpt.tensors.insert(name, a);
        }
        Ok(ckpt)
    }

    pub fn get(&self, name: &str) -> Result<&Array, CheckpointError> {
        self.tensors
            .get(name)
            .ok_or_else(|| CheckpointError::Missing(name.into()))
    }

    /// Checks that the checkpoint holds exactly the tensors the config implies, with their
    /// shapes. Lists every problem, each naming its tensor.
    pub fn check(&self, spec: &ModelSpec) -> Result<(), CheckpointError> {
        let expected = expected_names(spec);
        let mut problems = Vec::new();
        for (name, shape) in &expected {
            match self.tensors.get(name) {
                None => problems.push(Mismatch::Missing {
                    name: name.clone(),
                    expected: shape.clone(),
                }),
                Some(a) if &a.shape != shape => problems.push(Mismatch::Shape {
                    name: name.clone(),
                    got: a.shape.clone(),
                    expected: shape.clone(),
                }),
                Some(_) => {}
            }
        }
        let missing: Vec<(&str, &[usize])> = expected
            .iter()
            .filter(|(n, _)| !self.tensors.contains_key(n))
            .map(|(n, s)| (n.as_str(), s.as_slice()))
            .collect();
        for (name, a) in &self.tensors {
            if !expected.iter().any(|(n, _)| n == name) {
                let trainer_name = self.trainer_names.get(name).cloned();
                let near = closest(
                    trainer_name.as_deref().unwrap_or(name),
                    &a.shape,
                    missing.iter().copied(),
                );
                problems.push(Mismatch::Unexpected {
                    name: name.clone(),
                    shape: a.shape.clone(),
                    trainer_name,
                    closest: near.map(|(n, s)| (n.to_string(), s.to_vec())),
                });
            }
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(CheckpointError::Mismatch(problems))
        }
    }
}

/// The state-dict names and shapes a config implies.
pub fn expected_names(spec: &ModelSpec) -> Vec<(String, Vec<usize>)> {
    let c = &spec.config;
    let (v, h, a) = (c.visual_dim, c.hidden_size, c.num_actions);
    let mut t: Vec<(String, Vec<usize>)> = Vec::new();
    let mut add = |n: &str, s: &[usize]| t.push((n.to_string(), s.to_vec()));
    for (name, shape) in crate::fold::kind_fold(&c.projector).checkpoint_tensors(c) {
        add(&name, &shape);
    }
    add("projector.fc.weight", &[v, c.bottleneck()]);
    add("projector.fc.bias", &[v]);
    add("odom_encoder.0.weight", &[c.odom_dim, ODOM_INPUTS]);
    add("odom_encoder.0.bias", &[c.odom_dim]);
    add("action_embedding.weight", &[a + 1, c.action_embed_dim]);
    add("goal_encoder.0.weight", &[c.goal_dim, GOAL_INPUTS]);
    add("goal_encoder.0.bias", &[c.goal_dim]);
    for l in 0..c.num_layers {
        let input = if l == 0 { c.gru_input() } else { h };
        add(&format!("memory.weight_ih_l{l}"), &[3 * h, input]);
        add(&format!("memory.weight_hh_l{l}"), &[3 * h, h]);
        add(&format!("memory.bias_ih_l{l}"), &[3 * h]);
        add(&format!("memory.bias_hh_l{l}"), &[3 * h]);
    }
    add("policy_head.weight", &[a, h]);
    add("policy_head.bias", &[a]);
    add("aux_head.weight", &[AUX_OUTPUTS, h]);
    add("aux_head.bias", &[AUX_OUTPUTS]);
    if c.has_value_head {
        add("value_head.weight", &[1, h]);
        add("value_head.bias", &[1]);
    }
    t
}
