//! # checkpoint-import
//!
//! A trainer's checkpoint onto navpolicy's checkpoint contract (weights/README.md, sections
//! 1-2): the agent's `config.json` ([`model_config`]), the state dict as the trainer saved it
//! ([`checkpoint_file`]), renamed by a name map ([`name_map`]), held as f64 arrays and checked
//! against the names and shapes the config implies ([`trainer_checkpoint`], listed by
//! [`checkpoint_listing`], summarised by [`misfit`]), and folded into the blob's tensors
//! ([`fold`]).

pub mod checkpoint_file;
pub mod checkpoint_listing;
pub mod error;
pub mod fold;
pub mod misfit;
pub mod model_config;
pub mod name_map;
pub mod trainer_checkpoint;

pub use error::{CheckpointError, ImportError, Mismatch, NameMapError, SpecError};
pub use fold::{fold, Folded};
pub use model_config::ModelSpec;
pub use name_map::NameMap;
pub use trainer_checkpoint::{Array, Checkpoint};

/// Why a config, a name map or a checkpoint was refused; each names its file and what in it is
/// at fault.
#[cfg(test)]
mod tests {
    use std::error::Error;
    use std::path::{Path, PathBuf};

    use super::*;

    fn tmp_file(name: &str, bytes: &[u8]) -> PathBuf {
        let p = std::env::temp_dir().join(format!("import-error-{}-{name}", std::process::id()));
        std::fs::write(&p, bytes).unwrap();
        p
    }

    #[test]
    fn a_bad_config_keeps_its_file_and_the_serde_error() {
        let path = tmp_file("config.json", b"{\"projector\": 3}");
        let err = ModelSpec::load(&path).unwrap_err();
        assert!(
            err.to_string()
                .starts_with(&format!("config: {}: ", path.display())),
            "{err}"
        );
        let source = err.source().and_then(|s| s.downcast_ref::<SpecError>());
        assert!(matches!(source, Some(SpecError::Json(_))), "{err:?}");
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn checkpoint_mismatches_are_listed_and_take_the_file_name() {
        let spec = ModelSpec::from_json(
            r#"{"projector": {"kind": "lpr", "dim": 4}, "tokens": 4, "embed_dim": 8,
                "visual_dim": 8, "odom_dim": 4, "action_embed_dim": 4, "goal_dim": 4,
                "hidden_size": 8, "num_layers": 1, "actions": [[0, 0], [0.2, 1]]}"#,
        )
        .unwrap();
        let mut ckpt = Checkpoint::default();
        ckpt.tensors
            .insert("projector.extra".into(), Array::new(vec![1], vec![0.0]));
        let err = ImportError::from(ckpt.check(&spec).unwrap_err()).in_file(Path::new("c.pt"));
        let ImportError::Checkpoint { path, source } = &err else {
            panic!("{err:?}");
        };
        assert_eq!(path.as_deref(), Some(Path::new("c.pt")));
        let CheckpointError::Mismatch(list) = source.as_ref() else {
            panic!("{err:?}");
        };
        assert!(list.contains(&Mismatch::Unexpected {
            name: "projector.extra".into(),
            shape: vec![1],
            trainer_name: None,
            closest: Some(("projector.fc.bias".into(), vec![8])),
        }));
        assert!(list.contains(&Mismatch::Missing {
            name: "projector.reduce.weight".into(),
            expected: vec![4, 8],
        }));
        let text = err.to_string();
        assert!(
            text.starts_with("checkpoint: c.pt: missing tensor `"),
            "{text}"
        );
        assert!(
            text.contains("; unexpected tensor `projector.extra`"),
            "{text}"
        );
    }
}
