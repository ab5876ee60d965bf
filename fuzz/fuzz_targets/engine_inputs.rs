//! `cargo +nightly fuzz run engine_inputs`: see `corrdepth_tests::fuzz::engine_inputs` and `fuzz/README.md`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    corrdepth_tests::fuzz::engine_inputs(data);
});
