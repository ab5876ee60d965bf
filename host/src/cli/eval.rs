//! `corrdepth eval`: metrics over every scene folder under a directory, or with
//! --compare every backend and the baselines side by side.

use super::{bar, export_bytes, folder_name, load_weights, make_core, parse_precision};
use super::{print_header, print_row, scene_dirs, shipped_core, spinner, warn_untrained};
use super::{BackendArgs, WeightArgs};
use anyhow::{bail, Context, Result};
use corrdepth_host::accuracy::RaftBaseline;
use corrdepth_host::corenet::CoreNet;
use corrdepth_host::datasets::open_scene;
use corrdepth_host::export::CALIB_SCENES;
use corrdepth_host::io::write_atomic;
use corrdepth_host::metrics::Metrics;
use corrdepth_host::pipeline::{estimate, Net};
use corrdepth_host::plane_sweep::SweepConfig;
use corrdepth_host::raft::{Raft, Variant};
use corrdepth_host::weights::Weights;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct EvalArgs {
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
    /// With --compare: add the baseline "RAFT flow + triangulation" with these
    /// pretrained RAFT weights (repeat for several; ./scripts/pretrained writes
    /// data/pretrained/raft-small.safetensors and raft-sintel.safetensors).
    #[arg(long, value_name = "WEIGHTS")]
    raft: Vec<PathBuf>,
    /// With --raft: RAFT's flow updates, for every --raft (12: RAFT's training
    /// unroll; its Sintel evaluation uses 32, Chairs and KITTI 24).
    #[arg(long, default_value_t = 12)]
    raft_iterations: usize,
    /// Worker threads, each estimating its own tuples (default: every core). The
    /// core stays single-threaded per inference; the results do not depend on this.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    threads: Option<u32>,
}

/// One evaluated tuple: its scene's folder name, the tuple, its reference frame and
/// the final depth's metrics.
struct Row {
    scene: String,
    tuple: usize,
    reference: usize,
    metrics: Metrics,
    /// The tuple's geometry warnings (`pipeline::geometry_warnings`).
    warnings: Vec<String>,
}

pub fn run(args: &EvalArgs) -> Result<()> {
    let rafts = raft_baselines(args)?;
    let weights = load_weights(&args.net)?;
    let dirs = scene_dirs(&args.scenes)?;
    if let Some(out) = &args.compare {
        let sweep = compare_sweep(args)?;
        return compare_backends(
            &weights,
            &args.net,
            &dirs,
            out,
            args.median_scene.as_deref(),
            &sweep,
            &rafts,
        );
    }
    let rows = evaluate(&weights, args, &dirs)?;
    print_header("scene (tuples)");
    for dir in &dirs {
        let name = folder_name(dir);
        let metrics: Vec<Metrics> = rows
            .iter()
            .filter(|row| row.scene == name)
            .map(|row| row.metrics)
            .collect();
        if let Some(mean) = Metrics::mean(&metrics) {
            print_row(&format!("{name} ({})", metrics.len()), &mean);
        }
    }
    let all: Vec<Metrics> = rows.iter().map(|row| row.metrics).collect();
    let mean = Metrics::mean(&all).context("no tuples")?;
    print_row(&format!("mean of {} tuples", rows.len()), &mean);
    if let Some(json) = &args.json {
        write_json(json, &weights, &rows, &mean)?;
    }
    for row in &rows {
        for w in &row.warnings {
            eprintln!("warning: scene {}: {w}", row.scene);
        }
    }
    warn_untrained(&weights);
    Ok(())
}

/// Every tuple of every scene in `dirs`, estimated with the backend `args` ask for,
/// on `--threads` worker threads (each with its own copy of the core network; the
/// tuples are independent, so the rows are the same whatever the thread count).
fn evaluate(weights: &Weights, args: &EvalArgs, dirs: &[PathBuf]) -> Result<Vec<Row>> {
    let core = make_core(weights, &args.net, &args.backend)?;
    let scenes: Vec<_> = dirs
        .iter()
        .map(|dir| open_scene(dir).map(|(manifest, data)| (dir, manifest, data)))
        .collect::<Result<_>>()?;
    let jobs: Vec<(usize, usize)> = scenes
        .iter()
        .enumerate()
        .flat_map(|(s, scene)| (0..scene.1.tuples.len()).map(move |t| (s, t)))
        .collect();
    let threads = worker_threads(args.threads).min(jobs.len()).max(1);
    let progress = bar(jobs.len() as u64, "evaluating");
    let mut nets = Vec::new();
    for _ in 0..threads {
        nets.push(core.as_ref().map(CoreNet::duplicate).transpose()?);
    }
    let evaluate_job = |net: &mut Option<CoreNet>, (s, tuple): (usize, usize)| -> Result<Row> {
        let (dir, manifest, data) = &scenes[s];
        let result = match net.as_mut() {
            Some(core) => estimate(manifest, data, tuple, &mut Net::Core(core)),
            None => estimate(manifest, data, tuple, &mut Net::Reference(weights)),
        }
        .with_context(|| format!("scene {} tuple {tuple}", dir.display()))?;
        let metrics = result.metrics.with_context(|| {
            format!(
                "scene {} tuple {tuple}: no ground truth for its reference view",
                dir.display()
            )
        })?;
        progress.inc(1);
        Ok(Row {
            scene: folder_name(dir),
            tuple,
            reference: manifest.tuples[tuple].reference,
            metrics: metrics.final_depth,
            warnings: result.warnings,
        })
    };
    // Worker w takes jobs w, w + threads, ...; the rows are put back in job order,
    // and the first failing job (in that order) is the error reported.
    let mut slots: Vec<Option<Result<Row>>> = (0..jobs.len()).map(|_| None).collect();
    std::thread::scope(|scope| {
        let handles: Vec<_> = nets
            .into_iter()
            .enumerate()
            .map(|(w, mut net)| {
                let (jobs, evaluate_job) = (&jobs, &evaluate_job);
                scope.spawn(move || {
                    (w..jobs.len())
                        .step_by(threads)
                        .map(|i| (i, evaluate_job(&mut net, jobs[i])))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for handle in handles {
            for (i, row) in handle.join().expect("an evaluation thread panicked") {
                slots[i] = Some(row);
            }
        }
    });
    progress.finish_and_clear();
    slots
        .into_iter()
        .map(|slot| slot.context("a tuple was not evaluated")?)
        .collect()
}

/// `--threads`, or every core the machine has.
/// `--threads`, capped by the cores (one more thread per core only adds copies of
/// the network and its arena: memory, not speed); default all cores.
fn worker_threads(given: Option<u32>) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    given.map_or(cores, |n| (n as usize).min(cores))
}

/// --json: the weights, every tuple's metrics and their mean.
fn write_json(path: &Path, weights: &Weights, rows: &[Row], mean: &Metrics) -> Result<()> {
    let tuples: Vec<serde_json::Value> = rows
        .iter()
        .map(|row| {
            serde_json::json!({"scene": row.scene, "tuple": row.tuple, "reference_frame": row.reference, "metrics": row.metrics, "warnings": row.warnings})
        })
        .collect();
    let doc = serde_json::json!({
        "weights": weights.note, "trained": weights.trained,
        "tuples": tuples,
        "mean": mean,
    });
    write_atomic(
        path,
        (serde_json::to_string_pretty(&doc)? + "\n").as_bytes(),
    )
}

/// The plane sweep of --compare, after checking that no single-backend option is
/// given with it.
fn compare_sweep(args: &EvalArgs) -> Result<SweepConfig> {
    let backend = &args.backend;
    if backend.backend != "core"
        || backend.precision != "q8"
        || backend.core_weights.is_some()
        || args.json.is_some()
    {
        bail!("--compare runs every backend itself: drop --backend, --precision, --core-weights and --json (it writes metrics.json)");
    }
    let (near, far) = corrdepth_host::datasets::tuples::parse_float_range(&args.sweep_range)?;
    anyhow::ensure!(near > 0.0 && far > near, "--sweep-range needs 0 < A < B");
    Ok(SweepConfig {
        near,
        far,
        ..Default::default()
    })
}

/// The --raft baselines, loaded, each named after its variant and file.
fn raft_baselines(args: &EvalArgs) -> Result<Vec<RaftBaseline>> {
    if !args.raft.is_empty() && args.compare.is_none() {
        bail!("--raft adds a baseline to --compare: give --compare OUT too");
    }
    anyhow::ensure!(
        (1..=100).contains(&args.raft_iterations),
        "--raft-iterations {} must be 1 to 100",
        args.raft_iterations
    );
    args.raft
        .iter()
        .map(|path| {
            let raft = Raft::load(path)?;
            let stem = path.file_stem().unwrap_or_default().to_string_lossy();
            let label = match raft.variant {
                Variant::Small if stem == "raft-small" => "RAFT-small".to_string(),
                Variant::Small => format!("RAFT-small ({stem})"),
                Variant::Large => format!("RAFT ({stem})"),
            };
            Ok(RaftBaseline {
                name: format!(
                    "baseline: {label} flow + triangulation ({} updates)",
                    args.raft_iterations
                ),
                raft,
                iterations: args.raft_iterations,
            })
        })
        .collect()
}

/// `corrdepth eval --compare`: see [`corrdepth_host::accuracy`].
fn compare_backends(
    weights: &Weights,
    net: &WeightArgs,
    dirs: &[PathBuf],
    out: &Path,
    median_scene: Option<&Path>,
    sweep: &SweepConfig,
    rafts: &[RaftBaseline],
) -> Result<()> {
    use corrdepth_host::accuracy::{
        compare, markdown, median_scene_depth, median_training_depth, write_report, Contender,
        MEDIAN_SCENES,
    };
    let mut contenders = vec![Contender::Reference(weights)];
    for precision in ["f16", "q8"] {
        let bytes = match shipped_core(net, precision) {
            Some(file) => std::fs::read(&file)
                .with_context(|| format!("cannot read core weights {}", file.display()))?,
            None => export_bytes(weights, parse_precision(precision)?, CALIB_SCENES)?,
        };
        contenders.push(Contender::Core(
            format!("core {precision}"),
            CoreNet::new(&bytes)?,
        ));
    }
    let progress = spinner("median depth of the training data");
    let (width, height) = (weights.spec.width as usize, weights.spec.height as usize);
    let median = match median_scene {
        Some(scene) => median_scene_depth(scene, width, height)?,
        None => median_training_depth(width, height, MEDIAN_SCENES),
    };
    progress.finish_and_clear();
    let mut total = 0u64;
    for dir in dirs {
        total += open_scene(dir)?.0.tuples.len() as u64;
    }
    let progress = bar(total, "comparing");
    let rows = compare(dirs, &mut contenders, median, sweep, rafts, || {
        progress.inc(1)
    })?;
    progress.finish_and_clear();
    print!("{}", markdown(&rows));
    write_report(out, &rows, &weights.note, [width, height])?;
    println!(
        "wrote table.md, metrics.json and iterations.png to {}",
        out.display()
    );
    warn_untrained(weights);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::worker_threads;

    /// Was one thread per tuple whatever the cores, up to a panic in
    /// `thread::scope` when the system refused to spawn them.
    #[test]
    fn threads_are_capped_by_the_cores() {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        assert_eq!(worker_threads(Some(u32::MAX)), cores);
        assert_eq!(worker_threads(None), cores);
        assert_eq!(worker_threads(Some(1)), 1);
    }
}
