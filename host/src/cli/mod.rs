//! The bodies of the `corrdepth` commands, one module per command, and what several
//! of them share: the project's default paths, the weights and backend options,
//! progress bars and the metrics row.

pub mod bench;
pub mod benchmarks;
pub mod demon_table;
pub mod estimate;
pub mod eval;
pub mod export;
pub mod firmware;
pub mod from_raft;
pub mod fuse;
pub mod golden;
pub mod import;
pub mod info;
pub mod synth;
pub mod train;
pub mod video;

use anyhow::{bail, Context, Result};
use corrdepth_core::Precision;
use corrdepth_host::corenet::CoreNet;
use corrdepth_host::export::{export_core, CALIB_SCENES};
use corrdepth_host::metrics::Metrics;
use corrdepth_host::weights::{spec_by_name, Weights};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

/// The environment variable naming the project root (the folder holding
/// `fixtures/`, `firmware/` and BENCHMARKS.md).
pub const ROOT_VARIABLE: &str = "CORRDEPTH_ROOT";

/// The specs whose trained weights ship in fixtures/weights/ (`{spec}.safetensors`,
/// with the core files `{spec}-f16.cdw` and `{spec}-q8.cdw`).
pub const SHIPPED_SPECS: [&str; 2] = ["tiny", "small"];

/// The shipped float weights of `spec` (project-relative), if it ships any.
pub fn shipped_weights(spec: &str) -> Option<String> {
    SHIPPED_SPECS
        .contains(&spec)
        .then(|| format!("fixtures/weights/{spec}.safetensors"))
}

/// The project root: `CORRDEPTH_ROOT` when set, else the repository this
/// corrdepth was built from. Never the current directory.
pub fn project_root() -> PathBuf {
    match std::env::var_os(ROOT_VARIABLE) {
        Some(root) if !root.is_empty() => PathBuf::from(root),
        _ => {
            let built = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
            built.canonicalize().unwrap_or_else(|_| built.to_path_buf())
        }
    }
}

/// A project-relative path (e.g. `fixtures/scenes`) resolved against
/// [`project_root`].
pub fn project_path(relative: &str) -> PathBuf {
    project_root().join(relative)
}

/// The path the user gave, else `default` in the project (a path the user gives is
/// relative to the current directory as usual).
pub fn given_or_project(given: &Option<PathBuf>, default: &str) -> PathBuf {
    given.clone().unwrap_or_else(|| project_path(default))
}

/// Which network runs an estimate.
#[derive(clap::Args)]
pub struct BackendArgs {
    /// `core` (the no_std engine) or `reference` (the candle float network).
    #[arg(long, default_value = "core")]
    pub backend: String,
    /// Core precision (`f32`, `f16`, `q8`) when the core weights are exported from
    /// --weights on the fly.
    #[arg(long, default_value = "q8")]
    pub precision: String,
    /// A core weights file from `corrdepth export` (its precision is used).
    #[arg(long)]
    pub core_weights: Option<PathBuf>,
    /// The most memory the reference backend may use, GiB (a spec that needs
    /// more is refused before anything is allocated).
    #[arg(long, default_value_t = 8.0)]
    pub memory_limit: f64,
}

/// Which weights a command runs with.
#[derive(clap::Args)]
pub struct WeightArgs {
    /// Weights (safetensors). Default with --spec tiny or small: the project's
    /// fixtures/weights/SPEC.safetensors (an error when it is missing; the project is
    /// CORRDEPTH_ROOT, else the repository corrdepth was built from); with another
    /// --spec, random weights of it (untrained!).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Spec of the shipped or random weights when --weights is not given.
    #[arg(long, default_value = "tiny")]
    pub spec: String,
    /// Seed of random weights when --weights is not given.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// The weights a command asked for: --weights, else the spec's shipped weights
/// (an error when they are missing), else random weights of --spec.
pub fn load_weights(args: &WeightArgs) -> Result<Weights> {
    match (&args.weights, shipped_weights(&args.spec)) {
        (Some(path), _) => Weights::load(path),
        (None, Some(relative)) => {
            let shipped = project_path(&relative);
            if !shipped.is_file() {
                bail!(
                    "the shipped weights {relative} are missing under {}; pass --weights or set {ROOT_VARIABLE}",
                    project_root().display()
                );
            }
            Weights::load(&shipped)
        }
        (None, None) => Weights::init(&spec_by_name(&args.spec)?, args.seed),
    }
}

/// The shipped core file for `precision` when the shipped float weights are in use.
pub fn shipped_core(args: &WeightArgs, precision: &str) -> Option<PathBuf> {
    let shipped = shipped_weights(&args.spec)?;
    if args.weights.is_some() || !project_path(&shipped).is_file() {
        return None;
    }
    let path = project_path(&format!("fixtures/weights/{}-{precision}.cdw", args.spec));
    path.is_file().then_some(path)
}

/// The loud warning for untrained weights, printed once the command has succeeded
/// (so that a failing command prints exactly one line).
pub fn warn_untrained(weights: &Weights) {
    if !weights.trained {
        eprintln!(
            "WARNING: these weights are UNTRAINED ({}); the depth is not meaningful.",
            weights.note
        );
    }
}

pub use corrdepth_host::progress::{say, spinner};

pub fn bar(len: u64, what: &str) -> ProgressBar {
    let progress = ProgressBar::new(len);
    progress.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} {elapsed} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    progress.set_message(what.to_string());
    progress
}

/// The scenes under `root`: `root` itself when it is a scene (manifest.json or a
/// dataset layout), else its sub-folders that are.
pub fn scene_dirs(root: &Path) -> Result<Vec<PathBuf>> {
    use corrdepth_host::datasets::detect;
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .with_context(|| format!("cannot list {}", root.display()))?
        .filter_map(|entry| entry.ok().map(|entry| entry.path()))
        .filter(|path| path.join("manifest.json").is_file() || detect(path).is_some())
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

pub fn parse_precision(name: &str) -> Result<Precision> {
    Ok(match name {
        "f32" => Precision::F32,
        "f16" => Precision::F16,
        "q8" => Precision::Q8,
        _ => bail!("unknown precision `{name}` (f32, f16 or q8)"),
    })
}

/// A core weights file for `weights` at `precision`, with a progress bar for q8
/// calibration.
pub fn export_bytes(
    weights: &Weights,
    precision: Precision,
    calib_scenes: usize,
) -> Result<Vec<u8>> {
    if precision != Precision::Q8 {
        return export_core(weights, precision, 0, || {});
    }
    let progress = bar(calib_scenes as u64, "calibrating q8");
    let bytes = export_core(weights, precision, calib_scenes, || progress.inc(1));
    progress.finish_and_clear();
    bytes
}

/// The core network a command asked for (`None` for the reference backend).
pub fn make_core(
    weights: &Weights,
    net: &WeightArgs,
    backend: &BackendArgs,
) -> Result<Option<CoreNet>> {
    anyhow::ensure!(
        backend.memory_limit.is_finite() && backend.memory_limit > 0.0,
        "--memory-limit {}: give a positive number of GiB",
        backend.memory_limit
    );
    corrdepth_host::reference::set_memory_limit(
        (backend.memory_limit * (1u64 << 30) as f64) as u64,
    );
    match backend.backend.as_str() {
        "reference" => Ok(None),
        "core" => {
            let file = backend
                .core_weights
                .clone()
                .or_else(|| shipped_core(net, &backend.precision));
            let bytes = match &file {
                Some(path) => std::fs::read(path)
                    .with_context(|| format!("cannot read core weights {}", path.display()))?,
                None => export_bytes(weights, parse_precision(&backend.precision)?, CALIB_SCENES)?,
            };
            Ok(Some(CoreNet::new(&bytes)?))
        }
        other => bail!("unknown backend `{other}` (core or reference)"),
    }
}

/// The header of the metrics table whose rows [`print_row`] prints.
pub fn print_header(first: &str) {
    println!(
        "{first:<28} {:>8} {:>8} {:>8} {:>8} {:>7} {:>7} {:>7}",
        "AbsRel", "Abs", "SqRel", "RMSE", "d<1.25", "d<1.25^2", "d<1.25^3"
    );
}

pub fn print_row(name: &str, metrics: &Metrics) {
    println!(
        "{name:<28} {:>8.4} {:>8.4} {:>8.4} {:>8.4} {:>7.2} {:>7.2} {:>7.2}",
        metrics.abs_rel,
        metrics.abs,
        metrics.sq_rel,
        metrics.rmse,
        100.0 * metrics.delta1,
        100.0 * metrics.delta2,
        100.0 * metrics.delta3
    );
}

/// The last component of a scene folder's path (empty when there is none).
pub fn folder_name(dir: &Path) -> String {
    dir.file_name()
        .map(|name| name.to_string_lossy().into_owned())
        .unwrap_or_default()
}
