//! `inspect` names a model by the SHA-256 of its blob, the id the Hello carries.

use std::process::Command;

use firmware_bridge::ModelId;
use policy_core::{AlignedBuf, Config, Model, Projector};
use test_support::{small_agent, Init};

#[test]
fn inspect_shows_the_sha256_of_the_whole_blob() {
    let config = Config {
        has_value_head: false,
        ..small_agent(Projector::LinearPatchwise { dim: 4 }, 16, 32)
    };
    let bytes = test_support::random_blob(&config, 3, &Init::FAN_IN);
    let blob = AlignedBuf::from_bytes(&bytes);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let report = blob_files::inspect::report(&model);
    let id = ModelId::of(&bytes);
    assert!(
        report.contains(&format!("identity       sha256:{id:x}")),
        "{report}"
    );

    // The same digest as coreutils computes for the file.
    let path = std::env::temp_dir().join(format!("identity-{}.blob", std::process::id()));
    std::fs::write(&path, &bytes).unwrap();
    let out = Command::new("sha256sum").arg(&path).output();
    std::fs::remove_file(&path).unwrap();
    if let Ok(out) = out {
        let text = String::from_utf8_lossy(&out.stdout);
        assert_eq!(text.split_whitespace().next(), Some(&*format!("{id:x}")));
    }
}
