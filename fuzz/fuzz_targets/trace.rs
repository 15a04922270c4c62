//! cargo-fuzz target `trace`: [`navpolicy_fuzz::targets::trace`], the function the stable loop runs.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| navpolicy_fuzz::targets::trace(data));
