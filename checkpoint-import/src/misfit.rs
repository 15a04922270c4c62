//! A checkpoint that does not fit its config, in one line first: which projector, hidden size
//! and depth each side has (`config says CAP K=4, H=40, 2 layers; checkpoint has PAP K=4, H=40,
//! 2 layers tensors:`), before the mismatches one per line.

use policy_core::{AttentionScore, Projector};

use crate::error::{CheckpointError, ImportError};
use crate::model_config::ModelSpec;
use crate::trainer_checkpoint::Checkpoint;

/// A checkpoint that does not fit the config gets a first line saying how they differ.
pub fn summarised(e: ImportError, spec: &ModelSpec, ckpt: &Checkpoint) -> ImportError {
    match e {
        ImportError::Checkpoint { path, source }
            if matches!(*source, CheckpointError::Mismatch(_)) =>
        {
            ImportError::CheckpointMismatch {
                path,
                summary: mismatch_summary(spec, ckpt),
                source,
            }
        }
        other => other,
    }
}

/// `config says CAP K=4, H=40, 2 layers; checkpoint has PAP K=4, H=40, 2 layers tensors`.
pub fn mismatch_summary(spec: &ModelSpec, ckpt: &Checkpoint) -> String {
    let c = &spec.config;
    let ours = format!(
        "{}, H={}, {} layer(s)",
        describe_projector(&c.projector),
        c.hidden_size,
        c.num_layers
    );
    let shape = |name: &str| ckpt.tensors.get(name).map(|a| a.shape.clone());
    let first = |name: &str| shape(name).and_then(|s| s.first().copied());
    let has = |name: &str| ckpt.tensors.contains_key(name);
    let theirs_projector = if has("projector.attention.in_proj_weight") {
        format!("CAP K={}", first("projector.queries").unwrap_or(0))
    } else if has("projector.queries") {
        let score = if has("projector.logit_scale") {
            "cosine"
        } else {
            "dot"
        };
        format!(
            "PAP K={} ({score})",
            first("projector.queries").unwrap_or(0)
        )
    } else if let Some(d) = first("projector.reduce.weight") {
        format!("LPR D={d}")
    } else if let Some(n) = first("projector.components") {
        format!("PCA C={n}")
    } else if let Some(qk) = first("projector.query.weight") {
        format!(
            "SAP qk={qk}, v={}",
            first("projector.value.weight").unwrap_or(0)
        )
    } else {
        "no known projector".to_string()
    };
    let layers = (0..)
        .take_while(|k| has(&format!("memory.weight_hh_l{k}")))
        .count();
    let hidden = shape("memory.weight_hh_l0")
        .and_then(|s| s.get(1).copied())
        .map_or("?".to_string(), |h| h.to_string());
    let theirs = format!("{theirs_projector}, H={hidden}, {layers} layer(s)");
    if ours == theirs {
        format!("config says {ours}, as does the checkpoint, but tensors differ:")
    } else {
        format!("config says {ours}; checkpoint has {theirs} tensors:")
    }
}

fn describe_projector(p: &Projector) -> String {
    match *p {
        Projector::CrossAttention { queries, .. } => format!("CAP K={queries}"),
        Projector::PureAttention { queries, score } => {
            let score = match score {
                AttentionScore::Dot => "dot",
                AttentionScore::Cosine => "cosine",
            };
            format!("PAP K={queries} ({score})")
        }
        Projector::LinearPatchwise { dim } => format!("LPR D={dim}"),
        Projector::Pca { components } => format!("PCA C={components}"),
        Projector::SelfAttention { qk_dim, value_dim } => format!("SAP qk={qk_dim}, v={value_dim}"),
        Projector::Lidar { convs } => format!("lidar CNN, {} conv layers", convs.layers().len()),
    }
}
