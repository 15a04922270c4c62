//! # trace-parity
//!
//! Whether a blob computes what the trainer computed: the trainer's trace
//! (`trace.safetensors`, [`trace`]) replayed through policy-core step by step
//! ([`trace_replay`]), its encoder inputs checked ([`input_check`]), every output compared
//! ([`verify`], the report of `policy-tools verify`), and a failure bisected to the first stage
//! that drifts from an f32 reference of the same checkpoint ([`stage_bisect`]). The reference
//! itself is built by whoever holds the checkpoint (`quantize`'s f32 plan): this crate compares
//! models, it never reads a checkpoint.

pub mod error;
pub mod input_check;
pub mod stage_bisect;
pub mod trace;
pub mod trace_replay;
pub mod verify;

pub use error::{AtStep, ParityError, TraceError};
pub use trace::{Trace, TraceDims};
pub use verify::Tolerances;

#[cfg(test)]
mod tests {
    use std::error::Error;
    use std::path::Path;

    use host_files::FileError;

    use super::*;

    #[test]
    fn a_missing_file_is_an_io_error_naming_it() {
        let path = Path::new("/nonexistent/trace.safetensors");
        let dims = TraceDims {
            tokens: 1,
            embed_dim: 1,
            num_actions: 1,
            num_layers: 1,
            hidden_size: 1,
            has_value: false,
        };
        match Trace::load(path, &dims) {
            Err(ParityError::File(FileError::Input {
                what,
                path: p,
                source,
            })) => {
                assert_eq!(what, "trace");
                assert_eq!(p, path);
                assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
            }
            other => panic!("{other:?}"),
        }
        let garbage =
            std::env::temp_dir().join(format!("parity-error-{}-trace", std::process::id()));
        std::fs::write(&garbage, b"not safetensors").unwrap();
        let err = Trace::load(&garbage, &dims).unwrap_err();
        assert!(
            matches!(
                &err,
                ParityError::Trace {
                    source: TraceError::Unreadable(_),
                    ..
                }
            ),
            "{err:?}"
        );
        // The safetensors error is reachable through the chain.
        assert!(err.source().and_then(|s| s.source()).is_some(), "{err:?}");
        std::fs::remove_file(&garbage).ok();
    }
}
