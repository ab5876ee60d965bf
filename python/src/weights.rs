//! Which core weights file an `Estimator` or `Stream` runs: the shipped one of a
//! spec, a core file (`.cdw`) or float weights (`.safetensors`, exported here),
//! checked against the spec and precision asked for.

use crate::errors::{error, CorrdepthError};
use crate::shipped;
use anyhow::Context;
use corrdepth_core::spec::Spec;
use corrdepth_core::Precision;
use corrdepth_host::export::{export_core, CALIB_SCENES};
use corrdepth_host::weights::{spec_by_name, Weights};
use pyo3::prelude::*;
use std::path::Path;

/// `"f32"`, `"f16"` or `"q8"`.
pub fn parse_precision(name: &str) -> PyResult<Precision> {
    match name {
        "f32" => Ok(Precision::F32),
        "f16" => Ok(Precision::F16),
        "q8" => Ok(Precision::Q8),
        other => Err(CorrdepthError::new_err(format!(
            "precision `{other}`: use \"f32\", \"f16\" or \"q8\""
        ))),
    }
}

/// The name of a precision.
pub fn precision_name(precision: Precision) -> &'static str {
    match precision {
        Precision::F32 => "f32",
        Precision::F16 => "f16",
        Precision::Q8 => "q8",
    }
}

/// The name of a spec: `tiny`, `small`, `paper`, or `custom`.
pub fn spec_name(spec: &Spec) -> &'static str {
    ["tiny", "small", "paper"]
        .into_iter()
        .find(|name| spec_by_name(name).is_ok_and(|s| s == *spec))
        .unwrap_or("custom")
}

/// The bytes of the core weights file to run: the shipped file of `spec` at
/// `precision` when `weights` is `None`; else the file at `weights`, a core file
/// as it is or float weights (`.safetensors`) exported at `precision` (q8
/// calibrates on synthetic scenes: about a minute for `tiny`).
pub fn core_file(weights: Option<&Path>, spec: &str, precision: &str) -> PyResult<Vec<u8>> {
    let precision = parse_precision(precision)?;
    let Some(path) = weights else {
        return shipped::core_file(spec, precision).map_err(error);
    };
    if path.extension().is_some_and(|e| e == "safetensors") {
        let float = Weights::load(path).map_err(error)?;
        check_spec(&float.spec, spec, path)?;
        return export_core(&float, precision, CALIB_SCENES, || {}).map_err(error);
    }
    std::fs::read(path)
        .with_context(|| format!("cannot read the weights file {}", path.display()))
        .map_err(error)
}

/// Errors unless the loaded network is of `spec` at `precision`.
pub fn check_loaded(
    found: (&Spec, Precision),
    spec: &str,
    precision: &str,
    weights: Option<&Path>,
) -> PyResult<()> {
    let path = weights.unwrap_or(Path::new("(shipped)"));
    check_spec(found.0, spec, path)?;
    if precision_name(found.1) != precision {
        return Err(CorrdepthError::new_err(format!(
            "the weights file {} is {}, not {precision}: pass precision=\"{}\"",
            path.display(),
            precision_name(found.1),
            precision_name(found.1)
        )));
    }
    Ok(())
}

/// Errors unless `found` is the spec named `spec`.
fn check_spec(found: &Spec, spec: &str, path: &Path) -> PyResult<()> {
    let asked = spec_by_name(spec).map_err(error)?;
    if *found != asked {
        return Err(CorrdepthError::new_err(format!(
            "the weights file {} holds spec {}, not {spec}: pass spec=\"{}\"",
            path.display(),
            spec_name(found),
            spec_name(found)
        )));
    }
    Ok(())
}
