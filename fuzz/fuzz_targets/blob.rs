//! cargo-fuzz target `blob`: [`navpolicy_fuzz::targets::blob`], the function the stable loop runs.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| navpolicy_fuzz::targets::blob(data));
