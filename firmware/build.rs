//! Picks the board's memory.x and brings in the model blob to embed.
//!
//! The blob is `NAVPOLICY_FIRMWARE_BLOB` if set, else `../target/demo/demo.blob` (what
//! `scripts/demo.sh` and `scripts/test.sh` write with `policy-tools quantize`); generated
//! blobs are never committed.
//!
//! With the `signed-blobs` feature it also compiles in the public key that blob signatures
//! must verify against, `NAVPOLICY_FIRMWARE_PUBLIC_KEY` (a `NAME.pub` from `policy-tools
//! keygen NAME`: 64 hex digits), and the embedded blob's detached signature,
//! `NAVPOLICY_FIRMWARE_SIGNATURE` (default: the blob's path with `.sig` appended, where
//! `policy-tools sign` writes it). Either missing is a build error that says what to set.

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
    if env::var_os("CARGO_FEATURE_SIGNED_BLOBS").is_some() {
        embed_public_key(&out.join("public_key.bin"));
        embed_signature(&blob, &out.join("model.sig"));
    }
}

fn embed_public_key(dst: &Path) {
    println!("cargo:rerun-if-env-changed=NAVPOLICY_FIRMWARE_PUBLIC_KEY");
    let Some(path) = env::var_os("NAVPOLICY_FIRMWARE_PUBLIC_KEY").map(PathBuf::from) else {
        panic!(
            "the signed-blobs feature compiles a public key into the firmware: set \
             NAVPOLICY_FIRMWARE_PUBLIC_KEY to the NAME.pub that `policy-tools keygen NAME` wrote"
        );
    };
    println!("cargo:rerun-if-changed={}", path.display());
    let text = fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "NAVPOLICY_FIRMWARE_PUBLIC_KEY={}: {e} (a NAME.pub from `policy-tools keygen NAME`)",
            path.display()
        )
    });
    let key = parse_hex(text.trim()).unwrap_or_else(|| {
        panic!(
            "NAVPOLICY_FIRMWARE_PUBLIC_KEY={}: a public key file is 64 hex digits (an Ed25519 \
             key, as `policy-tools keygen` writes it)",
            path.display()
        )
    });
    fs::write(dst, key).unwrap();
}

/// Copied whatever its length: a wrong one is the firmware's to refuse at boot.
fn embed_signature(blob: &Path, dst: &Path) {
    println!("cargo:rerun-if-env-changed=NAVPOLICY_FIRMWARE_SIGNATURE");
    let path = env::var_os("NAVPOLICY_FIRMWARE_SIGNATURE")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            let mut s = blob.as_os_str().to_owned();
            s.push(".sig");
            PathBuf::from(s)
        });
    println!("cargo:rerun-if-changed={}", path.display());
    if let Err(e) = fs::copy(&path, dst) {
        panic!(
            "no blob signature at {} ({e}): sign the blob with `policy-tools sign {} --key \
             NAME.key`, or set NAVPOLICY_FIRMWARE_SIGNATURE to its .sig file",
            path.display(),
            blob.display()
        );
    }
}

fn parse_hex(s: &str) -> Option<[u8; 32]> {
    if s.len() != 64 || !s.is_ascii() {
        return None;
    }
    let mut key = [0u8; 32];
    for (i, b) in key.iter_mut().enumerate() {
        *b = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(key)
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
