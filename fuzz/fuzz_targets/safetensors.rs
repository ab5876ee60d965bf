//! `cargo +nightly fuzz run safetensors`: see `corrdepth_tests::fuzz::safetensors` and `fuzz/README.md`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    corrdepth_tests::fuzz::safetensors(data);
});
