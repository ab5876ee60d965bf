//! `cargo +nightly fuzz run manifest`: see `corrdepth_tests::fuzz::manifest` and `fuzz/README.md`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    corrdepth_tests::fuzz::manifest(data);
});
