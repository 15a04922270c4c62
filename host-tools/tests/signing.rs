//! `policy-tools keygen`, `sign`, `check-signature` as a user runs them.
#![cfg(unix)]

mod common;

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Output;

use policy_core::{Config, Projector};
use test_support::{small_agent, Init};

fn tools(args: &[&std::ffi::OsStr]) -> Output {
    common::cli::tools().args(args).output().unwrap()
}

fn tmp(name: &str) -> PathBuf {
    common::tmp("policy-tools-sign", name)
}

fn blob() -> Vec<u8> {
    let config = Config {
        has_value_head: false,
        ..small_agent(Projector::Pca { components: 4 }, 16, 32)
    };
    test_support::random_blob(&config, 11, &Init::FAN_IN)
}

#[test]
fn keygen_sign_check_and_refusals() {
    let name = tmp("robot");
    let (secret, public) = (tmp("robot.key"), tmp("robot.pub"));
    let blob_path = tmp("model.blob");
    std::fs::write(&blob_path, blob()).unwrap();

    let k = tools(&["keygen".as_ref(), name.as_os_str()]);
    assert!(k.status.success(), "{}", String::from_utf8_lossy(&k.stderr));
    assert_eq!(std::fs::read(&secret).unwrap().len(), 32);
    let mode = std::fs::metadata(&secret).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o600);
    let hex = std::fs::read_to_string(&public).unwrap();
    assert_eq!(hex.trim().len(), 64);
    assert!(String::from_utf8_lossy(&k.stdout).contains(hex.trim()));
    // No silent overwrite of a key.
    assert_eq!(
        tools(&["keygen".as_ref(), name.as_os_str()]).status.code(),
        Some(2)
    );

    let sign = |blob: &Path| {
        tools(&[
            "sign".as_ref(),
            blob.as_os_str(),
            "--key".as_ref(),
            secret.as_os_str(),
        ])
    };
    let s = sign(&blob_path);
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    let sig_path = tmp("model.blob.sig");
    let sig = std::fs::read(&sig_path).unwrap();
    assert_eq!(sig.len(), 64);
    let check = |blob: &PathBuf, sig: &PathBuf| {
        tools(&[
            "check-signature".as_ref(),
            blob.as_os_str(),
            "--public-key".as_ref(),
            public.as_os_str(),
            "--sig".as_ref(),
            sig.as_os_str(),
        ])
    };
    let ok = check(&blob_path, &sig_path);
    assert_eq!(ok.status.code(), Some(0), "{ok:?}");

    // One flipped byte, a truncated signature: refused (exit 1), saying why.
    let mut changed = std::fs::read(&blob_path).unwrap();
    changed[100] ^= 4;
    let changed_path = tmp("changed.blob");
    std::fs::write(&changed_path, &changed).unwrap();
    let r = check(&changed_path, &sig_path);
    assert_eq!(r.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&r.stdout).contains("REFUSED"));
    let short = tmp("short.sig");
    std::fs::write(&short, &sig[..63]).unwrap();
    let r = check(&blob_path, &short);
    assert_eq!(r.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&r.stdout).contains("63 bytes"));

    // A secret key others can read is refused; so is signing a blob that does not load.
    std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o644)).unwrap();
    let s = sign(&blob_path);
    assert_eq!(s.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&s.stderr).contains("chmod 600"));
    std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o600)).unwrap();
    let s = sign(&changed_path);
    assert_eq!(
        s.status.code(),
        Some(2),
        "a blob whose CRC fails is not signed"
    );
}
