//! `corrdepth bench`: quick timings of the float reference and the core.

use super::{given_or_project, load_weights, warn_untrained, WeightArgs};
use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Scene folder [default: fixtures/scenes/scene_000042 in the project]
    #[arg(long)]
    scene: Option<PathBuf>,
    #[command(flatten)]
    net: WeightArgs,
    /// Timed runs per backend (the median is reported).
    #[arg(long, default_value_t = 5)]
    runs: usize,
    /// Calibration scenes for the q8 export.
    #[arg(long, default_value_t = corrdepth_host::export::CALIB_SCENES)]
    calib_scenes: usize,
    /// Also print the q8 core's time per tap (layer), in inference order.
    #[arg(long)]
    layers: bool,
}

pub fn run(args: &BenchArgs) -> Result<()> {
    let weights = load_weights(&args.net)?;
    anyhow::ensure!(args.runs >= 1, "--runs must be at least 1");
    anyhow::ensure!(args.calib_scenes >= 1, "--calib-scenes must be at least 1");
    let scene = given_or_project(&args.scene, "fixtures/scenes/scene_000042");
    corrdepth_host::bench::run(&weights, &scene, args.runs, args.calib_scenes, args.layers)?;
    warn_untrained(&weights);
    Ok(())
}
