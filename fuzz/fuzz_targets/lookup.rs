//! `cargo +nightly fuzz run lookup`: see `corrdepth_tests::fuzz::lookup` and `fuzz/README.md`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    corrdepth_tests::fuzz::lookup(data);
});
