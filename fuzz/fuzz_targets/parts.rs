//! cargo-fuzz target `parts`: [`navpolicy_fuzz::targets::parts`], the function the stable loop runs.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| navpolicy_fuzz::targets::parts(data));
