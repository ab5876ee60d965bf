//! The validation of a training run: synthetic scenes and real tuples,
//! evaluated at each checkpoint into val.csv and val-real.csv rows.

use super::data::RealSet;
use super::options::Options;
use super::records::{row_step, VAL_HEADER};
use super::step::{eval_example, validate, Example, VAL_SEEDS};
use crate::io::{write_all_atomic, write_atomic};
use crate::metrics::Metrics;
use crate::synth::{generate, SynthConfig};
use crate::weights::Weights;
use anyhow::Result;
use corrdepth_core::spec::Spec;
use std::path::Path;

/// The validation examples: synthetic (val.csv) and real (val-real.csv).
pub(super) struct Validation {
    pub(super) synthetic: Vec<Example>,
    pub(super) real: Vec<Example>,
}

impl Validation {
    pub(super) fn prepare(args: &Options, spec: &Spec) -> Result<Validation> {
        let (width, height, views) = (
            spec.width as usize,
            spec.height as usize,
            spec.views as usize,
        );
        let config = SynthConfig {
            width,
            height,
            sources: views,
            supersample: 2,
        };
        let synthetic = (0..args.val_scenes)
            .map(|index| eval_example(&generate(&config, VAL_SEEDS + index), views))
            .collect();
        let mut real = Vec::new();
        for path in &args.mix.val_real {
            real.extend(RealSet::open(path)?.eval_examples(views, width, height)?);
        }
        Ok(Validation { synthetic, real })
    }
}

/// The AbsRel of each refinement iteration, as val.csv writes it.
pub(super) fn abs_rel_per_iteration(iterations: &[Metrics]) -> Vec<String> {
    iterations
        .iter()
        .map(|metrics| format!("{:.4}", metrics.abs_rel))
        .collect()
}

/// A row of val.csv / val-real.csv: step, the metrics, the per-iteration AbsRel.
pub(super) fn val_row(step: u64, metrics: &Metrics, iterations: &[String]) -> String {
    format!(
        "{step},{:.5},{:.5},{:.5},{:.5},{:.4},{:.4},{:.4},{}\n",
        metrics.abs_rel,
        metrics.abs,
        metrics.sq_rel,
        metrics.rmse,
        metrics.delta1,
        metrics.delta2,
        metrics.delta3,
        iterations.join(";")
    )
}

/// Validation on the real validation tuples: a row of val-real.csv, and
/// best.safetensors (+ best.txt) when the mean AbsRel is the lowest so far.
pub(super) fn validate_real(
    weights: &Weights,
    examples: &[Example],
    step: u64,
    csv: &Path,
    out: &Path,
) -> Result<()> {
    let (metrics, iterations) = validate(weights, examples)?;
    let per_iteration = abs_rel_per_iteration(&iterations);
    let mut text = std::fs::read_to_string(csv).unwrap_or_else(|_| format!("{VAL_HEADER}\n"));
    let best_before = text
        .lines()
        .skip(1)
        .filter(|line| row_step(line).is_some_and(|row| row < step))
        .filter_map(|line| {
            line.split(',')
                .nth(1)
                .and_then(|value| value.parse::<f64>().ok())
        })
        .fold(f64::INFINITY, f64::min);
    text += &val_row(step, &metrics, &per_iteration);
    write_atomic(csv, text.as_bytes())?;
    println!(
        "step {step}: real val AbsRel {:.4} d<1.25 {:.1}% ({} tuples)",
        metrics.abs_rel,
        100.0 * metrics.delta1,
        examples.len()
    );
    if metrics.abs_rel < best_before {
        write_all_atomic(&[
            (out.join("best.safetensors"), &weights.to_bytes()?[..]),
            (
                out.join("best.txt"),
                format!(
                    "step {step}: real validation AbsRel {:.5}\n",
                    metrics.abs_rel
                )
                .as_bytes(),
            ),
        ])?;
    }
    Ok(())
}
