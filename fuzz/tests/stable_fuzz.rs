//! The stable-toolchain fallback CI runs: at least 10^4 inputs per target, no panic.

use navpolicy_fuzz::mutate::{run, seeds_for, Budget};
use navpolicy_fuzz::TARGETS;

const INPUTS: u64 = 10_000;

fn fuzz(name: &str) {
    let (_, target) = TARGETS.iter().find(|(n, _)| *n == name).unwrap();
    let seeds = seeds_for(name);
    assert!(!seeds.is_empty(), "{name}: no seeds");
    let r = run(*target, &seeds, Budget::Inputs(INPUTS), 0x5EED);
    assert_eq!(r.inputs, INPUTS);
    assert_eq!(
        r.panics, 0,
        "{name}: {} of {} inputs panicked; first: {:?}",
        r.panics, r.inputs, r.first_panic
    );
    eprintln!("{name}: {} inputs, {:.0}/s", r.inputs, r.per_second());
}

#[test]
fn blob_loading_and_steps() {
    fuzz("blob");
}

#[test]
fn link_decoder_and_controller() {
    fuzz("link");
}

#[test]
fn bottleneck_parts_assembler() {
    fuzz("parts");
}

#[test]
fn checkpoint_parsing() {
    fuzz("checkpoint");
}

#[test]
fn trace_parsing() {
    fuzz("trace");
}

/// The seeds are what they say: fixture blobs load, the genuine session steps.
#[test]
fn seeds_are_real() {
    let blobs = navpolicy_fuzz::seeds::blobs();
    assert!(blobs.len() >= 10, "{} fixture blobs", blobs.len());
    for b in &blobs {
        let a = policy_core::AlignedBuf::from_bytes(b);
        assert!(policy_core::Model::from_bytes(a.as_bytes()).is_ok());
    }
    assert!(navpolicy_fuzz::seeds::checkpoints().len() >= 20);
    assert!(navpolicy_fuzz::seeds::traces().len() >= 10);
}

/// A long run of one target: `FUZZ_TARGET=link FUZZ_SECONDS=600 cargo test -p navpolicy-fuzz
/// --test stable_fuzz long_run -- --ignored --nocapture` (the test profile is optimised, so
/// this needs no separate release build).
#[test]
#[ignore]
fn long_run() {
    let name = std::env::var("FUZZ_TARGET").unwrap_or_else(|_| "link".into());
    let secs: f64 = std::env::var("FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let seed: u64 = std::env::var("FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let (_, target) = TARGETS.iter().find(|(n, _)| *n == name).unwrap();
    let r = run(
        *target,
        &seeds_for(&name),
        Budget::Time(std::time::Duration::from_secs_f64(secs)),
        seed,
    );
    println!("{}", r.json_line(&name));
    if let Some(input) = &r.first_panic {
        // The input itself, to reproduce the panic with.
        let path = std::env::temp_dir().join(format!("navpolicy-fuzz-{name}-seed{seed}.bin"));
        let _ = std::fs::write(&path, input);
        panic!(
            "{} panics; the first input is in {}",
            r.panics,
            path.display()
        );
    }
}
