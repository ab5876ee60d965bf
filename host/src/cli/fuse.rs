//! `corrdepth fuse`, `corrdepth compare-mesh` and `corrdepth render-mesh`: depth
//! maps fused into a TSDF volume and meshed ([`corrdepth_host::fusion`]), meshes
//! compared with the usual reconstruction measures, and drawn.

use super::bar;
use anyhow::{bail, ensure, Context, Result};
use corrdepth_host::corenet::to_rgb8;
use corrdepth_host::datasets::open_sequence;
use corrdepth_host::datasets::tuples::{parse_float_range, parse_range};
use corrdepth_host::fusion::compare::{compare, CAP_THRESHOLDS};
use corrdepth_host::fusion::mesh::{read_ply, sample_points, write_ply, Mesh};
use corrdepth_host::fusion::render::{auto_camera, render};
use corrdepth_host::fusion::surface::extract_surface;
use corrdepth_host::fusion::tsdf::{TsdfParams, TsdfVolume};
use corrdepth_host::io::{load_view, png_rgb8, write_all_atomic, write_atomic, Manifest, View};
use corrdepth_host::viz::Picture;
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
pub struct FuseArgs {
    /// The frames: an imported scene, a dataset folder, or the output of
    /// `corrdepth video` (its estimated depth). Frames without depth are skipped.
    #[arg(long)]
    scene: PathBuf,
    /// Mesh to write (binary PLY, coloured).
    #[arg(long)]
    out: PathBuf,
    /// Voxel side, metres.
    #[arg(long, default_value_t = 0.02, allow_negative_numbers = true)]
    voxel: f64,
    /// Truncation distance, metres (at least one voxel).
    #[arg(long, default_value_t = 0.08, allow_negative_numbers = true)]
    truncation: f64,
    /// Depth used, metres (A..B).
    #[arg(long, default_value = "0.1..4.0")]
    depth_range: String,
    /// A voxel's weight stops growing here (newer frames keep some influence).
    #[arg(long, default_value_t = 64.0)]
    max_weight: f32,
    /// Frames A..B (inclusive, indices into the scene's frames); default all.
    #[arg(long)]
    frames: Option<String>,
    /// Every N-th frame of the range.
    #[arg(long, default_value_t = 1)]
    every: usize,
    /// Fit each frame to WxH first (e.g. 160x128, the network's size, to fuse
    /// ground truth at the resolution of the estimates).
    #[arg(long)]
    resolution: Option<String>,
    /// Also write a shaded picture of the mesh (PNG) from the automatic viewpoint.
    #[arg(long)]
    picture: Option<PathBuf>,
    /// The most memory the voxel blocks may take, GiB: a frame that would need
    /// more is refused before it is fused (small voxels over a deep range need
    /// many blocks: 1 mm voxels over 4 m can ask for tens of GiB).
    #[arg(long, default_value_t = 2.0)]
    memory_limit: f64,
    /// Threads of each frame's integration; default every core. The mesh is
    /// the same whatever the count.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    threads: Option<u32>,
}

/// A camera farther than this from the origin (metres, any axis) gets a warning:
/// f32 mesh coordinates there are spaced about 1 mm apart, a twentieth of the
/// default voxel.
const FAR_FROM_ORIGIN: f64 = 1e4;

pub fn run(args: &FuseArgs) -> Result<()> {
    ensure!(
        args.memory_limit.is_finite() && args.memory_limit > 0.0,
        "--memory-limit {}: give a positive number of GiB",
        args.memory_limit
    );
    let (near, far) = parse_float_range(&args.depth_range)?;
    let params = TsdfParams {
        voxel_size: args.voxel,
        truncation: args.truncation,
        near,
        far,
        max_weight: args.max_weight,
    };
    let mut volume = TsdfVolume::new(params)?
        .with_memory_limit((args.memory_limit * (1u64 << 30) as f64) as usize)
        .with_threads(match args.threads {
            Some(threads) => threads as usize,
            None => std::thread::available_parallelism().map_or(1, |n| n.get()),
        });
    let (manifest, dir) = open_sequence(&args.scene)?;
    let count = manifest.frames.len();
    let (first, last) = match &args.frames {
        Some(range) => parse_range(range)?,
        None => (0, count.saturating_sub(1)),
    };
    if count == 0 || last >= count || args.every == 0 {
        bail!(
            "--frames {first}..{last} / --every {}: the scene has {count} frames",
            args.every
        );
    }
    let size = args.resolution.as_deref().map(parse_size).transpose()?;
    let started = Instant::now();
    let indices: Vec<usize> = (first..=last).step_by(args.every).collect();
    let progress = bar(indices.len() as u64, "fuse");
    let fused = fuse_frames(&mut volume, (&manifest, &dir), &indices, size, &progress)?;
    progress.finish_and_clear();
    if fused == 0 {
        bail!("no frame of {} has depth to fuse", args.scene.display());
    }
    let integrated = started.elapsed().as_secs_f64();
    let mesh = extract_surface(&volume);
    if mesh.triangles.is_empty() {
        bail!(
            "no surface: {fused} frames fused into {} blocks and 0 triangles (is the depth outside --depth-range {}, invalid, or far from the origin, or --voxel {} too large for the scene?); nothing written",
            volume.block_count(),
            args.depth_range,
            args.voxel
        );
    }
    let total = started.elapsed().as_secs_f64();
    write_mesh_files(&mesh, args)?;
    println!(
        "fused {fused} frames in {integrated:.1} s ({:.1} frames/s), meshed in {:.1} s: {} blocks of 8^3 voxels ({:.1} MB), {} vertices, {} triangles; wrote {}",
        fused as f64 / integrated.max(1e-9),
        total - integrated,
        volume.block_count(),
        volume.memory_bytes() as f64 / 1e6,
        mesh.vertices.len(),
        mesh.triangles.len(),
        args.out.display()
    );
    Ok(())
}

/// A frame loaded for fusion: its view and its colour as RGB8.
type Loaded = (usize, Result<(View, Vec<u8>)>);

/// Fuses the frames `indices` of a scene into `volume`; returns how many had
/// depth. The next frames are read and decoded on a second thread while the
/// volume integrates the current one (two frames ahead at most).
fn fuse_frames(
    volume: &mut TsdfVolume,
    (manifest, dir): (&Manifest, &Path),
    indices: &[usize],
    size: Option<(usize, usize)>,
    progress: &ProgressBar,
) -> Result<usize> {
    let (sender, frames) = std::sync::mpsc::sync_channel::<Loaded>(2);
    std::thread::scope(|scope| {
        scope.spawn(move || {
            for &index in indices {
                let loaded = load_view(manifest, dir, index).map(|view| {
                    let view = match size {
                        Some((w, h)) => view.fit(w, h),
                        None => view,
                    };
                    let colour = to_rgb8(&view.rgb);
                    (view, colour)
                });
                if sender.send((index, loaded)).is_err() {
                    break; // the fusion stopped at an error
                }
            }
        });
        let mut fused = 0;
        let mut warned_far = false;
        for (index, loaded) in frames {
            let (view, colour) = loaded?;
            warn_if_far(&view, index, &mut warned_far, progress);
            if let Some(depth) = &view.depth {
                volume
                    .integrate(
                        depth,
                        view.width,
                        view.height,
                        view.k,
                        &view.pose,
                        Some(&colour),
                    )
                    .with_context(|| format!("frame {index}"))?;
                fused += 1;
            }
            progress.inc(1);
        }
        Ok(fused)
    })
}

/// The warning, once, for a camera far from the origin.
fn warn_if_far(view: &View, index: usize, warned: &mut bool, progress: &ProgressBar) {
    let centre = (0..3).map(|i| view.pose[i][3].abs()).fold(0.0, f64::max);
    if centre > FAR_FROM_ORIGIN && !*warned {
        *warned = true;
        super::say(
            progress,
            format!(
                "warning: frame {index}'s camera is {centre:.0} m from the origin: the mesh's f32 coordinates keep only about {:.3} m there; move the poses near the origin for a finer mesh",
                centre * f32::EPSILON as f64
            ),
        );
    }
}

/// The mesh and, with --picture, its picture (together, atomically).
fn write_mesh_files(mesh: &Mesh, args: &FuseArgs) -> Result<()> {
    let ply = write_ply(mesh);
    match &args.picture {
        Some(path) => {
            let (w, h) = (640, 480);
            let rgb = render(mesh, w, h, None)?;
            write_all_atomic(&[
                (args.out.clone(), &ply[..]),
                (path.clone(), &png_rgb8(w, h, &rgb)?[..]),
            ])
        }
        None => write_atomic(&args.out, &ply),
    }
}

/// `WxH`.
fn parse_size(text: &str) -> Result<(usize, usize)> {
    let (w, h) = text
        .split_once('x')
        .with_context(|| format!("--resolution `{text}` is not WxH"))?;
    let (w, h): (usize, usize) = (w.parse()?, h.parse()?);
    if w == 0 || h == 0 || w > 8192 || h > 8192 {
        bail!("--resolution {text}: sides must be 1 to 8192");
    }
    Ok((w, h))
}

fn read_mesh(path: &PathBuf) -> Result<Mesh> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    read_ply(&bytes).with_context(|| format!("in {}", path.display()))
}

#[derive(clap::Args)]
pub struct CompareMeshArgs {
    /// The reconstruction (PLY mesh or point cloud).
    reconstruction: PathBuf,
    /// The reference it is measured against.
    reference: PathBuf,
    /// Distance within which a point counts as matched, metres.
    #[arg(long, default_value_t = 0.05)]
    threshold: f64,
    /// Points are sampled on the triangles about this far apart, metres (default a
    /// fifth of the threshold).
    #[arg(long)]
    spacing: Option<f64>,
    /// Nearest distances past this count as it in the mean distances, metres
    /// (default five thresholds): bounds the time of a comparison with far
    /// outliers, which are unmatched whatever their distance.
    #[arg(long)]
    distance_cap: Option<f64>,
    /// Also write the figures as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Accuracy (reconstruction to reference), completeness (reference to
/// reconstruction), precision, recall and F-score at the threshold.
pub fn compare_mesh(args: &CompareMeshArgs) -> Result<()> {
    let spacing = args.spacing.unwrap_or(args.threshold / 5.0);
    let a = sample_points(&read_mesh(&args.reconstruction)?, spacing)?;
    let b = sample_points(&read_mesh(&args.reference)?, spacing)?;
    let cap = args.distance_cap.unwrap_or(CAP_THRESHOLDS * args.threshold);
    let progress = super::bar((a.len() + b.len()) as u64, "comparing points");
    let c = compare(&a, &b, args.threshold, cap, |n| progress.inc(n as u64))?;
    progress.finish_and_clear();
    println!(
        "accuracy {:.4} m, completeness {:.4} m, precision {:.1} %, recall {:.1} %, F-score {:.3} at {} cm ({} and {} points)",
        c.accuracy,
        c.completeness,
        100.0 * c.precision,
        100.0 * c.recall,
        c.f_score,
        100.0 * args.threshold,
        c.points_a,
        c.points_b
    );
    if let Some(path) = &args.json {
        let json = serde_json::json!({
            "reconstruction": args.reconstruction, "reference": args.reference,
            "threshold_m": args.threshold, "spacing_m": spacing, "distance_cap_m": cap,
            "accuracy_m": c.accuracy, "completeness_m": c.completeness,
            "precision": c.precision, "recall": c.recall, "f_score": c.f_score,
            "points_reconstruction": c.points_a, "points_reference": c.points_b,
        });
        write_atomic(path, serde_json::to_string_pretty(&json)?.as_bytes())?;
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct RenderMeshArgs {
    /// Meshes (PLY), drawn side by side from one viewpoint (the first mesh's
    /// automatic view: its bounding box from above and in front).
    #[arg(required = true)]
    meshes: Vec<PathBuf>,
    /// Picture to write (PNG).
    #[arg(long)]
    out: PathBuf,
    /// Width of each view, pixels.
    #[arg(long, default_value_t = 480)]
    width: usize,
    /// Height of each view, pixels.
    #[arg(long, default_value_t = 360)]
    height: usize,
}

pub fn render_mesh(args: &RenderMeshArgs) -> Result<()> {
    let meshes: Vec<Mesh> = args.meshes.iter().map(read_mesh).collect::<Result<_>>()?;
    let (w, h) = (args.width, args.height);
    let camera = auto_camera(&meshes[0], w, h)?;
    let mut views = Vec::new();
    for (mesh, path) in meshes.iter().zip(&args.meshes) {
        let rgb = render(mesh, w, h, Some(camera))?;
        let mut picture = Picture::new(w, h);
        picture.rgb = rgb;
        let label = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        picture.text(6, 6, &label, 2, [255, 255, 255]);
        views.push(picture);
    }
    let row = Picture::row(&views.iter().collect::<Vec<_>>(), 4);
    write_atomic(&args.out, &png_rgb8(row.width, row.height, &row.rgb)?)?;
    println!("wrote {}", args.out.display());
    Ok(())
}
