//! `policy-tools checkpoint`: what a trainer's checkpoint holds and how each tensor maps onto
//! the contract: its name as saved, shape, dtype, the contract name a name map gives it, and,
//! against a config, whether it fits (and the closest contract name where it does not).

use std::fmt::Write as _;

use crate::checkpoint_file::{dtype_name, StateDict};
use crate::error::{CheckpointError, Mismatch};
use crate::model_config::ModelSpec;
use crate::name_map::{NameMap, Rename};
use crate::trainer_checkpoint::Checkpoint;

/// The contract's modules (weights/README.md, section 2); a name outside them cannot fit any
/// config.
const CONTRACT_MODULES: [&str; 8] = [
    "projector.",
    "odom_encoder.0.",
    "action_embedding.",
    "goal_encoder.0.",
    "memory.",
    "policy_head.",
    "aux_head.",
    "value_head.",
];

/// One tensor of the file.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// As saved (wrapper prefixes removed).
    pub trainer: String,
    pub shape: Vec<usize>,
    pub dtype: &'static str,
    /// `None`: left out by the map's `ignore`.
    pub contract: Option<String>,
    /// `ok`, or what is wrong; empty without a config.
    pub status: String,
}

/// A checkpoint's tensors against the contract.
#[derive(Clone, Debug, PartialEq)]
pub struct Listing {
    pub source: String,
    pub rows: Vec<Row>,
    /// Contract tensors the config implies that no tensor of the file became.
    pub missing: Vec<(String, Vec<usize>)>,
    /// Against a config: whether the checkpoint fits it.
    pub fits: Option<bool>,
}

pub fn list(
    sd: StateDict,
    names: Option<&NameMap>,
    spec: Option<&ModelSpec>,
) -> Result<Listing, CheckpointError> {
    let source = sd.describe();
    let mut rows: Vec<Row> = sd
        .tensors
        .iter()
        .map(|(trainer, t)| {
            let contract = match names.map(|m| m.rename(trainer)) {
                Some(Rename::Ignored) => None,
                Some(Rename::To(n)) => Some(n),
                None => Some(trainer.clone()),
            };
            let status = match &contract {
                None => "ignored".to_string(),
                Some(n) if !CONTRACT_MODULES.iter().any(|m| n.starts_with(m)) => {
                    "not a contract name".to_string()
                }
                Some(_) => String::new(),
            };
            Row {
                trainer: trainer.clone(),
                shape: t.dims().to_vec(),
                dtype: dtype_name(t.dtype()),
                contract,
                status,
            }
        })
        .collect();
    let Some(spec) = spec else {
        return Ok(Listing {
            source,
            rows,
            missing: Vec::new(),
            fits: None,
        });
    };
    let ckpt = Checkpoint::from_state_dict(sd, names)?;
    let problems = match ckpt.check(spec) {
        Ok(()) => Vec::new(),
        Err(CheckpointError::Mismatch(list)) => list,
        Err(other) => return Err(other),
    };
    let mut missing = Vec::new();
    for row in rows.iter_mut().filter(|r| r.contract.is_some()) {
        row.status = "ok".into();
    }
    for p in &problems {
        match p {
            Mismatch::Missing { name, expected } => missing.push((name.clone(), expected.clone())),
            Mismatch::Shape { name, expected, .. } => {
                set_status(&mut rows, name, format!("config implies {expected:?}"));
            }
            Mismatch::Unexpected { name, closest, .. } => {
                let status = match closest {
                    Some((n, s)) => format!("unexpected; closest `{n}` {s:?}"),
                    None => "unexpected; not used by this config".into(),
                };
                set_status(&mut rows, name, status);
            }
        }
    }
    Ok(Listing {
        source,
        rows,
        missing,
        fits: Some(problems.is_empty()),
    })
}

fn set_status(rows: &mut [Row], contract: &str, status: String) {
    for r in rows
        .iter_mut()
        .filter(|r| r.contract.as_deref() == Some(contract))
    {
        r.status = status.clone();
    }
}

impl Listing {
    /// The table `policy-tools checkpoint` prints.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let w = self
            .rows
            .iter()
            .map(|r| r.trainer.len())
            .max()
            .unwrap_or(0)
            .max(12);
        let wc = self
            .rows
            .iter()
            .filter_map(|r| r.contract.as_ref().map(String::len))
            .max()
            .unwrap_or(0)
            .max(13);
        let _ = writeln!(s, "{}", self.source);
        let _ = writeln!(
            s,
            "{:<w$}  {:<14}  {:<8}  {:<wc$}  status",
            "trainer name", "shape", "dtype", "contract name"
        );
        for r in &self.rows {
            let contract = match (&r.contract, &r.status) {
                (None, _) => "-".to_string(),
                (Some(c), _) if *c == r.trainer => "(same)".to_string(),
                (Some(c), _) => c.clone(),
            };
            let _ = writeln!(
                s,
                "{:<w$}  {:<14}  {:<8}  {:<wc$}  {}",
                r.trainer,
                format!("{:?}", r.shape),
                r.dtype,
                contract,
                r.status
            );
        }
        for (name, shape) in &self.missing {
            let _ = writeln!(
                s,
                "missing: `{name}` {shape:?}: no tensor of the file maps onto it"
            );
        }
        let _ = write!(s, "{} tensors", self.rows.len());
        let _ = match self.fits {
            Some(true) => writeln!(s, "; they fit the config"),
            Some(false) => writeln!(s, "; they do NOT fit the config"),
            None => writeln!(s, " (give --config to check them against a config)"),
        };
        s
    }
}
