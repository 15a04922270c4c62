//! cargo-fuzz target `link`: [`navpolicy_fuzz::targets::link`], the function the stable loop runs.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| navpolicy_fuzz::targets::link(data));
