//! A training session in progress: the step loop's state (weights, optimiser,
//! the backend that steps them, the example stream, the log and progress bar),
//! its checkpoints and validations.

use super::checkpoint;
use super::optimiser::{learning_rate, AdamW};
use super::options::{BackendOptions, Options};
use super::records::draw_curve;
use super::step::{batch_gradients, validate, Example};
use super::validation::{abs_rel_per_iteration, val_row, validate_real, Validation};
use crate::io::write_atomic;
use crate::weights::Weights;
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::fs::File;
use std::io::Write;
use std::sync::mpsc::Receiver;
use std::time::Instant;

/// What computes a training step's gradients and applies the update.
enum Stepper {
    /// The candle reference (the run state is the weights and optimiser themselves).
    Candle,
    /// libtorch; the weights and optimiser are brought up to date by [`Stepper::sync`].
    #[cfg(feature = "torch")]
    Torch(Box<crate::training::torch::TorchTrainer>),
}

impl Stepper {
    fn new(
        backend: &BackendOptions,
        weights: &Weights,
        optimiser: &AdamW,
        frozen: &[String],
    ) -> Result<Stepper> {
        match backend.backend.as_str() {
            "candle" => {
                anyhow::ensure!(
                    !backend.bf16 && backend.device == "cpu",
                    "--bf16 and --device need --backend torch"
                );
                let _ = (weights, optimiser, frozen);
                Ok(Stepper::Candle)
            }
            #[cfg(feature = "torch")]
            "torch" => {
                use crate::training::torch::{parse_device, Precision, TorchTrainer};
                let precision = if backend.bf16 {
                    Precision::Bf16
                } else {
                    Precision::F32
                };
                let device = parse_device(&backend.device)?;
                let trainer = TorchTrainer::new(weights, optimiser, device, precision, frozen)?;
                Ok(Stepper::Torch(Box::new(trainer)))
            }
            #[cfg(not(feature = "torch"))]
            "torch" => bail!("this corrdepth was built without libtorch: build with `--features torch` (see scripts/torch-env)"),
            other => bail!("--backend must be `candle` or `torch`, got `{other}`"),
        }
    }

    /// Makes `weights` and `optimiser` hold the run's current state.
    fn sync(&self, weights: &Weights, optimiser: &mut AdamW) -> Result<()> {
        match self {
            Stepper::Candle => {
                let _ = (weights, optimiser);
                Ok(())
            }
            #[cfg(feature = "torch")]
            Stepper::Torch(trainer) => trainer.sync(weights, optimiser),
        }
    }
}

/// A training call in progress: the run state and what it writes to.
pub(super) struct Session<'a> {
    args: &'a Options,
    /// The run string stored with each checkpoint.
    identity: String,
    weights: Weights,
    optimiser: AdamW,
    stepper: Stepper,
    examples: Receiver<Result<Example>>,
    validation: Validation,
    /// log.csv, appended to.
    log: File,
    pub(super) progress: ProgressBar,
    /// When the first step of this call began.
    started: Instant,
    /// The step this call started from.
    start: u64,
    /// Moving average of the loss (shown on the progress bar).
    average: Option<f64>,
    /// The --val-every period (at least 1).
    val_every: u64,
}

impl<'a> Session<'a> {
    pub(super) fn new(
        args: &'a Options,
        identity: String,
        weights: Weights,
        optimiser: AdamW,
        examples: Receiver<Result<Example>>,
        validation: Validation,
        start: u64,
    ) -> Result<Session<'a>> {
        let progress = ProgressBar::new(args.steps);
        progress.set_style(
            ProgressStyle::with_template("train [{bar:30}] {pos}/{len} {msg} (eta {eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        progress.set_position(start);
        let stepper = Stepper::new(&args.mix.backend, &weights, &optimiser, &args.mix.freeze)?;
        let started = Instant::now();
        let log = std::fs::OpenOptions::new()
            .append(true)
            .open(args.out.join("log.csv"))?;
        Ok(Session {
            args,
            identity,
            weights,
            optimiser,
            stepper,
            examples,
            validation,
            log,
            progress,
            started,
            start,
            average: None,
            val_every: args.val_every.max(1),
        })
    }

    /// Optimiser step `step` (0-based), then validation and a checkpoint when due.
    pub(super) fn step(&mut self, step: u64) -> Result<()> {
        let batch = (0..self.args.batch)
            .map(|_| self.examples.recv().context("the data thread stopped")?)
            .collect::<Result<Vec<_>>>()?;
        let rate = learning_rate(self.args.lr, step, self.args.warmup, self.args.steps);
        let (flow_loss, depth_loss, applied) = self.update(&batch, rate)?;
        let loss = (flow_loss + depth_loss) as f64;
        if applied {
            self.log_step(step + 1, loss, flow_loss, depth_loss, rate)?;
        } else {
            if !loss.is_finite() {
                self.optimiser.t += 1;
            }
            crate::progress::say(
                &self.progress,
                format!(
                    "step {}: non-finite loss or gradient, update skipped",
                    step + 1
                ),
            );
        }
        self.progress.inc(1);
        if (step + 1).is_multiple_of(self.val_every) || step + 1 == self.args.steps {
            self.validate_and_checkpoint(step + 1)?;
        }
        Ok(())
    }

    /// The gradients of `batch` and the update at learning rate `rate`: the flow
    /// and depth losses and whether the update was applied.
    fn update(&mut self, batch: &[Example], rate: f64) -> Result<(f32, f32, bool)> {
        let frozen = |name: &str| self.args.mix.freeze.iter().any(|p| name.starts_with(p));
        match &mut self.stepper {
            Stepper::Candle => {
                let spec = self.weights.spec;
                let (width, height) = (spec.width as usize, spec.height as usize);
                let (flow_loss, depth_loss, mut grads) =
                    batch_gradients(&self.weights, batch, width, height)?;
                if let Some(grads) = grads.as_mut() {
                    for (name, var) in &self.weights.vars {
                        if frozen(name) {
                            grads.remove(var.as_tensor());
                        }
                    }
                }
                let applied = match grads {
                    Some(grads) => self.optimiser.step(&self.weights, &grads, rate)?,
                    None => false,
                };
                Ok((flow_loss, depth_loss, applied))
            }
            #[cfg(feature = "torch")]
            Stepper::Torch(trainer) => {
                let (flow_loss, depth_loss, mut grads) = trainer.gradients(batch)?;
                if let Some(grads) = grads.as_mut() {
                    grads.retain(|name, _| !frozen(name));
                }
                let applied = match grads {
                    Some(grads) => trainer.step(&grads, rate)?,
                    None => false,
                };
                if !applied && !(flow_loss + depth_loss).is_finite() {
                    trainer.t += 1;
                }
                Ok((flow_loss, depth_loss, applied))
            }
        }
    }

    /// A row of log.csv for the applied update that ends at step `done` (1-based),
    /// and the progress bar's message.
    fn log_step(
        &mut self,
        done: u64,
        loss: f64,
        flow_loss: f32,
        depth_loss: f32,
        rate: f64,
    ) -> Result<()> {
        let average = self
            .average
            .map_or(loss, |before| 0.98 * before + 0.02 * loss);
        self.average = Some(average);
        let seconds = self.started.elapsed().as_secs_f64();
        writeln!(
            self.log,
            "{done},{loss:.6},{flow_loss:.6},{depth_loss:.6},{rate:.3e},{seconds:.1}"
        )?;
        let steps_per_second = (done - self.start) as f64 / seconds.max(1e-9);
        let batch = self.args.batch;
        self.progress.set_message(if batch == 1 {
            format!("loss {average:.3} | {steps_per_second:.2} steps/s")
        } else {
            format!(
                "loss {average:.3} | {steps_per_second:.2} steps/s, {:.2} examples/s",
                steps_per_second * batch as f64
            )
        });
        Ok(())
    }

    /// At step `done` (1-based): validation (val.csv, val-real.csv, best.safetensors),
    /// a checkpoint and the curve.
    fn validate_and_checkpoint(&mut self, done: u64) -> Result<()> {
        self.mark_trained(done)?;
        let out = &self.args.out;
        let evaluated = self.optimiser.evaluated(&self.weights)?;
        if !self.validation.real.is_empty() {
            let csv = out.join("val-real.csv");
            validate_real(&evaluated, &self.validation.real, done, &csv, out)?;
        }
        let (metrics, iterations) = validate(&evaluated, &self.validation.synthetic)?;
        let per_iteration = abs_rel_per_iteration(&iterations);
        let val_path = out.join("val.csv");
        let mut text = std::fs::read_to_string(&val_path).unwrap_or_default();
        text += &val_row(done, &metrics, &per_iteration);
        write_atomic(&val_path, text.as_bytes())?;
        // Weights and optimiser state change together (one commit point).
        checkpoint::write(out, &self.weights, &self.optimiser, &self.identity)?;
        draw_curve(out)?;
        crate::progress::say(
            &self.progress,
            format!(
                "step {done}: val AbsRel {:.4} d<1.25 {:.1}% (per iteration {})",
                metrics.abs_rel,
                100.0 * metrics.delta1,
                per_iteration.join(" ")
            ),
        );
        Ok(())
    }

    /// Brings the weights and optimiser up to date at step `done` and marks the
    /// weights as trained, with the command that made them as their note.
    fn mark_trained(&mut self, done: u64) -> Result<()> {
        self.stepper.sync(&self.weights, &mut self.optimiser)?;
        let args = self.args;
        let batch_flag = if args.batch == 1 {
            String::new()
        } else {
            format!(" --batch {}", args.batch)
        };
        self.weights.trained = true;
        self.weights.note = format!(
            "corrdepth train --spec {} --seed {} --lr {} --warmup {} --steps {}{batch_flag}{}: step {done}",
            args.spec,
            args.seed,
            args.lr,
            args.warmup,
            args.steps,
            args.mix.flags()
        );
        Ok(())
    }

    /// After the last step: a checkpoint at a --until stop between validations, and
    /// the closing line.
    pub(super) fn finish(mut self, stop: u64) -> Result<()> {
        self.progress.finish_and_clear();
        let steps = self.args.steps;
        let out = &self.args.out;
        if stop < steps && stop > self.start && !stop.is_multiple_of(self.val_every) {
            // Stopped early by --until: checkpoint here (no validation).
            self.mark_trained(stop)?;
            checkpoint::write(out, &self.weights, &self.optimiser, &self.identity)?;
            draw_curve(out)?;
        }
        println!(
            "trained to step {stop} of {steps}; weights in {}",
            out.join("weights.safetensors").display()
        );
        Ok(())
    }
}
