//! Cross-crate tests live in `tests/tests/`; this library holds what they share
//! with the fuzz targets in `fuzz/`: the fuzz harnesses ([`fuzz`]).

pub mod fuzz;
