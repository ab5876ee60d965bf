//! The project's shipped weights, built into the extension so that an installed
//! package needs no checkout: the core files of `tiny` and `small` at q8 and
//! f16 (`fixtures/weights/SPEC-PRECISION.cdw`) and their float weights, from
//! which the f32 core file is exported when asked for.

use anyhow::{bail, Result};
use corrdepth_core::Precision;
use corrdepth_host::export::export_float;
use corrdepth_host::weights::Weights;

/// The core weights file of shipped spec `spec` (`tiny` or `small`) at `precision`.
pub fn core_file(spec: &str, precision: Precision) -> Result<Vec<u8>> {
    let file: &[u8] = match (spec, precision) {
        ("tiny", Precision::Q8) => include_bytes!("../../fixtures/weights/tiny-q8.cdw"),
        ("tiny", Precision::F16) => include_bytes!("../../fixtures/weights/tiny-f16.cdw"),
        ("small", Precision::Q8) => include_bytes!("../../fixtures/weights/small-q8.cdw"),
        ("small", Precision::F16) => include_bytes!("../../fixtures/weights/small-f16.cdw"),
        (_, Precision::F32) => return export_float(&float_weights(spec)?, Precision::F32),
        (other, _) => bail!("no shipped weights for spec `{other}` (tiny or small)"),
    };
    Ok(file.to_vec())
}

/// The shipped float weights of `spec`.
fn float_weights(spec: &str) -> Result<Weights> {
    let bytes: &[u8] = match spec {
        "tiny" => include_bytes!("../../fixtures/weights/tiny.safetensors"),
        "small" => include_bytes!("../../fixtures/weights/small.safetensors"),
        other => bail!("no shipped weights for spec `{other}` (tiny or small)"),
    };
    Weights::from_bytes(bytes)
}
