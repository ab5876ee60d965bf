//! `cargo +nightly fuzz run cdw`: see `corrdepth_tests::fuzz::cdw` and `fuzz/README.md`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    corrdepth_tests::fuzz::cdw(data);
});
