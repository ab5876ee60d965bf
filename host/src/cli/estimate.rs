//! `corrdepth estimate`: the depth of one tuple's reference view, written as files.

use super::{load_weights, make_core, print_header, print_row, spinner, warn_untrained};
use super::{BackendArgs, WeightArgs};
use anyhow::Result;
use corrdepth_host::datasets::open_scene;
use corrdepth_host::io::write_all_atomic;
use corrdepth_host::pipeline::{estimate, outputs, Estimate, Net};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct EstimateArgs {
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
}

pub fn run(args: &EstimateArgs) -> Result<()> {
    let weights = load_weights(&args.net)?;
    let (manifest, dir) = open_scene(&args.scene)?;
    let mut core = make_core(&weights, &args.net, &args.backend)?;
    let progress = spinner("estimating depth");
    let result = match core.as_mut() {
        Some(core) => estimate(&manifest, &dir, args.tuple, &mut Net::Core(core)),
        None => estimate(&manifest, &dir, args.tuple, &mut Net::Reference(&weights)),
    };
    progress.finish_and_clear();
    let result = result?;
    write_outputs(&result, &args.out)?;
    print_metrics(&result);
    for w in &result.warnings {
        eprintln!("warning: {w}");
    }
    warn_untrained(&weights);
    Ok(())
}

/// depth.png, depth.npy, depth_color.png, points.ply and, with ground truth,
/// metrics.json.
fn write_outputs(result: &Estimate, out: &Path) -> Result<()> {
    // Everything is encoded before anything is written; each file is atomic.
    let files = outputs(result)?;
    let mut list: Vec<(PathBuf, &[u8])> = vec![
        (out.join("depth.png"), &files.depth_png),
        (out.join("depth.npy"), &files.depth_npy),
        (out.join("depth_color.png"), &files.color_png),
        (out.join("points.ply"), &files.ply),
    ];
    if let Some(json) = &files.metrics_json {
        list.push((out.join("metrics.json"), json.as_bytes()));
    }
    write_all_atomic(&list)?;
    if files.metrics_json.is_none() {
        // A metrics.json of an earlier run would no longer describe these files.
        let _ = std::fs::remove_file(out.join("metrics.json"));
    }
    println!(
        "wrote depth.png, depth.npy, depth_color.png, points.ply{} to {}",
        if files.metrics_json.is_some() {
            ", metrics.json"
        } else {
            ""
        },
        out.display()
    );
    Ok(())
}

/// The metrics table of every stage, when the scene has ground truth.
fn print_metrics(result: &Estimate) {
    let Some(metrics) = &result.metrics else {
        return;
    };
    print_header("");
    if let Some(init) = &metrics.init_low {
        print_row("triangulated init (1/8)", init);
    }
    for (index, iteration) in metrics.iterations_low.iter().enumerate() {
        if let Some(iteration) = iteration {
            print_row(&format!("refinement iter {} (1/8)", index + 1), iteration);
        }
    }
    for (index, iteration) in metrics.iterations_full.iter().enumerate() {
        if let Some(iteration) = iteration {
            print_row(&format!("output after {index} iters (1/1)"), iteration);
        }
    }
    print_row("final (full resolution)", &metrics.final_depth);
}
