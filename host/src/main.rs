//! The `corrdepth` command line. Every error is printed as one line and exits with
//! status 1; outputs are written atomically.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use corrdepth_host::scene::{scene_dir_name, write_scene};
use corrdepth_host::synth::{generate, SynthConfig};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;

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
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
