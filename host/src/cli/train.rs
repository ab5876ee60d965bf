//! `corrdepth train`: its command line. The training itself (the session
//! loop, its logs and checkpoints) is `corrdepth_host::training::run`.

use anyhow::Result;
use corrdepth_host::training::{BackendOptions, MixOptions, Options};
use std::path::PathBuf;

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

pub fn run(args: &TrainArgs) -> Result<()> {
    corrdepth_host::training::run(&args.options())
}

impl TrainArgs {
    /// The library's options for these arguments.
    fn options(&self) -> Options {
        let (mix, backend) = (&self.mix, &self.mix.backend);
        Options {
            out: self.out.clone(),
            steps: self.steps,
            spec: self.spec.clone(),
            seed: self.seed,
            lr: self.lr,
            warmup: self.warmup,
            val_every: self.val_every,
            val_scenes: self.val_scenes,
            resume: self.resume,
            until: self.until,
            compare_log: self.compare_log.clone(),
            batch: self.batch,
            mix: MixOptions {
                real: mix.real.clone(),
                real_ratio: mix.real_ratio,
                sensor_effects: mix.sensor_effects,
                geometric_augment: mix.geometric_augment,
                val_real: mix.val_real.clone(),
                init: mix.init.clone(),
                backend: BackendOptions {
                    backend: backend.backend.clone(),
                    device: backend.device.clone(),
                    bf16: backend.bf16,
                },
                photo_textures: mix.photo_textures,
                texture_dir: mix.texture_dir.clone(),
                ema: mix.ema,
                freeze: mix.freeze.clone(),
                pregenerate: mix.pregenerate,
            },
        }
    }
}
