//! Picks the board's memory.x and brings in the model blob to embed.
//!
//! The blob is `NAVPOLICY_FIRMWARE_BLOB` if set, else `../target/demo/demo.blob` (what
//! `scripts/demo.sh` and `scripts/test.sh` write with `policy-tools quantize`); generated
//! blobs are never committed.

use std::path::{Path, PathBuf};
use std::{env, fs};

fn main() {
    let boards: Vec<&str> = ["mps2-an500", "mps3-an547"]
        .into_iter()
        .filter(|b| {
            env::var_os(format!(
                "CARGO_FEATURE_{}",
                b.replace('-', "_").to_uppercase()
            ))
            .is_some()
        })
        .collect();
    let board = match boards.as_slice() {
        [b] => *b,
        _ => panic!(
            "enable exactly one board feature: --features mps2-an500 or --features mps3-an547"
        ),
    };
    let manifest = PathBuf::from(env::var("CARGO_MANIFEST_DIR").unwrap());
    let out = PathBuf::from(env::var("OUT_DIR").unwrap());
    let memory = manifest.join("boards").join(board).join("memory.x");
    fs::copy(&memory, out.join("memory.x")).unwrap();
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed={}", memory.display());

    println!("cargo:rerun-if-env-changed=NAVPOLICY_FIRMWARE_BLOB");
    let blob = env::var_os("NAVPOLICY_FIRMWARE_BLOB")
        .map(PathBuf::from)
        .unwrap_or_else(|| manifest.join("../target/demo/demo.blob"));
    copy_blob(&blob, &out.join("model.blob"));
}

fn copy_blob(src: &Path, dst: &Path) {
    println!("cargo:rerun-if-changed={}", src.display());
    if let Err(e) = fs::copy(src, dst) {
        panic!(
            "no model blob at {} ({e}): run `cargo run -p host-tools --release -- quantize \
             weights/fixtures/demo/checkpoint.safetensors --config weights/fixtures/demo/config.json \
             -o target/demo/demo.blob` first, or set NAVPOLICY_FIRMWARE_BLOB",
            src.display()
        );
    }
}
