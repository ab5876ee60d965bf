//! `corrdepth from-raft`: the starting weights of spec `small`, its encoders and
//! flow stage taken from RAFT-small's pretrained checkpoint.

use super::project_path;
use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct FromRaftArgs {
    /// RAFT-small's converted checkpoint (default: the project's
    /// data/pretrained/raft-small.safetensors, which `./scripts/pretrained` writes).
    #[arg(long)]
    raft: Option<PathBuf>,
    /// Output weights (safetensors, spec `small`).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the depth stage's and the upsampler's random initialisation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn run(args: &FromRaftArgs) -> Result<()> {
    let raft = args
        .raft
        .clone()
        .unwrap_or_else(|| project_path("data/pretrained/raft-small.safetensors"));
    let weights = corrdepth_host::raft::small_weights(&raft, args.seed)?;
    weights.save(&args.out)?;
    println!("{}: {}", args.out.display(), weights.note);
    Ok(())
}
