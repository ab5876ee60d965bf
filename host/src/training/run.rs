//! One `corrdepth train` call: check the options, start a run or resume it
//! from its checkpoint, make the examples on a thread ahead of the steps, run
//! the session, and compare the log with a logged one when asked.

use super::checkpoint;
use super::data::{DataMix, RealSet, MAX_TEXTURES};
use super::optimiser::AdamW;
use super::options::Options;
use super::records::{compare_logs, truncate_logs};
use super::session::Session;
use super::step::Example;
use super::validation::Validation;
use crate::progress::spinner;
use crate::synth::TextureBank;
use crate::weights::{spec_by_name, Weights};
use anyhow::{bail, Context, Result};
use corrdepth_core::spec::Spec;
use std::path::PathBuf;
use std::sync::mpsc::{sync_channel, Receiver};

/// Runs the training call `args` describes (`corrdepth train`).
pub fn run(args: &Options) -> Result<()> {
    train(args)?;
    match &args.compare_log {
        Some(logged) => compare_logs(&args.out.join("log.csv"), logged),
        None => Ok(()),
    }
}

/// The whole training call: set up or resume, the steps, the final checkpoint.
fn train(args: &Options) -> Result<()> {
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
    crate::io::create_folder(out)?;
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
fn run_identity(args: &Options) -> Result<String> {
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
fn resume(args: &Options, spec: &Spec, identity: &str) -> Result<(Weights, AdamW)> {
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
fn start_fresh(args: &Options, spec: &Spec) -> Result<(Weights, AdamW)> {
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

/// Where the training examples come from (synthetic, real, photo textures).
fn data_mix(args: &Options, spec: &Spec) -> Result<DataMix> {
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
    args: &Options,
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
