//! `corrdepth train`: the training loop on synthetic (and real) examples, its logs
//! (log.csv, val.csv, val-real.csv, curve.png) and its checkpoints.

use super::spinner;
use anyhow::{bail, Context, Result};
use corrdepth_core::spec::Spec;
use corrdepth_host::io::{write_all_atomic, write_atomic};
use corrdepth_host::metrics::Metrics;
use corrdepth_host::synth::{generate, SynthConfig, TextureBank};
use corrdepth_host::training::checkpoint;
use corrdepth_host::training::data::{DataMix, RealSet, MAX_TEXTURES};
use corrdepth_host::training::step::{
    batch_gradients, eval_example, learning_rate, validate, AdamW, Example, VAL_SEEDS,
};
use corrdepth_host::weights::{spec_by_name, Weights};
use indicatif::{ProgressBar, ProgressStyle};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver};
use std::time::Instant;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Run folder.
    #[arg(long)]
    out: PathBuf,
    /// Total optimiser steps of the run (a resumed run continues up to this; it may
    /// differ from the first call, which changes the learning-rate decay from the
    /// checkpoint on).
    #[arg(long, default_value_t = 20000)]
    steps: u64,
    /// Spec to train.
    #[arg(long, default_value = "tiny")]
    spec: String,
    /// Seed of the initialisation and of the training data order.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Peak learning rate (AdamW).
    #[arg(long, default_value_t = 6e-4)]
    lr: f64,
    /// Linear warm-up steps.
    #[arg(long, default_value_t = 500)]
    warmup: u64,
    /// Validate, checkpoint and redraw the curve every this many steps.
    #[arg(long, default_value_t = 500)]
    val_every: u64,
    /// Validation scenes (seeds 20000000..).
    #[arg(long, default_value_t = 16)]
    val_scenes: u64,
    /// Continue the run in OUT from its last checkpoint.
    #[arg(long)]
    resume: bool,
    /// Stop after this step (checkpointing there) without changing the
    /// schedule, which still runs to --steps: a short rerun of a long run.
    #[arg(long)]
    until: Option<u64>,
    /// After training, compare this run's loss per step with a logged
    /// log.csv (e.g. fixtures/weights/tiny-train/log.csv): prints the two
    /// curves side by side and fails when they differ by more than 5 %.
    #[arg(long)]
    compare_log: Option<PathBuf>,
    /// Examples per optimiser step, each run forward and backward on its own
    /// thread (gradients averaged): 2 keeps both cores busy. 1 (the default) is
    /// the single-example step of the shipped run. May change on --resume.
    #[arg(long, default_value_t = 1)]
    batch: u64,
    #[command(flatten)]
    mix: MixArgs,
}

/// What `corrdepth train` trains and validates on besides synthetic scenes
/// (`corrdepth_host::training::data`).
#[derive(clap::Args, Clone, Default)]
pub struct MixArgs {
    /// A real training scene (imported manifest or dataset folder); repeat for several.
    #[arg(long)]
    real: Vec<PathBuf>,
    /// Fraction of examples drawn from the --real scenes.
    #[arg(long, default_value_t = 0.5)]
    real_ratio: f64,
    /// Camera effects (exposure, vignetting, blur, noise) on the synthetic images.
    #[arg(long)]
    sensor_effects: bool,
    /// Geometric augmentation on every example: a left-right mirror (half the
    /// examples) and a scale of the whole scene, depth and camera positions, by
    /// 0.7-1.4 (images unchanged, geometry consistent).
    #[arg(long)]
    geometric_augment: bool,
    /// A real validation scene; repeat for several. Validation on them is written to
    /// val-real.csv, and the checkpoint with the lowest mean AbsRel over them is kept
    /// as best.safetensors (checkpoints are chosen on validation data only).
    #[arg(long)]
    val_real: Vec<PathBuf>,
    /// Start a new run from these weights (fine-tuning) instead of a seeded
    /// initialisation; fresh optimiser state and schedule.
    #[arg(long)]
    init: Option<PathBuf>,
    #[command(flatten)]
    backend: TrainBackendArgs,
    /// Photographs on the synthetic surfaces: the --real scenes' reference frames and
    /// the images in --texture-dir folders.
    #[arg(long)]
    photo_textures: bool,
    /// A folder of photographs (PNG/JPEG) for --photo-textures; repeat for several.
    #[arg(long)]
    texture_dir: Vec<PathBuf>,
    /// Keep an exponential moving average of the weights with this decay per update
    /// (e.g. 0.999; 0 keeps none). Validation, val-real.csv and best.safetensors then
    /// use the average; weights.safetensors stays the raw weights.
    #[arg(long, default_value_t = 0.0)]
    ema: f64,
    /// Keep the tensors whose names start with this prefix fixed (e.g. `fnet.` for
    /// the feature encoder): their gradients are dropped before each update, so
    /// neither the step nor the weight decay moves them. Repeat for several.
    #[arg(long)]
    freeze: Vec<String>,
    /// Make every example of this call before training starts, so the logged rate
    /// is the training step alone (timing; use with a short --until).
    #[arg(long)]
    pregenerate: bool,
}

impl MixArgs {
    /// The part of the run string these options add (empty when all are default).
    fn run_string(&self) -> String {
        let mut text = String::new();
        if let Some(init) = &self.init {
            text += &format!(" init={}", init.display());
        }
        if !self.real.is_empty() {
            let names: Vec<String> = self
                .real
                .iter()
                .map(|path| path.display().to_string())
                .collect();
            text += &format!(" real={} ratio={}", names.join(","), self.real_ratio);
        }
        if self.sensor_effects {
            text += " sensor_effects";
        }
        if self.geometric_augment {
            text += " geometric_augment";
        }
        if self.photo_textures {
            let dirs: Vec<String> = self
                .texture_dir
                .iter()
                .map(|path| path.display().to_string())
                .collect();
            text += &format!(" photo_textures={}", dirs.join(","));
        }
        if self.ema > 0.0 {
            text += &format!(" ema={}", self.ema);
        }
        if !self.freeze.is_empty() {
            text += &format!(" freeze={}", self.freeze.join(","));
        }
        if self.backend.bf16 {
            // Arithmetic changes the run; the backend alone (f32) does not.
            text += " bf16";
        }
        text
    }

    /// The same options as command-line flags (for the weights' note).
    fn flags(&self) -> String {
        let mut text = String::new();
        if let Some(init) = &self.init {
            text += &format!(" --init {}", init.display());
        }
        for real in &self.real {
            text += &format!(" --real {}", real.display());
        }
        if !self.real.is_empty() {
            text += &format!(" --real-ratio {}", self.real_ratio);
        }
        if self.sensor_effects {
            text += " --sensor-effects";
        }
        if self.geometric_augment {
            text += " --geometric-augment";
        }
        if self.photo_textures {
            text += " --photo-textures";
        }
        for dir in &self.texture_dir {
            text += &format!(" --texture-dir {}", dir.display());
        }
        if self.ema > 0.0 {
            text += &format!(" --ema {}", self.ema);
        }
        for prefix in &self.freeze {
            text += &format!(" --freeze {prefix}");
        }
        if self.backend.backend != "candle" {
            text += &format!(" --backend {}", self.backend.backend);
        }
        if self.backend.bf16 {
            text += " --bf16";
        }
        text
    }
}

/// Which implementation trains.
#[derive(clap::Args, Clone)]
pub struct TrainBackendArgs {
    /// `candle` (the reference, default) or `torch` (libtorch; build with
    /// `--features torch`, see scripts/torch-env). Both write the same checkpoints.
    #[arg(long = "backend", default_value = "candle")]
    backend: String,
    /// Torch backend: `cpu` or `cuda` (untested: no GPU here).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Torch backend: bfloat16 convolutions (f32 elsewhere).
    #[arg(long)]
    bf16: bool,
}

impl Default for TrainBackendArgs {
    fn default() -> Self {
        TrainBackendArgs {
            backend: "candle".into(),
            device: "cpu".into(),
            bf16: false,
        }
    }
}

/// What computes a training step's gradients and applies the update.
enum Stepper {
    /// The candle reference (the run state is the weights and optimiser themselves).
    Candle,
    /// libtorch; the weights and optimiser are brought up to date by [`Stepper::sync`].
    #[cfg(feature = "torch")]
    Torch(Box<corrdepth_host::training::torch::TorchTrainer>),
}

impl Stepper {
    fn new(
        backend: &TrainBackendArgs,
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
                use corrdepth_host::training::torch::{parse_device, Precision, TorchTrainer};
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

/// The header of log.csv.
const LOG_HEADER: &str = "step,loss,flow_loss,depth_loss,lr,seconds";

/// The header of val.csv and val-real.csv.
const VAL_HEADER: &str = "step,abs_rel,abs,sq_rel,rmse,delta1,delta2,delta3,iter_abs_rel";

pub fn run(args: &TrainArgs) -> Result<()> {
    train(args)?;
    match &args.compare_log {
        Some(logged) => compare_logs(&args.out.join("log.csv"), logged),
        None => Ok(()),
    }
}

/// The whole training call: set up or resume, the steps, the final checkpoint.
fn train(args: &TrainArgs) -> Result<()> {
    let spec = spec_by_name(&args.spec)?;
    let identity = run_identity(args)?;
    for orphan in checkpoint::remove_orphans(&args.out)? {
        println!(
            "removed {} (left by an interrupted write)",
            orphan.display()
        );
    }
    let (weights, optimiser) = if args.resume {
        resume(args, &spec, &identity)?
    } else {
        start_fresh(args, &spec)?
    };
    let out = &args.out;
    corrdepth_host::io::create_folder(out)?;
    let _lock = checkpoint::RunLock::acquire(out)?;
    let start = optimiser.t;
    if start >= args.steps {
        println!("the run is already at step {start} of {}", args.steps);
        return Ok(());
    }
    truncate_logs(out, start)?;
    let validation = Validation::prepare(args, &weights.spec)?;
    let data = data_mix(args, &weights.spec)?;
    let stop = args.until.map_or(args.steps, |until| until.min(args.steps));
    let examples = example_stream(data, start, stop, args)?;
    let mut session = Session::new(
        args, identity, weights, optimiser, examples, validation, start,
    )?;
    if stop <= start {
        bail!("--until {stop} is not past the run's step {start}");
    }
    session.progress.set_length(stop);
    for step in start..stop {
        session.step(step)?;
    }
    session.finish(stop)
}

/// The arguments that define the run (a resumed run must be given the same),
/// after checking them.
fn run_identity(args: &TrainArgs) -> Result<String> {
    let (spec, seed, lr, warmup, steps, batch) = (
        &args.spec,
        args.seed,
        args.lr,
        args.warmup,
        args.steps,
        args.batch,
    );
    if batch == 0 {
        bail!("--batch must be at least 1");
    }
    if !(lr.is_finite() && lr > 0.0) {
        bail!("--lr {lr}: the learning rate must be finite and > 0");
    }
    let mut identity = format!("spec={spec} seed={seed} lr={lr} warmup={warmup} steps={steps}");
    if batch != 1 {
        // Only a batched run records it, so single-example checkpoints keep their
        // original run string.
        identity += &format!(" batch={batch}");
    }
    identity += &args.mix.run_string();
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.mix.real_ratio),
        "--real-ratio must be in 0..=1"
    );
    Ok(identity)
}

/// --resume: the checkpoint in OUT, after checking that it is the same run.
fn resume(args: &TrainArgs, spec: &Spec, identity: &str) -> Result<(Weights, AdamW)> {
    let (weights, optimiser, stored) = checkpoint::read(&args.out)?;
    if weights.spec != *spec {
        bail!(
            "{} holds another spec than `{}`",
            args.out.display(),
            args.spec
        );
    }
    if let Some(stored) = stored {
        // The schedule's length, the batch and bf16 may change on resume (the learning
        // rate then follows the new total from the checkpoint's step on); every
        // other argument must match.
        let fixed = |run: &str| {
            run.split(' ')
                .filter(|part| {
                    !part.starts_with("steps=") && !part.starts_with("batch=") && *part != "bf16"
                })
                .collect::<Vec<_>>()
                .join(" ")
        };
        if fixed(&stored) != fixed(identity) {
            bail!("--resume with other arguments than the run was started with: it has `{stored}`, this call `{identity}`");
        }
        if stored != identity {
            println!("schedule changed on resume: `{stored}` -> `{identity}`");
        }
    }
    Ok((weights, optimiser))
}

/// A new run: seeded (or --init) weights and a fresh optimiser, refusing to
/// overwrite a run in OUT.
fn start_fresh(args: &TrainArgs, spec: &Spec) -> Result<(Weights, AdamW)> {
    let weights_path = args.out.join("weights.safetensors");
    let checkpoint = args.out.join(checkpoint::FILE);
    for existing in [&checkpoint, &weights_path] {
        if existing.exists() {
            bail!(
                "{} exists: pass --resume to continue that run, or choose another --out",
                existing.display()
            );
        }
    }
    let weights = match &args.mix.init {
        Some(path) => Weights::load(path)?,
        None => Weights::init(spec, args.seed)?,
    };
    if weights.spec != *spec {
        bail!("--init weights hold another spec than `{}`", args.spec);
    }
    for prefix in &args.mix.freeze {
        if !weights
            .vars
            .keys()
            .any(|name| name.starts_with(prefix.as_str()))
        {
            bail!("--freeze {prefix}: no tensor of the `{}` spec has a name starting with it (see `corrdepth info --layers`)", args.spec);
        }
    }
    let mut optimiser = AdamW::new(&weights)?;
    optimiser.keep_average(&weights, args.mix.ema)?;
    Ok((weights, optimiser))
}

/// Keeps the logs consistent with the checkpoint: drops rows past step `start`.
fn truncate_logs(out: &Path, start: u64) -> Result<()> {
    for (path, header) in [
        (out.join("log.csv"), LOG_HEADER),
        (out.join("val.csv"), VAL_HEADER),
        (out.join("val-real.csv"), VAL_HEADER),
    ] {
        let kept: Vec<String> = std::fs::read_to_string(&path)
            .unwrap_or_default()
            .lines()
            .skip(1)
            .filter(|line| row_step(line).is_some_and(|step| step <= start))
            .map(str::to_string)
            .collect();
        let mut text = String::from(header) + "\n";
        for line in kept {
            text += &(line + "\n");
        }
        write_atomic(&path, text.as_bytes())?;
    }
    Ok(())
}

/// The validation examples: synthetic (val.csv) and real (val-real.csv).
struct Validation {
    synthetic: Vec<Example>,
    real: Vec<Example>,
}

impl Validation {
    fn prepare(args: &TrainArgs, spec: &Spec) -> Result<Validation> {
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

/// Where the training examples come from (synthetic, real, photo textures).
fn data_mix(args: &TrainArgs, spec: &Spec) -> Result<DataMix> {
    let mix = &args.mix;
    let real: Vec<RealSet> = mix
        .real
        .iter()
        .map(|path| RealSet::open(path))
        .collect::<Result<_>>()?;
    let textures = if mix.photo_textures {
        photo_bank(&real, &mix.texture_dir)?
    } else {
        anyhow::ensure!(
            mix.texture_dir.is_empty(),
            "--texture-dir needs --photo-textures"
        );
        None
    };
    Ok(DataMix {
        width: spec.width as usize,
        height: spec.height as usize,
        views: spec.views as usize,
        seed: args.seed,
        ratio: mix.real_ratio,
        real,
        sensor_effects: mix.sensor_effects,
        geometric: mix.geometric_augment,
        textures,
    })
}

/// The examples of steps `start..`, made on a thread ahead of the training (or all
/// before it with --pregenerate). Example `step * batch + j` is the j-th of step
/// `step`: with batch 1 the example of step `step`, and a batch raised on resume
/// never repeats one.
fn example_stream(
    data: DataMix,
    start: u64,
    stop: u64,
    args: &TrainArgs,
) -> Result<Receiver<Result<Example>>> {
    let (batch, steps) = (args.batch, args.steps);
    if args.mix.pregenerate {
        // Every example of this call is made before the clock starts: the rate then
        // measures the training step alone (scripts/train-speed).
        let progress = spinner("generating this call's examples first (--pregenerate)");
        let range = start * batch..stop.max(start) * batch;
        let (sender, receiver) = sync_channel(range.clone().count() + 1);
        for index in range {
            sender.send(data.example(index))?;
        }
        progress.finish_and_clear();
        Ok(receiver)
    } else {
        let (sender, receiver) = sync_channel(3 * batch as usize);
        std::thread::spawn(move || {
            for index in start * batch..steps * batch {
                if sender.send(data.example(index)).is_err() {
                    break;
                }
            }
        });
        Ok(receiver)
    }
}

/// A training call in progress: the run state and what it writes to.
struct Session<'a> {
    args: &'a TrainArgs,
    /// The run string stored with each checkpoint.
    identity: String,
    weights: Weights,
    optimiser: AdamW,
    stepper: Stepper,
    examples: Receiver<Result<Example>>,
    validation: Validation,
    /// log.csv, appended to.
    log: File,
    progress: ProgressBar,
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
    fn new(
        args: &'a TrainArgs,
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
    fn step(&mut self, step: u64) -> Result<()> {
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
            super::say(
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
        super::say(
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
    fn finish(mut self, stop: u64) -> Result<()> {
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

/// The photo-texture bank of `--photo-textures` (see `training_data`).
fn photo_bank(real: &[RealSet], dirs: &[PathBuf]) -> Result<Option<TextureBank>> {
    let total: usize = real.iter().map(|set| set.len()).sum();
    let step = total.div_ceil(MAX_TEXTURES).max(1);
    let mut paths: Vec<PathBuf> = real
        .iter()
        .flat_map(|set| set.reference_images(step))
        .collect();
    for dir in dirs {
        let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("cannot list --texture-dir {}", dir.display()))?
            .flatten()
            .map(|entry| entry.path())
            .filter(|path| {
                path.extension()
                    .and_then(|extension| extension.to_str())
                    .is_some_and(|extension| {
                        matches!(
                            extension.to_ascii_lowercase().as_str(),
                            "png" | "jpg" | "jpeg"
                        )
                    })
            })
            .collect();
        found.sort();
        paths.extend(found);
    }
    anyhow::ensure!(
        !paths.is_empty(),
        "--photo-textures found no photographs (give --real scenes or --texture-dir)"
    );
    let progress = spinner(&format!("loading {} photo textures", paths.len()));
    let bank = TextureBank::from_images(&paths, 320)?;
    progress.finish_and_clear();
    println!("photo textures: {} photographs", bank.len());
    Ok(Some(bank))
}

/// The step (first column) of a log.csv / val.csv row.
fn row_step(line: &str) -> Option<u64> {
    line.split(',').next()?.parse().ok()
}

/// The AbsRel of each refinement iteration, as val.csv writes it.
fn abs_rel_per_iteration(iterations: &[Metrics]) -> Vec<String> {
    iterations
        .iter()
        .map(|metrics| format!("{:.4}", metrics.abs_rel))
        .collect()
}

/// A row of val.csv / val-real.csv: step, the metrics, the per-iteration AbsRel.
fn val_row(step: u64, metrics: &Metrics, iterations: &[String]) -> String {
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
fn validate_real(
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

/// The loss column of a training log: step -> loss.
fn read_losses(path: &Path) -> Result<std::collections::BTreeMap<u64, f64>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(text
        .lines()
        .skip(1)
        .filter_map(|line| {
            let mut fields = line.split(',');
            Some((fields.next()?.parse().ok()?, fields.next()?.parse().ok()?))
        })
        .collect())
}

/// `train --compare-log`: this run's losses against a logged run's, at the common
/// steps. Fails above 5 % (relative) at any step: bit-identical on the machine that
/// logged the run; on other CPUs candle's gemm sums in another order and the curves
/// drift apart slowly, well within that at a few hundred steps.
fn compare_logs(mine: &Path, logged: &Path) -> Result<()> {
    let (this_run, logged_run) = (read_losses(mine)?, read_losses(logged)?);
    let common: Vec<u64> = this_run
        .keys()
        .filter(|step| logged_run.contains_key(step))
        .copied()
        .collect();
    anyhow::ensure!(
        !common.is_empty(),
        "{} and {} share no step",
        mine.display(),
        logged.display()
    );
    println!(
        "{:>6} {:>12} {:>12} {:>10}",
        "step", "this run", "logged", "rel diff"
    );
    let mut worst = (common[0], 0.0f64);
    let count = common.len();
    for (index, step) in common.iter().enumerate() {
        let (mine, theirs) = (this_run[step], logged_run[step]);
        let relative = (mine - theirs).abs() / theirs.abs().max(1e-12);
        if relative > worst.1 {
            worst = (*step, relative);
        }
        if index < 5 || index + 1 == count || step % 50 == 0 {
            println!("{step:>6} {mine:>12.6} {theirs:>12.6} {relative:>10.2e}");
        }
    }
    println!(
        "{count} common steps; largest relative difference {:.2e} at step {}",
        worst.1, worst.0
    );
    anyhow::ensure!(
        worst.1 <= 0.05,
        "the rerun does not reproduce the logged loss curve: {:.1} % apart at step {}",
        100.0 * worst.1,
        worst.0
    );
    Ok(())
}

/// curve.png: training loss (moving average, log scale) and validation AbsRel.
fn draw_curve(out: &Path) -> Result<()> {
    use corrdepth_host::viz::{line_chart, Picture};
    let read = |path: &Path, column: usize| -> Vec<(f64, f64)> {
        std::fs::read_to_string(path)
            .unwrap_or_default()
            .lines()
            .skip(1)
            .filter_map(|line| {
                let fields: Vec<&str> = line.split(',').collect();
                Some((
                    fields.first()?.parse().ok()?,
                    fields.get(column)?.parse().ok()?,
                ))
            })
            .collect()
    };
    let raw = read(&out.join("log.csv"), 1);
    let mut smooth = Vec::with_capacity(raw.len());
    let mut average = None::<f64>;
    for (x, y) in raw {
        let value = average.map_or(y, |before| 0.98 * before + 0.02 * y);
        average = Some(value);
        smooth.push((x, value));
    }
    let val = read(&out.join("val.csv"), 1);
    // Synthetic validation in blue; real validation (val-real.csv), if any, in green.
    let val_real = read(&out.join("val-real.csv"), 1);
    let left = line_chart(320, 200, &[(&smooth, [200, 40, 40])], true);
    let mut series = vec![(&val[..], [40, 80, 200])];
    if !val_real.is_empty() {
        series.push((&val_real[..], [30, 150, 60]));
    }
    let right = line_chart(320, 200, &series, false);
    let picture = Picture::row(&[&left, &right], 8);
    write_atomic(
        &out.join("curve.png"),
        &corrdepth_host::io::png_rgb8(picture.width, picture.height, &picture.rgb)?,
    )
}
