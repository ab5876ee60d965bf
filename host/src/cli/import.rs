//! `corrdepth import`: a real RGB-D sequence as a scene folder (its manifest.json).

use anyhow::{bail, ensure, Result};
use corrdepth_host::datasets::demon::DemonOptions;
use corrdepth_host::datasets::{import, import_demon, Format, Selection};
use corrdepth_host::io::{write_atomic, SkippedFrame};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ImportArgs {
    /// `7scenes`, `tum`, `scannet`, `redwood` (also ICL-NUIM / Open3D), `slambook`,
    /// `middlebury` (also ETH3D two-view) or `demon` (one DeMoN test set folder).
    #[arg(long)]
    format: String,
    /// The dataset folder.
    src: PathBuf,
    /// Output scene folder (its manifest.json is written).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    select: SelectionArgs,
    /// `demon` only: metres per stored depth unit (default: from the set's folder
    /// name, see `corrdepth_host::datasets::demon::SETS`).
    #[arg(long)]
    depth_scale: Option<f64>,
    /// `demon` only: the evaluation depth range A..B in metres (ground truth outside
    /// it counts as no value; default: the set's, 0.5..8 indoors, 0.5..32 for
    /// scenes11 and mvs).
    #[arg(long)]
    depth_range: Option<String>,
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
    let manifest = if format == Format::Demon {
        import_demon(&args.src, &demon_options(args)?, &selection)?
    } else {
        if args.depth_scale.is_some() || args.depth_range.is_some() {
            bail!("--depth-scale and --depth-range are for --format demon (the other layouts fix their depth units)");
        }
        import(format, &args.src, &selection)?
    };
    // Paths relative to the manifest: the folders can move (or be shared) together.
    let manifest = manifest.relative_to(&args.out)?;
    let text = serde_json::to_string_pretty(&manifest)? + "\n";
    let path = args.out.join("manifest.json");
    write_atomic(&path, text.as_bytes())?;
    let how = if format == Format::Demon {
        "one per pair".to_string()
    } else {
        selection.describe()
    };
    println!(
        "wrote {} ({} frames, {} tuples: {how})",
        path.display(),
        manifest.frames.len(),
        manifest.tuples.len(),
    );
    report_skipped(&manifest.skipped);
    let no_depth: Vec<&str> = manifest
        .frames
        .iter()
        .filter(|f| f.depth.is_none())
        .map(|f| f.image.as_str())
        .collect();
    if let Some(first) = no_depth.first() {
        eprintln!(
            "warning: {} imported frame(s) have no depth file (no ground truth), e.g. {first}",
            no_depth.len()
        );
    }
    Ok(())
}

/// The frames the loader left out, on stderr: the count, then one line each (the
/// manifest's `skipped` holds the same list).
fn report_skipped(skipped: &[SkippedFrame]) {
    if skipped.is_empty() {
        return;
    }
    eprintln!(
        "warning: {} frame(s) skipped (listed in the manifest's `skipped`):",
        skipped.len()
    );
    for s in skipped {
        eprintln!("  {}: {}", s.frame, s.reason);
    }
}

/// --depth-scale and --depth-range, checked.
fn demon_options(args: &ImportArgs) -> Result<DemonOptions> {
    use corrdepth_host::datasets::tuples::parse_float_range;
    if let Some(s) = args.depth_scale {
        ensure!(
            s > 0.0 && s.is_finite(),
            "--depth-scale {s} must be finite and > 0"
        );
    }
    let depth_range = match &args.depth_range {
        Some(text) => {
            let (near, far) = parse_float_range(text)?;
            ensure!(
                near >= 0.0 && far > near && far.is_finite(),
                "--depth-range {text} needs 0 <= A < B, finite"
            );
            Some([near, far])
        }
        None => None,
    };
    Ok(DemonOptions {
        depth_scale: args.depth_scale,
        depth_range,
    })
}
