//! cargo-fuzz target `checkpoint`: [`navpolicy_fuzz::targets::checkpoint`], the function the stable loop runs.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| navpolicy_fuzz::targets::checkpoint(data));
