//! `corrdepth import`: a real RGB-D sequence as a scene folder (its manifest.json).

use anyhow::{bail, Result};
use corrdepth_host::datasets::{import, Format, Selection};
use corrdepth_host::io::write_atomic;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ImportArgs {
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
}

/// How tuples are chosen from a sequence's poses (`corrdepth_host::datasets::tuples`).
#[derive(clap::Args)]
pub struct SelectionArgs {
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
    fn selection(&self) -> Result<Selection> {
        use corrdepth_host::datasets::tuples::{parse_float_range, parse_range};
        use corrdepth_host::datasets::Sides;
        Ok(Selection {
            frames: self.frames.as_deref().map(parse_range).transpose()?,
            every: self.every,
            back: self.back.clone(),
            baseline: parse_float_range(&self.baseline)?,
            max_rotation: self.max_rotation,
            sides: match self.sides.as_str() {
                "earlier" => Sides::Earlier,
                "both" => Sides::Both,
                other => bail!("--sides must be `earlier` or `both`, got `{other}`"),
            },
            sources: self.sources,
            repeat_sources: self.repeat_sources,
        })
    }
}

pub fn run(args: &ImportArgs) -> Result<()> {
    let format: Format = args.format.parse()?;
    let selection = args.select.selection()?;
    let manifest = import(format, &args.src, &selection)?;
    let text = serde_json::to_string_pretty(&manifest)? + "\n";
    let path = args.out.join("manifest.json");
    write_atomic(&path, text.as_bytes())?;
    println!(
        "wrote {} ({} frames, {} tuples: {})",
        path.display(),
        manifest.frames.len(),
        manifest.tuples.len(),
        selection.describe()
    );
    Ok(())
}
