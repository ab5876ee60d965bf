//! `corrdepth golden`: the float reference's stage tensors for the core's golden
//! tests.

use super::{bar, given_or_project, load_weights, scene_dirs, warn_untrained, WeightArgs};
use anyhow::{Context, Result};
use corrdepth_host::io::write_all_atomic;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct GoldenArgs {
    #[command(flatten)]
    net: WeightArgs,
    /// Folder of scene folders to run on (tuple 0 of each) [default: fixtures/scenes
    /// in the project]
    #[arg(long)]
    scenes: Option<PathBuf>,
    /// Output folder; scene S goes to OUT/S [default: fixtures/golden in the project]
    #[arg(long)]
    out: Option<PathBuf>,
    /// A q8 core weights file: also write input.bin and the digest of its
    /// depth, which the cross-target tests reproduce.
    #[arg(long)]
    core_weights: Option<PathBuf>,
}

pub fn run(args: &GoldenArgs) -> Result<()> {
    let weights = load_weights(&args.net)?;
    let scenes = given_or_project(&args.scenes, "fixtures/scenes");
    let out = given_or_project(&args.out, "fixtures/golden");
    let core_q8 = match &args.core_weights {
        Some(path) => {
            Some(std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?)
        }
        None => None,
    };
    let dirs = scene_dirs(&scenes)?;
    let progress = bar(dirs.len() as u64, "golden");
    for dir in &dirs {
        let name = dir
            .file_name()
            .map(|name| name.to_string_lossy().into_owned())
            .context("scene folder name")?;
        let files = corrdepth_host::golden::make(
            &weights,
            dir,
            args.net.weights.as_deref(),
            core_q8.as_deref(),
        )?;
        let list: Vec<(PathBuf, &[u8])> = files
            .iter()
            .map(|(file, bytes)| (out.join(&name).join(file), bytes.as_slice()))
            .collect();
        write_all_atomic(&list)?;
        progress.inc(1);
    }
    progress.finish_and_clear();
    println!(
        "wrote golden tensors of {} scene(s) to {}",
        dirs.len(),
        out.display()
    );
    warn_untrained(&weights);
    Ok(())
}
