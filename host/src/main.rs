//! The `corrdepth` command line. Every error is printed as one line and exits with
//! status 1; outputs are written atomically.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use corrdepth_core::spec::{conv_macs, corr_macs, layers, param_count, Spec};
use corrdepth_core::Precision;
use corrdepth_host::corenet::CoreNet;
use corrdepth_host::datasets::open_scene;
use corrdepth_host::export::{
    calibrate, calibration_inputs, export_float, export_q8, layer_errors, CALIB_SCENES, CALIB_SEED,
};
use corrdepth_host::io::{write_all_atomic, write_atomic};
use corrdepth_host::metrics::Metrics;
use corrdepth_host::pipeline::{estimate, outputs, Net};
use corrdepth_host::scene::{scene_dir_name, write_scene};
use corrdepth_host::synth::{generate, SynthConfig};
use corrdepth_host::weights::{spec_by_name, Weights};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "corrdepth",
    version,
    about = "Multi-view depth from all-pairs correlations"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render synthetic scenes (random textured rooms, exact depth) into scene folders.
    Synth {
        /// Output folder; scene N goes to OUT/scene_NNNNNN.
        #[arg(long)]
        out: PathBuf,
        /// Seed of the first scene.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Number of scenes (seeds seed, seed+1, ...).
        #[arg(long, default_value_t = 1)]
        count: u64,
        /// Image width, pixels.
        #[arg(long, default_value_t = 160)]
        width: usize,
        /// Image height, pixels.
        #[arg(long, default_value_t = 128)]
        height: usize,
        /// Source views per scene.
        #[arg(long, default_value_t = 4)]
        sources: usize,
        /// Colour rays per pixel along each axis (anti-aliasing).
        #[arg(long, default_value_t = 3)]
        supersample: usize,
        /// Replace scene folders that already exist.
        #[arg(long)]
        force: bool,
    },
    /// Import a real RGB-D sequence in its native layout: writes OUT/manifest.json
    /// pointing at the original files (no copies), with tuples chosen from the poses.
    Import {
        /// `7scenes`, `tum`, `scannet` or `redwood` (also ICL-NUIM / Open3D).
        #[arg(long)]
        format: String,
        /// The dataset folder.
        src: PathBuf,
        /// Output scene folder (its manifest.json is written).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        select: SelectionArgs,
    },
    /// Parameters and multiply-accumulates per stage of a spec.
    Info {
        /// `tiny` or `paper`.
        #[arg(long, default_value = "tiny")]
        spec: String,
        /// List every layer with its tensor name and shape.
        #[arg(long)]
        layers: bool,
    },
    /// Estimate the depth of a scene's reference view; writes depth.png (16-bit mm),
    /// depth_color.png, points.ply and, with ground truth, metrics.json.
    Estimate {
        /// Scene folder (with manifest.json).
        #[arg(long)]
        scene: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        net: WeightArgs,
        #[command(flatten)]
        backend: BackendArgs,
        /// Which tuple of the manifest.
        #[arg(long, default_value_t = 0)]
        tuple: usize,
    },
    /// Train the float reference on synthetic scenes generated on the fly. Writes
    /// weights.safetensors, optim.safetensors, log.csv, val.csv and curve.png into OUT.
    Train {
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
    },
    /// Evaluate on every scene folder under a directory: a table of the metrics.
    Eval {
        /// Folder holding scene folders (each with manifest.json).
        #[arg(long)]
        scenes: PathBuf,
        #[command(flatten)]
        net: WeightArgs,
        #[command(flatten)]
        backend: BackendArgs,
        /// Also write the per-scene and mean metrics as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Compare instead of evaluating one backend: the float reference, the core
        /// at f16 and q8, and the triangulated-init and median-constant baselines on
        /// the same tuples; prints a Markdown table and writes table.md,
        /// metrics.json and iterations.png (error per refinement iteration) to OUT.
        #[arg(long, value_name = "OUT")]
        compare: Option<PathBuf>,
        /// With --compare: the constant baseline is the median depth of this scene's
        /// frames (a real data set's training split) instead of synthetic training scenes.
        #[arg(long)]
        median_scene: Option<PathBuf>,
        /// With --compare: the plane sweep's prior depth range, metres (A..B).
        #[arg(long, default_value = "0.5..8")]
        sweep_range: String,
    },
    /// Export float weights to the core's weights file (f32, f16, or q8 with
    /// calibration on synthetic scenes); prints the per-layer scale and error.
    Export {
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
    },
    /// Run the float reference on the fixture scenes and write every stage's
    /// tensors (HWC, .npy) for the core's golden tests.
    Golden {
        #[command(flatten)]
        net: WeightArgs,
        /// Folder of scene folders to run on (tuple 0 of each).
        #[arg(long, default_value = "fixtures/scenes")]
        scenes: PathBuf,
        /// Output folder; scene S goes to OUT/S.
        #[arg(long, default_value = "fixtures/golden")]
        out: PathBuf,
        /// A q8 core weights file: also write input.bin and the digest of its
        /// depth, which the cross-target tests reproduce.
        #[arg(long)]
        core_weights: Option<PathBuf>,
    },
    /// Measure and write the generated sections of BENCHMARKS.md: the example
    /// firmware under QEMU with -icount (instructions per stage and per MAC on each
    /// board, ELF sizes, peak stack) and, with --host, the tiny host timings with 1
    /// and 2 candle threads. Run from the repository root; needs qemu-system-arm
    /// and the thumbv7em-none-eabihf target. About 4 minutes per board.
    Benchmarks {
        /// The Markdown file whose marked sections are replaced.
        #[arg(long, default_value = "BENCHMARKS.md")]
        out: PathBuf,
        /// Boards to run (an386 = Cortex-M4F, an500 = Cortex-M7).
        #[arg(long, value_delimiter = ',', default_value = "an386,an500")]
        boards: Vec<String>,
        /// Also time the host (`corrdepth bench` with 1 and 2 candle threads).
        #[arg(long)]
        host: bool,
        /// Also write the first board's sizes to firmware/expected-size.txt.
        #[arg(long)]
        update_expected_size: bool,
        /// QEMU time limit per board, seconds.
        #[arg(long, default_value_t = 1800)]
        timeout: u64,
    },
    /// Time the float reference and the core's three precisions on one scene and
    /// print a side-by-side table (set RAYON_NUM_THREADS to fix candle's threads;
    /// the core runs on one thread). Quick numbers; the criterion benches are the
    /// reference measurements.
    Bench {
        /// Scene folder.
        #[arg(long, default_value = "fixtures/scenes/scene_000042")]
        scene: PathBuf,
        #[command(flatten)]
        net: WeightArgs,
        /// Timed runs per backend (the median is reported).
        #[arg(long, default_value_t = 5)]
        runs: usize,
        /// Calibration scenes for the q8 export.
        #[arg(long, default_value_t = corrdepth_host::export::CALIB_SCENES)]
        calib_scenes: usize,
    },
}

/// Which network runs an estimate.
#[derive(clap::Args)]
struct BackendArgs {
    /// `core` (the no_std engine) or `reference` (the candle float network).
    #[arg(long, default_value = "core")]
    backend: String,
    /// Core precision (`f32`, `f16`, `q8`) when the core weights are exported from
    /// --weights on the fly.
    #[arg(long, default_value = "q8")]
    precision: String,
    /// A core weights file from `corrdepth export` (its precision is used).
    #[arg(long)]
    core_weights: Option<PathBuf>,
}

/// What `corrdepth train` trains and validates on besides synthetic scenes
/// (`corrdepth_host::training_data`).
#[derive(clap::Args, Clone, Default)]
struct MixArgs {
    /// A real training scene (imported manifest or dataset folder); repeat for several.
    #[arg(long)]
    real: Vec<PathBuf>,
    /// Fraction of examples drawn from the --real scenes.
    #[arg(long, default_value_t = 0.5)]
    real_ratio: f64,
    /// Camera effects (exposure, vignetting, blur, noise) on the synthetic images.
    #[arg(long)]
    sensor_effects: bool,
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
    /// Make every example of this call before training starts, so the logged rate
    /// is the training step alone (timing; use with a short --until).
    #[arg(long)]
    pregenerate: bool,
}

impl MixArgs {
    /// The part of the run string these options add (empty when all are default).
    fn run_string(&self) -> String {
        let mut s = String::new();
        if let Some(i) = &self.init {
            s += &format!(" init={}", i.display());
        }
        if !self.real.is_empty() {
            let names: Vec<String> = self.real.iter().map(|p| p.display().to_string()).collect();
            s += &format!(" real={} ratio={}", names.join(","), self.real_ratio);
        }
        if self.sensor_effects {
            s += " sensor_effects";
        }
        if self.photo_textures {
            let dirs: Vec<String> = self
                .texture_dir
                .iter()
                .map(|p| p.display().to_string())
                .collect();
            s += &format!(" photo_textures={}", dirs.join(","));
        }
        if self.backend.bf16 {
            // Arithmetic changes the run; the backend alone (f32) does not.
            s += " bf16";
        }
        s
    }

    /// The same options as command-line flags (for the weights' note).
    fn flags(&self) -> String {
        let mut s = String::new();
        if let Some(i) = &self.init {
            s += &format!(" --init {}", i.display());
        }
        for r in &self.real {
            s += &format!(" --real {}", r.display());
        }
        if !self.real.is_empty() {
            s += &format!(" --real-ratio {}", self.real_ratio);
        }
        if self.sensor_effects {
            s += " --sensor-effects";
        }
        if self.photo_textures {
            s += " --photo-textures";
        }
        for d in &self.texture_dir {
            s += &format!(" --texture-dir {}", d.display());
        }
        if self.backend.backend != "candle" {
            s += &format!(" --backend {}", self.backend.backend);
        }
        if self.backend.bf16 {
            s += " --bf16";
        }
        s
    }
}

/// What computes a training step's gradients and applies the update.
enum Stepper {
    /// The candle reference (the run state is `w` and `opt` themselves).
    Candle,
    /// libtorch; `w` and `opt` are brought up to date by [`Stepper::sync`].
    #[cfg(feature = "torch")]
    Torch(Box<corrdepth_host::torch::TorchTrainer>),
}

impl Stepper {
    fn new(
        b: &TrainBackendArgs,
        w: &Weights,
        opt: &corrdepth_host::train::AdamW,
    ) -> Result<Stepper> {
        match b.backend.as_str() {
            "candle" => {
                anyhow::ensure!(!b.bf16 && b.device == "cpu", "--bf16 and --device need --backend torch");
                let _ = (w, opt);
                Ok(Stepper::Candle)
            }
            #[cfg(feature = "torch")]
            "torch" => {
                use corrdepth_host::torch::{parse_device, Precision, TorchTrainer};
                let p = if b.bf16 { Precision::Bf16 } else { Precision::F32 };
                Ok(Stepper::Torch(Box::new(TorchTrainer::new(w, opt, parse_device(&b.device)?, p)?)))
            }
            #[cfg(not(feature = "torch"))]
            "torch" => bail!("this corrdepth was built without libtorch: build with `--features torch` (see scripts/torch-env)"),
            o => bail!("--backend must be `candle` or `torch`, got `{o}`"),
        }
    }

    /// Makes `w` and `opt` hold the run's current state.
    fn sync(&self, w: &Weights, opt: &mut corrdepth_host::train::AdamW) -> Result<()> {
        match self {
            Stepper::Candle => {
                let _ = (w, opt);
                Ok(())
            }
            #[cfg(feature = "torch")]
            Stepper::Torch(t) => t.sync(w, opt),
        }
    }
}

/// Which implementation trains.
#[derive(clap::Args, Clone)]
struct TrainBackendArgs {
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

/// How tuples are chosen from a sequence's poses (`corrdepth_host::datasets::tuples`).
#[derive(clap::Args)]
struct SelectionArgs {
    /// Inclusive frame range A..B (positions in capture order) for references and
    /// sources, e.g. a split.
    #[arg(long)]
    frames: Option<String>,
    /// A reference every N frames, from the first of the range.
    #[arg(long, default_value_t = 10)]
    every: usize,
    /// Fixed sources, this many frames before the reference (comma-separated, e.g.
    /// 10,20); the pose thresholds below are then not used.
    #[arg(long, value_delimiter = ',')]
    back: Vec<usize>,
    /// Baseline range reference-source, metres (A..B).
    #[arg(long, default_value = "0.05..0.5")]
    baseline: String,
    /// Largest rotation reference-source, degrees.
    #[arg(long, default_value_t = 20.0)]
    max_rotation: f64,
    /// `earlier` (online: sources before the reference) or `both`.
    #[arg(long, default_value = "earlier")]
    sides: String,
    /// Sources per tuple (pose-based selection).
    #[arg(long, default_value_t = 2)]
    sources: usize,
    /// Fill tuples with fewer sources by repeating the last one (e.g. a stereo
    /// pair for the two-source tiny network).
    #[arg(long)]
    repeat_sources: bool,
}

impl SelectionArgs {
    fn selection(&self) -> Result<corrdepth_host::datasets::Selection> {
        use corrdepth_host::datasets::tuples::{parse_float_range, parse_range};
        use corrdepth_host::datasets::{Selection, Sides};
        Ok(Selection {
            frames: self.frames.as_deref().map(parse_range).transpose()?,
            every: self.every,
            back: self.back.clone(),
            baseline: parse_float_range(&self.baseline)?,
            max_rotation: self.max_rotation,
            sides: match self.sides.as_str() {
                "earlier" => Sides::Earlier,
                "both" => Sides::Both,
                o => bail!("--sides must be `earlier` or `both`, got `{o}`"),
            },
            sources: self.sources,
            repeat_sources: self.repeat_sources,
        })
    }
}

/// The shipped float weights, used when --weights is not given.
const SHIPPED: &str = "fixtures/weights/tiny.safetensors";

/// Which weights a command runs with.
#[derive(clap::Args)]
struct WeightArgs {
    /// Weights (safetensors). Default: fixtures/weights/tiny.safetensors when it
    /// exists (and --spec is tiny), else random weights of --spec (untrained!).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Spec of random weights when --weights is not given.
    #[arg(long, default_value = "tiny")]
    spec: String,
    /// Seed of random weights when --weights is not given.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

fn load_weights(a: &WeightArgs) -> Result<Weights> {
    let w = match &a.weights {
        Some(p) => Weights::load(p)?,
        None if a.spec == "tiny" && Path::new(SHIPPED).is_file() => {
            Weights::load(Path::new(SHIPPED))?
        }
        None => Weights::init(&spec_by_name(&a.spec)?, a.seed)?,
    };
    Ok(w)
}

/// The shipped core file for `precision` when the shipped float weights are in use.
fn shipped_core(a: &WeightArgs, precision: &str) -> Option<PathBuf> {
    if a.weights.is_some() || a.spec != "tiny" || !Path::new(SHIPPED).is_file() {
        return None;
    }
    let p = PathBuf::from(format!("fixtures/weights/tiny-{precision}.cdw"));
    p.is_file().then_some(p)
}

/// The loud warning for untrained weights, printed once the command has succeeded
/// (so that a failing command prints exactly one line).
fn warn_untrained(w: &Weights) {
    if !w.trained {
        eprintln!(
            "WARNING: these weights are UNTRAINED ({}); the depth is not meaningful.",
            w.note
        );
    }
}

fn spinner(what: &str) -> ProgressBar {
    let pb = ProgressBar::new_spinner();
    pb.set_message(what.to_string());
    pb.enable_steady_tick(Duration::from_millis(120));
    pb
}

fn info(spec: &Spec, name: &str, list: bool) {
    let ls = layers(spec);
    println!(
        "spec `{name}`: {}x{} input, {} source views, {} flow + {} depth iterations, {:?} GRU",
        spec.width, spec.height, spec.views, spec.flow_iters, spec.depth_iters, spec.gru
    );
    println!(
        "{:<8} {:>12} {:>16}",
        "stage", "parameters", "MACs/inference"
    );
    let mut stages: Vec<&str> = Vec::new();
    for l in ls.iter() {
        if !stages.contains(&l.stage()) {
            stages.push(l.stage());
        }
    }
    for st in &stages {
        let p: u64 = ls
            .iter()
            .filter(|l| l.stage() == *st)
            .map(|l| l.params())
            .sum();
        let m: u64 = ls
            .iter()
            .filter(|l| l.stage() == *st)
            .map(|l| l.macs(spec))
            .sum();
        println!("{st:<8} {p:>12} {m:>16}");
    }
    println!("{:<8} {:>12} {:>16}", "corr", 0, corr_macs(spec));
    println!(
        "{:<8} {:>12} {:>16}",
        "total",
        param_count(spec),
        conv_macs(spec) + corr_macs(spec)
    );
    println!("core arena (Engine::arena_len) and weights file per precision:");
    for p in [Precision::F32, Precision::F16, Precision::Q8] {
        let wbytes = match p {
            Precision::F32 => 4 * param_count(spec),
            Precision::F16 => 2 * param_count(spec),
            Precision::Q8 => param_count(spec),
        };
        println!(
            "  {:<4} arena {:>12} bytes   weights about {:>10} bytes (+ table and, for q8, per-channel parameters)",
            p.name(),
            corrdepth_core::Engine::arena_len(spec, p),
            wbytes
        );
    }
    if list {
        println!();
        for l in ls.iter() {
            println!(
                "{:<22} weight [{}, {}, {}, {}] stride {} at 1/{} runs {:?}",
                l.name, l.cout, l.cin, l.kh, l.kw, l.stride, l.out_div, l.runs
            );
        }
    }
}

fn print_row(name: &str, m: &Metrics) {
    println!(
        "{name:<28} {:>8.4} {:>8.4} {:>8.4} {:>8.4} {:>7.2} {:>7.2} {:>7.2}",
        m.abs_rel,
        m.abs,
        m.sq_rel,
        m.rmse,
        100.0 * m.delta1,
        100.0 * m.delta2,
        100.0 * m.delta3
    );
}

#[allow(clippy::too_many_arguments)]
fn train_cmd(
    out: &Path,
    steps: u64,
    batch: u64,
    spec: &str,
    seed: u64,
    lr: f64,
    warmup: u64,
    val_every: u64,
    val_scenes: u64,
    resume: bool,
    until: Option<u64>,
    mix: &MixArgs,
) -> Result<()> {
    use corrdepth_host::train::{
        batch_gradients, eval_example, learning_rate, validate, AdamW, VAL_SEEDS,
    };
    use corrdepth_host::training_data::{DataMix, RealSet};
    use std::io::Write;
    let wpath = out.join("weights.safetensors");
    let (log_path, val_path) = (out.join("log.csv"), out.join("val.csv"));
    let spec_v = spec_by_name(spec)?;
    // The arguments that define the run; a resumed run must be given the same.
    if batch == 0 {
        bail!("--batch must be at least 1");
    }
    let mut run = format!("spec={spec} seed={seed} lr={lr} warmup={warmup} steps={steps}");
    if batch != 1 {
        // Only a batched run records it, so single-example checkpoints keep their
        // original run string.
        run += &format!(" batch={batch}");
    }
    run += &mix.run_string();
    anyhow::ensure!(
        (0.0..=1.0).contains(&mix.real_ratio),
        "--real-ratio must be in 0..=1"
    );
    for orphan in corrdepth_host::checkpoint::remove_orphans(out)? {
        println!(
            "removed {} (left by an interrupted write)",
            orphan.display()
        );
    }
    let (mut w, mut opt) = if resume {
        let (w, o, stored) = corrdepth_host::checkpoint::read(out)?;
        if w.spec != spec_v {
            bail!("{} holds another spec than `{spec}`", out.display());
        }
        if let Some(stored) = stored {
            // The schedule's length, the batch and bf16 may change on resume (the learning
            // rate then follows the new total from the checkpoint's step on); every
            // other argument must match.
            let fixed = |r: &str| {
                r.split(' ')
                    .filter(|a| {
                        !a.starts_with("steps=") && !a.starts_with("batch=") && *a != "bf16"
                    })
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            if fixed(&stored) != fixed(&run) {
                bail!("--resume with other arguments than the run was started with: it has `{stored}`, this call `{run}`");
            }
            if stored != run {
                println!("schedule changed on resume: `{stored}` -> `{run}`");
            }
        }
        (w, o)
    } else {
        if wpath.exists() || out.join(corrdepth_host::checkpoint::FILE).exists() {
            bail!(
                "{} exists: pass --resume to continue that run, or choose another --out",
                wpath.display()
            );
        }
        let w = match &mix.init {
            Some(p) => Weights::load(p)?,
            None => Weights::init(&spec_v, seed)?,
        };
        if w.spec != spec_v {
            bail!("--init weights hold another spec than `{spec}`");
        }
        let o = AdamW::new(&w)?;
        (w, o)
    };
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let s = w.spec;
    let (ww, hh, views) = (s.width as usize, s.height as usize, s.views as usize);
    let start = opt.t;
    if start >= steps {
        println!("the run is already at step {start} of {steps}");
        return Ok(());
    }
    // Keep the logs consistent with the checkpoint: drop rows past it.
    for (p, header) in [
        (&log_path, "step,loss,flow_loss,depth_loss,lr,seconds"),
        (&val_path, VAL_HEADER),
        (&out.join("val-real.csv"), VAL_HEADER),
    ] {
        let kept: Vec<String> = std::fs::read_to_string(p)
            .unwrap_or_default()
            .lines()
            .skip(1)
            .filter(|l| row_step(l).is_some_and(|st| st <= start))
            .map(str::to_string)
            .collect();
        let mut text = String::from(header) + "\n";
        for l in kept {
            text += &(l + "\n");
        }
        write_atomic(p, text.as_bytes())?;
    }
    let cfg = SynthConfig {
        width: ww,
        height: hh,
        sources: views,
        supersample: 2,
    };
    let val: Vec<_> = (0..val_scenes)
        .map(|i| eval_example(&generate(&cfg, VAL_SEEDS + i), views))
        .collect();
    let mut val_real = Vec::new();
    for p in &mix.val_real {
        val_real.extend(RealSet::open(p)?.eval_examples(views, ww, hh)?);
    }
    let val_real_path = out.join("val-real.csv");
    let real: Vec<RealSet> = mix
        .real
        .iter()
        .map(|p| RealSet::open(p))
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
    let data = DataMix {
        width: ww,
        height: hh,
        views,
        seed,
        ratio: mix.real_ratio,
        real,
        sensor_effects: mix.sensor_effects,
        textures,
    };
    // Example `step * batch + j` is the j-th of step `step`: with batch 1 the
    // example of step `step`, and a batch raised on resume never repeats one.
    let stop = until.map_or(steps, |u| u.min(steps));
    let rx = if mix.pregenerate {
        // Every example of this call is made before the clock starts: the rate then
        // measures the training step alone (scripts/train-speed).
        let sp = spinner("generating this call's examples first (--pregenerate)");
        let range = start * batch..stop.max(start) * batch;
        let (tx, rx) = std::sync::mpsc::sync_channel(range.clone().count() + 1);
        for i in range {
            tx.send(data.example(i))?;
        }
        sp.finish_and_clear();
        rx
    } else {
        let (tx, rx) = std::sync::mpsc::sync_channel(3 * batch as usize);
        std::thread::spawn(move || {
            for i in start * batch..steps * batch {
                if tx.send(data.example(i)).is_err() {
                    break;
                }
            }
        });
        rx
    };
    let batch_arg = if batch == 1 {
        String::new()
    } else {
        format!(" --batch {batch}")
    };
    let pb = ProgressBar::new(steps);
    pb.set_style(
        ProgressStyle::with_template("train [{bar:30}] {pos}/{len} {msg} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_position(start);
    let mut stepper = Stepper::new(&mix.backend, &w, &opt)?;
    let t0 = std::time::Instant::now();
    let mut log = std::fs::OpenOptions::new().append(true).open(&log_path)?;
    let mut avg = None::<f64>;
    if stop <= start {
        bail!("--until {stop} is not past the run's step {start}");
    }
    pb.set_length(stop);
    for step in start..stop {
        let exs = (0..batch)
            .map(|_| rx.recv().context("the data thread stopped")?)
            .collect::<Result<Vec<_>>>()?;
        let rate = learning_rate(lr, step, warmup, steps);
        let (fl, dl, applied) = match &mut stepper {
            Stepper::Candle => {
                let (fl, dl, grads) = batch_gradients(&w, &exs, ww, hh)?;
                let applied = match grads {
                    Some(g) => opt.step(&w, &g, rate)?,
                    None => false,
                };
                (fl, dl, applied)
            }
            #[cfg(feature = "torch")]
            Stepper::Torch(t) => {
                let (fl, dl, grads) = t.gradients(&exs)?;
                let applied = match grads {
                    Some(g) => t.step(&g, rate)?,
                    None => false,
                };
                if !applied && !(fl + dl).is_finite() {
                    t.t += 1;
                }
                (fl, dl, applied)
            }
        };
        let lv = (fl + dl) as f64;
        if applied {
            avg = Some(avg.map_or(lv, |a| 0.98 * a + 0.02 * lv));
            let secs = t0.elapsed().as_secs_f64();
            writeln!(
                log,
                "{},{lv:.6},{fl:.6},{dl:.6},{rate:.3e},{secs:.1}",
                step + 1
            )?;
            let done = (step + 1 - start) as f64;
            let rate = done / secs.max(1e-9);
            pb.set_message(if batch == 1 {
                format!("loss {:.3} | {rate:.2} steps/s", avg.unwrap_or(lv))
            } else {
                format!(
                    "loss {:.3} | {rate:.2} steps/s, {:.2} examples/s",
                    avg.unwrap_or(lv),
                    rate * batch as f64
                )
            });
        } else {
            if !lv.is_finite() {
                opt.t += 1;
            }
            pb.println(format!(
                "step {}: non-finite loss or gradient, update skipped",
                step + 1
            ));
        }
        pb.inc(1);
        if (step + 1) % val_every == 0 || step + 1 == steps {
            stepper.sync(&w, &mut opt)?;
            w.trained = true;
            w.note = format!("corrdepth train --spec {spec} --seed {seed} --lr {lr} --warmup {warmup} --steps {steps}{batch_arg}{}: step {}", mix.flags(), step + 1);
            if !val_real.is_empty() {
                validate_real(&w, &val_real, step + 1, &val_real_path, out)?;
            }
            let (m, iters) = validate(&w, &val)?;
            let it: Vec<String> = iters.iter().map(|m| format!("{:.4}", m.abs_rel)).collect();
            let row = val_row(step + 1, &m, &it);
            let mut text = std::fs::read_to_string(&val_path).unwrap_or_default();
            text += &row;
            write_atomic(&val_path, text.as_bytes())?;
            // Weights and optimiser state change together (one commit point).
            corrdepth_host::checkpoint::write(out, &w, &opt, &run)?;
            draw_curve(out)?;
            pb.println(format!(
                "step {}: val AbsRel {:.4} d<1.25 {:.1}% (per iteration {})",
                step + 1,
                m.abs_rel,
                100.0 * m.delta1,
                it.join(" ")
            ));
        }
    }
    pb.finish_and_clear();
    if stop < steps && stop > start && !stop.is_multiple_of(val_every) {
        // Stopped early by --until: checkpoint here (no validation).
        stepper.sync(&w, &mut opt)?;
        w.trained = true;
        w.note = format!("corrdepth train --spec {spec} --seed {seed} --lr {lr} --warmup {warmup} --steps {steps}{batch_arg}{}: step {stop}", mix.flags());
        corrdepth_host::checkpoint::write(out, &w, &opt, &run)?;
        draw_curve(out)?;
    }
    println!(
        "trained to step {stop} of {steps}; weights in {}",
        wpath.display()
    );
    Ok(())
}

/// The photo-texture bank of `--photo-textures` (see `training_data`).
fn photo_bank(
    real: &[corrdepth_host::training_data::RealSet],
    dirs: &[PathBuf],
) -> Result<Option<corrdepth_host::synth::TextureBank>> {
    use corrdepth_host::training_data::MAX_TEXTURES;
    let total: usize = real.iter().map(|r| r.len()).sum();
    let step = total.div_ceil(MAX_TEXTURES).max(1);
    let mut paths: Vec<PathBuf> = real.iter().flat_map(|r| r.reference_images(step)).collect();
    for d in dirs {
        let mut found: Vec<PathBuf> = std::fs::read_dir(d)
            .with_context(|| format!("cannot list --texture-dir {}", d.display()))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg")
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
    let sp = spinner(&format!("loading {} photo textures", paths.len()));
    let bank = corrdepth_host::synth::TextureBank::from_images(&paths, 320)?;
    sp.finish_and_clear();
    println!("photo textures: {} photographs", bank.len());
    Ok(Some(bank))
}

/// The header of val.csv and val-real.csv.
const VAL_HEADER: &str = "step,abs_rel,abs,sq_rel,rmse,delta1,delta2,delta3,iter_abs_rel";

/// The step (first column) of a log.csv / val.csv row.
fn row_step(line: &str) -> Option<u64> {
    line.split(',').next()?.parse().ok()
}

/// A row of val.csv / val-real.csv: step, the metrics, the per-iteration AbsRel.
fn val_row(step: u64, m: &Metrics, iterations: &[String]) -> String {
    format!(
        "{step},{:.5},{:.5},{:.5},{:.5},{:.4},{:.4},{:.4},{}\n",
        m.abs_rel,
        m.abs,
        m.sq_rel,
        m.rmse,
        m.delta1,
        m.delta2,
        m.delta3,
        iterations.join(";")
    )
}

/// Validation on the real validation tuples: a row of val-real.csv, and
/// best.safetensors (+ best.txt) when the mean AbsRel is the lowest so far.
fn validate_real(
    w: &Weights,
    examples: &[corrdepth_host::train::Example],
    step: u64,
    csv: &Path,
    out: &Path,
) -> Result<()> {
    let (m, iters) = corrdepth_host::train::validate(w, examples)?;
    let it: Vec<String> = iters.iter().map(|m| format!("{:.4}", m.abs_rel)).collect();
    let mut text = std::fs::read_to_string(csv).unwrap_or_else(|_| format!("{VAL_HEADER}\n"));
    let best_before = text
        .lines()
        .skip(1)
        .filter(|l| row_step(l).is_some_and(|s| s < step))
        .filter_map(|l| l.split(',').nth(1).and_then(|v| v.parse::<f64>().ok()))
        .fold(f64::INFINITY, f64::min);
    text += &val_row(step, &m, &it);
    write_atomic(csv, text.as_bytes())?;
    println!(
        "step {step}: real val AbsRel {:.4} d<1.25 {:.1}% ({} tuples)",
        m.abs_rel,
        100.0 * m.delta1,
        examples.len()
    );
    if m.abs_rel < best_before {
        write_all_atomic(&[
            (out.join("best.safetensors"), &w.to_bytes()?[..]),
            (
                out.join("best.txt"),
                format!("step {step}: real validation AbsRel {:.5}\n", m.abs_rel).as_bytes(),
            ),
        ])?;
    }
    Ok(())
}

/// The loss column of a training log: step -> loss.
fn read_losses(p: &Path) -> Result<std::collections::BTreeMap<u64, f64>> {
    let text =
        std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
    Ok(text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let mut f = l.split(',');
            Some((f.next()?.parse().ok()?, f.next()?.parse().ok()?))
        })
        .collect())
}

/// `train --compare-log`: this run's losses against a logged run's, at the common
/// steps. Fails above 5 % (relative) at any step: bit-identical on the machine that
/// logged the run; on other CPUs candle's gemm sums in another order and the curves
/// drift apart slowly, well within that at a few hundred steps.
fn compare_logs(mine: &Path, logged: &Path) -> Result<()> {
    let (a, b) = (read_losses(mine)?, read_losses(logged)?);
    let common: Vec<u64> = a.keys().filter(|k| b.contains_key(k)).copied().collect();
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
    let n = common.len();
    for (i, st) in common.iter().enumerate() {
        let (x, y) = (a[st], b[st]);
        let rel = (x - y).abs() / y.abs().max(1e-12);
        if rel > worst.1 {
            worst = (*st, rel);
        }
        if i < 5 || i + 1 == n || st % 50 == 0 {
            println!("{st:>6} {x:>12.6} {y:>12.6} {rel:>10.2e}");
        }
    }
    println!(
        "{n} common steps; largest relative difference {:.2e} at step {}",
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
    let read = |p: &Path, col: usize| -> Vec<(f64, f64)> {
        std::fs::read_to_string(p)
            .unwrap_or_default()
            .lines()
            .skip(1)
            .filter_map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                Some((f.first()?.parse().ok()?, f.get(col)?.parse().ok()?))
            })
            .collect()
    };
    let raw = read(&out.join("log.csv"), 1);
    let mut smooth = Vec::with_capacity(raw.len());
    let mut a = None::<f64>;
    for (x, y) in raw {
        let v = a.map_or(y, |a| 0.98 * a + 0.02 * y);
        a = Some(v);
        smooth.push((x, v));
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
    let pic = Picture::row(&[&left, &right], 8);
    write_atomic(
        &out.join("curve.png"),
        &corrdepth_host::io::png_rgb8(pic.width, pic.height, &pic.rgb)?,
    )
}

/// `corrdepth eval --compare`: see [`corrdepth_host::accuracy`].
fn compare_cmd(
    w: &Weights,
    net: &WeightArgs,
    dirs: &[PathBuf],
    out: &Path,
    median_scene: Option<&Path>,
    sweep: &corrdepth_host::plane_sweep::SweepConfig,
) -> Result<()> {
    use corrdepth_host::accuracy::{
        compare, markdown, median_scene_depth, median_training_depth, write_report, Contender,
        MEDIAN_SCENES,
    };
    let mut contenders = vec![Contender::Reference(w)];
    for p in ["f16", "q8"] {
        let bytes = match shipped_core(net, p) {
            Some(f) => std::fs::read(&f)
                .with_context(|| format!("cannot read core weights {}", f.display()))?,
            None => export_bytes(w, parse_precision(p)?, CALIB_SCENES)?,
        };
        contenders.push(Contender::Core(format!("core {p}"), CoreNet::new(&bytes)?));
    }
    let sp = spinner("median depth of the training data");
    let (ww, hh) = (w.spec.width as usize, w.spec.height as usize);
    let median = match median_scene {
        Some(s) => median_scene_depth(s, ww, hh)?,
        None => median_training_depth(ww, hh, MEDIAN_SCENES),
    };
    sp.finish_and_clear();
    let mut total = 0u64;
    for d in dirs {
        total += open_scene(d)?.0.tuples.len() as u64;
    }
    let pb = bar(total, "comparing");
    let rows = compare(dirs, &mut contenders, median, sweep, || pb.inc(1))?;
    pb.finish_and_clear();
    print!("{}", markdown(&rows));
    write_report(out, &rows, &w.note)?;
    println!(
        "wrote table.md, metrics.json and iterations.png to {}",
        out.display()
    );
    warn_untrained(w);
    Ok(())
}

/// `corrdepth benchmarks`: see the command's help.
fn benchmarks_cmd(
    out: &Path,
    boards: &[String],
    host: bool,
    update_expected: bool,
    timeout: u64,
) -> Result<()> {
    use corrdepth_host::report::{
        elf_sizes, instructions_markdown, parse_firmware, replace_section, sizes_markdown,
    };
    use std::process::Command;
    let doc = std::fs::read_to_string(out).with_context(|| {
        format!(
            "cannot read {} (run from the repository root)",
            out.display()
        )
    })?;
    anyhow::ensure!(
        Path::new("firmware/Cargo.toml").is_file(),
        "no firmware/Cargo.toml here: run from the repository root"
    );
    if update_expected && !boards.iter().any(|b| b == "an386") {
        bail!("--update-expected-size needs the an386 board among --boards");
    }
    let mut runs = Vec::new();
    let mut sizes = Vec::new();
    for b in boards.iter().filter(|b| !b.is_empty()) {
        let cpu = match b.as_str() {
            "an386" => "cortex-m4",
            "an500" => "cortex-m7",
            _ => bail!("unknown board `{b}` (an386 or an500)"),
        };
        let sp = spinner(&format!("building the firmware for mps2-{b}"));
        let st = Command::new("cargo")
            .args([
                "build",
                "--release",
                "-q",
                "--no-default-features",
                "--features",
                b,
            ])
            .current_dir("firmware")
            .status()
            .context("cannot run cargo")?;
        sp.finish_and_clear();
        anyhow::ensure!(st.success(), "the firmware build for {b} failed");
        let elf = PathBuf::from(format!("firmware/target/corrdepth-firmware-{b}.elf"));
        std::fs::copy(
            "firmware/target/thumbv7em-none-eabihf/release/corrdepth-firmware",
            &elf,
        )
        .context("cannot copy the firmware ELF")?;
        let (text, data, bss) = elf_sizes(&std::fs::read(&elf)?)?;
        let sp = spinner(&format!(
            "running on QEMU mps2-{b} with -icount (about 4 minutes)"
        ));
        let o = Command::new("timeout")
            .arg(timeout.to_string())
            .arg("qemu-system-arm")
            .args(["-machine", &format!("mps2-{b}"), "-cpu", cpu, "-nographic"])
            .args(["-semihosting-config", "enable=on,target=native"])
            .args(["-icount", "shift=0,sleep=off", "-kernel"])
            .arg(&elf)
            .output()
            .context("cannot run qemu-system-arm (Debian: apt-get install qemu-system-arm)")?;
        sp.finish_and_clear();
        let text_out = String::from_utf8_lossy(&o.stdout).into_owned();
        anyhow::ensure!(
            o.status.success(),
            "QEMU run on {b} failed ({}): {}{}",
            o.status,
            text_out,
            String::from_utf8_lossy(&o.stderr)
        );
        let r = parse_firmware(&text_out)?;
        println!(
            "{}: {} instructions per inference, digest {}, flash {}, RAM {}",
            r.board,
            r.total,
            r.digest,
            text + data,
            data + bss + r.stack
        );
        sizes.push((format!("mps2-{b}"), text, data, bss, r.stack));
        runs.push(r);
    }
    let mut doc = doc;
    if !runs.is_empty() {
        doc = replace_section(&doc, "firmware-instructions", &instructions_markdown(&runs))?;
        let mut sz = String::new();
        for ((board, text, data, bss, _), r) in sizes.iter().zip(&runs) {
            sz += &sizes_markdown(board, *text, *data, *bss, r);
            sz += "\n";
        }
        doc = replace_section(&doc, "firmware-sizes", &sz)?;
    }
    if host {
        let exe = std::env::current_exe().context("cannot find the corrdepth executable")?;
        let mut body = String::new();
        for threads in ["1", "2"] {
            let sp = spinner(&format!("timing the host with {threads} candle thread(s)"));
            let o = Command::new(&exe)
                .args(["bench", "--runs", "5"])
                .env("RAYON_NUM_THREADS", threads)
                .output()
                .context("cannot run corrdepth bench")?;
            sp.finish_and_clear();
            anyhow::ensure!(
                o.status.success(),
                "corrdepth bench failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            body += &format!(
                "`RAYON_NUM_THREADS={threads} corrdepth bench --runs 5`:\n\n```text\n{}```\n\n",
                String::from_utf8_lossy(&o.stdout)
            );
        }
        doc = replace_section(&doc, "host-tiny", &body)?;
    }
    write_atomic(out, doc.as_bytes())?;
    if update_expected {
        // The firmware test checks the Cortex-M4F build against this file.
        let Some((_, text, data, bss, stack)) = sizes.iter().find(|s| s.0 == "mps2-an386") else {
            bail!("--update-expected-size needs the an386 board among --boards");
        };
        let line = format!("text {text} data {data} bss {bss} stack {stack}\n");
        write_atomic(Path::new("firmware/expected-size.txt"), line.as_bytes())?;
        print!("firmware/expected-size.txt: {line}");
    }
    println!("wrote {}", out.display());
    Ok(())
}

/// The scenes under `root`: `root` itself when it is a scene (manifest.json or a
/// dataset layout), else its sub-folders that are.
fn scene_dirs(root: &Path) -> Result<Vec<PathBuf>> {
    use corrdepth_host::datasets::detect;
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .with_context(|| format!("cannot list {}", root.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("manifest.json").is_file() || detect(p).is_some())
        .collect();
    dirs.sort();
    if root.join("manifest.json").is_file() || detect(root).is_some() {
        // The folder is a scene itself (a manifest or a dataset layout).
        dirs = vec![root.to_path_buf()];
    }
    if dirs.is_empty() {
        bail!(
            "no scene folders (with manifest.json) in {}",
            root.display()
        );
    }
    Ok(dirs)
}

fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} {elapsed} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Synth {
            out,
            seed,
            count,
            width,
            height,
            sources,
            supersample,
            force,
        } => {
            anyhow::ensure!(
                width >= 8 && height >= 8,
                "image size {width}x{height} is below 8x8"
            );
            anyhow::ensure!(
                (1..=16).contains(&sources),
                "--sources must be 1..=16, got {sources}"
            );
            anyhow::ensure!(
                (1..=8).contains(&supersample),
                "--supersample must be 1..=8, got {supersample}"
            );
            let cfg = SynthConfig {
                width,
                height,
                sources,
                supersample,
            };
            let pb = bar(count, "rendering");
            for s in seed..seed.checked_add(count).context("seed + count overflows")? {
                let scene = generate(&cfg, s);
                write_scene(&scene, &out.join(scene_dir_name(s)), force)?;
                pb.inc(1);
            }
            pb.finish_and_clear();
            println!("wrote {count} scene(s) to {}", out.display());
            Ok(())
        }
        Command::Import {
            format,
            src,
            out,
            select,
        } => {
            let f: corrdepth_host::datasets::Format = format.parse()?;
            let sel = select.selection()?;
            let m = corrdepth_host::datasets::import(f, &src, &sel)?;
            let text = serde_json::to_string_pretty(&m)? + "\n";
            write_atomic(&out.join("manifest.json"), text.as_bytes())?;
            println!(
                "wrote {} ({} frames, {} tuples: {})",
                out.join("manifest.json").display(),
                m.frames.len(),
                m.tuples.len(),
                sel.describe()
            );
            Ok(())
        }
        Command::Info { spec, layers } => {
            let s = spec_by_name(&spec)?;
            info(&s, &spec, layers);
            Ok(())
        }
        Command::Estimate {
            scene,
            out,
            net,
            tuple,
            backend,
        } => {
            let w = load_weights(&net)?;
            let (m, dir) = open_scene(&scene)?;
            let mut core = make_core(&w, &net, &backend)?;
            let pb = spinner("estimating depth");
            let e = match core.as_mut() {
                Some(c) => estimate(&m, &dir, tuple, &mut Net::Core(c)),
                None => estimate(&m, &dir, tuple, &mut Net::Reference(&w)),
            };
            pb.finish_and_clear();
            let e = e?;
            // Everything is encoded before anything is written; each file is atomic.
            let files = outputs(&e)?;
            let mut list: Vec<(PathBuf, &[u8])> = vec![
                (out.join("depth.png"), &files.depth_png),
                (out.join("depth_color.png"), &files.color_png),
                (out.join("points.ply"), &files.ply),
            ];
            if let Some(j) = &files.metrics_json {
                list.push((out.join("metrics.json"), j.as_bytes()));
            }
            write_all_atomic(&list)?;
            if files.metrics_json.is_none() {
                // A metrics.json of an earlier run would no longer describe these files.
                let _ = std::fs::remove_file(out.join("metrics.json"));
            }
            println!(
                "wrote depth.png, depth_color.png, points.ply{} to {}",
                if files.metrics_json.is_some() {
                    ", metrics.json"
                } else {
                    ""
                },
                out.display()
            );
            if let Some(sm) = &e.metrics {
                println!(
                    "{:<28} {:>8} {:>8} {:>8} {:>8} {:>7} {:>7} {:>7}",
                    "", "AbsRel", "Abs", "SqRel", "RMSE", "d<1.25", "d<1.25^2", "d<1.25^3"
                );
                if let Some(i) = &sm.init_low {
                    print_row("triangulated init (1/8)", i);
                }
                for (k, it) in sm.iterations_low.iter().enumerate() {
                    if let Some(it) = it {
                        print_row(&format!("refinement iter {} (1/8)", k + 1), it);
                    }
                }
                for (k, it) in sm.iterations_full.iter().enumerate() {
                    if let Some(it) = it {
                        print_row(&format!("output after {k} iters (1/1)"), it);
                    }
                }
                print_row("final (full resolution)", &sm.final_depth);
            }
            warn_untrained(&w);
            Ok(())
        }
        Command::Train {
            out,
            steps,
            spec,
            seed,
            lr,
            warmup,
            val_every,
            val_scenes,
            resume,
            until,
            compare_log,
            batch,
            mix,
        } => {
            train_cmd(
                &out,
                steps,
                batch,
                &spec,
                seed,
                lr,
                warmup,
                val_every.max(1),
                val_scenes,
                resume,
                until,
                &mix,
            )?;
            match compare_log {
                Some(p) => compare_logs(&out.join("log.csv"), &p),
                None => Ok(()),
            }
        }
        Command::Eval {
            scenes,
            net,
            backend,
            json,
            compare,
            median_scene,
            sweep_range,
        } => {
            let w = load_weights(&net)?;
            let dirs = scene_dirs(&scenes)?;
            if let Some(out) = compare {
                if backend.backend != "core"
                    || backend.precision != "q8"
                    || backend.core_weights.is_some()
                    || json.is_some()
                {
                    bail!("--compare runs every backend itself: drop --backend, --precision, --core-weights and --json (it writes metrics.json)");
                }
                let (near, far) =
                    corrdepth_host::datasets::tuples::parse_float_range(&sweep_range)?;
                anyhow::ensure!(near > 0.0 && far > near, "--sweep-range needs 0 < A < B");
                let sweep = corrdepth_host::plane_sweep::SweepConfig {
                    near,
                    far,
                    ..Default::default()
                };
                return compare_cmd(&w, &net, &dirs, &out, median_scene.as_deref(), &sweep);
            }
            let mut core = make_core(&w, &net, &backend)?;
            let scenes: Vec<_> = dirs
                .iter()
                .map(|d| open_scene(d).map(|(m, dir)| (d, m, dir)))
                .collect::<Result<_>>()?;
            let total: usize = scenes.iter().map(|s| s.1.tuples.len()).sum();
            let pb = bar(total as u64, "evaluating");
            // One row per tuple: (scene, tuple, reference frame, metrics).
            let mut rows = Vec::new();
            for (d, m, dir) in &scenes {
                let name = d
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                for t in 0..m.tuples.len() {
                    let e = match core.as_mut() {
                        Some(c) => estimate(m, dir, t, &mut Net::Core(c)),
                        None => estimate(m, dir, t, &mut Net::Reference(&w)),
                    }
                    .with_context(|| format!("scene {} tuple {t}", d.display()))?;
                    let mm = e.metrics.with_context(|| {
                        format!(
                            "scene {} tuple {t}: no ground truth for its reference view",
                            d.display()
                        )
                    })?;
                    rows.push((name.clone(), t, m.tuples[t].reference, mm.final_depth));
                    pb.inc(1);
                }
            }
            pb.finish_and_clear();
            println!(
                "{:<28} {:>8} {:>8} {:>8} {:>8} {:>7} {:>7} {:>7}",
                "scene (tuples)",
                "AbsRel",
                "Abs",
                "SqRel",
                "RMSE",
                "d<1.25",
                "d<1.25^2",
                "d<1.25^3"
            );
            for (d, _, _) in &scenes {
                let name = d
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                let ms: Vec<Metrics> = rows.iter().filter(|r| r.0 == name).map(|r| r.3).collect();
                if let Some(mean) = Metrics::mean(&ms) {
                    print_row(&format!("{name} ({})", ms.len()), &mean);
                }
            }
            let all: Vec<Metrics> = rows.iter().map(|r| r.3).collect();
            let mean = Metrics::mean(&all).context("no tuples")?;
            print_row(&format!("mean of {} tuples", rows.len()), &mean);
            if let Some(j) = json {
                let doc = serde_json::json!({
                    "weights": w.note, "trained": w.trained,
                    "tuples": rows.iter().map(|(n, t, r, m)| serde_json::json!({"scene": n, "tuple": t, "reference_frame": r, "metrics": m})).collect::<Vec<_>>(),
                    "mean": mean,
                });
                write_atomic(&j, (serde_json::to_string_pretty(&doc)? + "\n").as_bytes())?;
            }
            warn_untrained(&w);
            Ok(())
        }
        Command::Benchmarks {
            out,
            boards,
            host,
            update_expected_size,
            timeout,
        } => benchmarks_cmd(&out, &boards, host, update_expected_size, timeout),
        Command::Export {
            net,
            precision,
            out,
            calib_scenes,
        } => {
            let w = load_weights(&net)?;
            let p = parse_precision(&precision)?;
            anyhow::ensure!(calib_scenes >= 1, "--calib-scenes must be at least 1");
            let bytes = export_bytes(&w, p, calib_scenes)?;
            if p != Precision::F32 {
                let f32b = export_float(&w, Precision::F32)?;
                let cal = calibration_inputs(&w.spec, 2, CALIB_SEED + 1000);
                let pb = spinner("measuring per-layer error against the core f32 path");
                let errs = layer_errors(&bytes, &f32b, &cal);
                pb.finish_and_clear();
                println!(
                    "{:<22} {:>11} {:>10} {:>11}   (against the core f32 path on 2 held-out calibration scenes)",
                    "tensor", "out scale", "rel RMS", "max |diff|"
                );
                for e in errs? {
                    println!(
                        "{:<22} {:>11.4e} {:>10.5} {:>11.4e}",
                        e.name, e.scale, e.rel_rms, e.max_abs
                    );
                }
            }
            write_atomic(&out, &bytes)?;
            println!(
                "wrote {} ({} bytes, {} precision, spec {}x{})",
                out.display(),
                bytes.len(),
                p.name(),
                w.spec.width,
                w.spec.height
            );
            warn_untrained(&w);
            Ok(())
        }
        Command::Golden {
            net,
            scenes,
            out,
            core_weights,
        } => {
            let w = load_weights(&net)?;
            let q8 = match &core_weights {
                Some(p) => {
                    Some(std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?)
                }
                None => None,
            };
            let dirs = scene_dirs(&scenes)?;
            let pb = bar(dirs.len() as u64, "golden");
            for d in &dirs {
                let name = d
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .context("scene folder name")?;
                let files =
                    corrdepth_host::golden::make(&w, d, net.weights.as_deref(), q8.as_deref())?;
                let list: Vec<(PathBuf, &[u8])> = files
                    .iter()
                    .map(|(n, b)| (out.join(&name).join(n), b.as_slice()))
                    .collect();
                write_all_atomic(&list)?;
                pb.inc(1);
            }
            pb.finish_and_clear();
            println!(
                "wrote golden tensors of {} scene(s) to {}",
                dirs.len(),
                out.display()
            );
            warn_untrained(&w);
            Ok(())
        }
        Command::Bench {
            scene,
            net,
            runs,
            calib_scenes,
        } => {
            let w = load_weights(&net)?;
            anyhow::ensure!(runs >= 1, "--runs must be at least 1");
            anyhow::ensure!(calib_scenes >= 1, "--calib-scenes must be at least 1");
            corrdepth_host::golden::bench(&w, &scene, runs, calib_scenes)?;
            warn_untrained(&w);
            Ok(())
        }
    }
}

fn parse_precision(p: &str) -> Result<Precision> {
    Ok(match p {
        "f32" => Precision::F32,
        "f16" => Precision::F16,
        "q8" => Precision::Q8,
        _ => bail!("unknown precision `{p}` (f32, f16 or q8)"),
    })
}

/// A core weights file for `w` at `p`, with a progress bar for q8 calibration.
fn export_bytes(w: &Weights, p: Precision, calib_scenes: usize) -> Result<Vec<u8>> {
    match p {
        Precision::F32 | Precision::F16 => export_float(w, p),
        Precision::Q8 => {
            let f32b = export_float(w, Precision::F32)?;
            let pb = bar(calib_scenes as u64, "calibrating q8");
            let inputs = calibration_inputs(&w.spec, calib_scenes, CALIB_SEED);
            let am = calibrate(&f32b, &inputs, || pb.inc(1))?;
            pb.finish_and_clear();
            export_q8(w, &am)
        }
    }
}

/// The core network a command asked for (`None` for the reference backend).
fn make_core(w: &Weights, wa: &WeightArgs, a: &BackendArgs) -> Result<Option<CoreNet>> {
    match a.backend.as_str() {
        "reference" => Ok(None),
        "core" => {
            let file = a
                .core_weights
                .clone()
                .or_else(|| shipped_core(wa, &a.precision));
            let bytes = match &file {
                Some(p) => std::fs::read(p)
                    .with_context(|| format!("cannot read core weights {}", p.display()))?,
                None => export_bytes(w, parse_precision(&a.precision)?, CALIB_SCENES)?,
            };
            Ok(Some(CoreNet::new(&bytes)?))
        }
        b => bail!("unknown backend `{b}` (core or reference)"),
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(
                e.kind(),
                ErrorKind::DisplayHelp
                    | ErrorKind::DisplayVersion
                    | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
            ) {
                let _ = e.print();
                return ExitCode::SUCCESS;
            }
            // clap's first line, e.g. "error: unexpected argument '--x' found".
            let text = e.to_string();
            let first = text
                .lines()
                .find(|l| !l.trim().is_empty())
                .unwrap_or("error: bad arguments");
            eprintln!("{} (see `corrdepth --help`)", first.trim_end());
            return ExitCode::FAILURE;
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line: the context chain, with any embedded newlines flattened.
            let msg = format!("{e:#}").replace('\n', " ");
            eprintln!("error: {msg}");
            ExitCode::FAILURE
        }
    }
}
