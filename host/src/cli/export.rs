//! `corrdepth export`: float weights to the core's weights file.

use super::{export_bytes, load_weights, parse_precision, spinner, warn_untrained, WeightArgs};
use anyhow::Result;
use corrdepth_core::Precision;
use corrdepth_host::export::{calibration_inputs, export_float, layer_errors, CALIB_SEED};
use corrdepth_host::io::write_atomic;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ExportArgs {
    #[command(flatten)]
    net: WeightArgs,
    /// `f32`, `f16` or `q8`.
    #[arg(long, default_value = "q8")]
    precision: String,
    /// Output file (e.g. fixtures/weights/tiny-q8.cdw).
    #[arg(long)]
    out: PathBuf,
    /// Calibration scenes for q8.
    #[arg(long, default_value_t = corrdepth_host::export::CALIB_SCENES)]
    calib_scenes: usize,
}

pub fn run(args: &ExportArgs) -> Result<()> {
    let weights = load_weights(&args.net)?;
    let precision = parse_precision(&args.precision)?;
    anyhow::ensure!(args.calib_scenes >= 1, "--calib-scenes must be at least 1");
    let bytes = export_bytes(&weights, precision, args.calib_scenes)?;
    if precision != Precision::F32 {
        print_layer_errors(&weights, &bytes)?;
    }
    write_atomic(&args.out, &bytes)?;
    println!(
        "wrote {} ({} bytes, {} precision, spec {}x{})",
        args.out.display(),
        bytes.len(),
        precision.name(),
        weights.spec.width,
        weights.spec.height
    );
    warn_untrained(&weights);
    Ok(())
}

/// Each layer's output scale and error against the core f32 path.
fn print_layer_errors(weights: &corrdepth_host::weights::Weights, bytes: &[u8]) -> Result<()> {
    let float_bytes = export_float(weights, Precision::F32)?;
    let inputs = calibration_inputs(&weights.spec, 2, CALIB_SEED + 1000);
    let progress = spinner("measuring per-layer error against the core f32 path");
    let errors = layer_errors(bytes, &float_bytes, &inputs);
    progress.finish_and_clear();
    println!(
        "{:<22} {:>11} {:>10} {:>11}   (against the core f32 path on 2 held-out calibration scenes)",
        "tensor", "out scale", "rel RMS", "max |diff|"
    );
    for error in errors? {
        println!(
            "{:<22} {:>11.4e} {:>10.5} {:>11.4e}",
            error.name, error.scale, error.rel_rms, error.max_abs
        );
    }
    Ok(())
}
