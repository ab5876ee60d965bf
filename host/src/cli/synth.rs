//! `corrdepth synth`: synthetic scenes into scene folders.

use super::bar;
use anyhow::{Context, Result};
use corrdepth_host::scene::{scene_dir_name, write_scene};
use corrdepth_host::synth::{generate, SynthConfig};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct SynthArgs {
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
}

/// The largest side of a synthetic scene, pixels: twice the largest spec
/// input side (`corrdepth_core::spec::MAX_SIDE`), so any spec's scenes can be made
/// with room to spare, and a mistyped size is an error, not an allocation abort.
pub const MAX_SYNTH_SIDE: usize = 4096;

pub fn run(args: &SynthArgs) -> Result<()> {
    let (width, height, sources, supersample) =
        (args.width, args.height, args.sources, args.supersample);
    anyhow::ensure!(
        width >= 8 && height >= 8,
        "image size {width}x{height} is below 8x8"
    );
    anyhow::ensure!(
        width <= MAX_SYNTH_SIDE && height <= MAX_SYNTH_SIDE,
        "image size {width}x{height} is above the largest synthetic scene, \
         {MAX_SYNTH_SIDE}x{MAX_SYNTH_SIDE} (the largest spec input is 2048 on a side)"
    );
    anyhow::ensure!(
        (1..=16).contains(&sources),
        "--sources must be 1..=16, got {sources}"
    );
    anyhow::ensure!(
        (1..=8).contains(&supersample),
        "--supersample must be 1..=8, got {supersample}"
    );
    let config = SynthConfig {
        width,
        height,
        sources,
        supersample,
    };
    let end = args
        .seed
        .checked_add(args.count)
        .context("seed + count overflows")?;
    let progress = bar(args.count, "rendering");
    for seed in args.seed..end {
        let scene = generate(&config, seed);
        write_scene(&scene, &args.out.join(scene_dir_name(seed)), args.force)?;
        progress.inc(1);
    }
    progress.finish_and_clear();
    println!("wrote {} scene(s) to {}", args.count, args.out.display());
    Ok(())
}
