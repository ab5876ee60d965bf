//! `corrdepth video`: streaming depth along a sequence with the core's frame ring
//! ([`corrdepth_core::engine::stream`]): keyframes chosen from the poses
//! ([`corrdepth_host::video`]), each frame encoded once.
//!
//! Writes into `--out`:
//! ```text
//! manifest.json            the processed frames at the network's resolution, with
//!                          the estimated depth as their depth (corrdepth fuse reads it)
//! frames/NNNNNN.png        the frame, fitted to the network's size
//! frames/NNNNNN.depth.png  estimated depth, 16-bit millimetres (0 = none)
//! frames/NNNNNN.depth_color.png  image | estimate | ground truth (one colour scale; as estimate names it)
//! metrics.csv              per frame: keyframe, sources, AbsRel, δ<1.25, ... (with ground truth)
//! summary.json             the sequence: frames, keyframes, frames per second, mean metrics
//! ```

use super::{bar, load_weights, make_core, warn_untrained, BackendArgs, WeightArgs};
use anyhow::{bail, Context, Result};
use corrdepth_core::engine::stream::{Stream, MAX_KEYFRAMES};
use corrdepth_core::engine::{Input, NoTaps};
use corrdepth_core::Engine;
use corrdepth_host::corenet::{to_rgb8, CoreNet};
use corrdepth_host::datasets::open_sequence;
use corrdepth_host::datasets::tuples::parse_range;
use corrdepth_host::io::{
    load_view, png_gray16, png_rgb8, write_all_atomic, FrameEntry, Manifest, StagedDir, Tuple,
    View, MANIFEST_VERSION,
};
use corrdepth_host::metrics::{compute, Metrics};
use corrdepth_host::pipeline::{check_depth, millimetres};
use corrdepth_host::reference::cameras;
use corrdepth_host::split::HelperArena;
use corrdepth_host::video::{KeyframePolicy, Pose};
use corrdepth_host::viz::{depth_picture, depth_range, Picture};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
pub struct VideoArgs {
    /// The sequence: an imported scene or a dataset folder (frames in time order).
    #[arg(long)]
    scene: PathBuf,
    /// Output folder (module docs).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    net: WeightArgs,
    #[command(flatten)]
    backend: BackendArgs,
    /// Frames A..B (inclusive, indices into the scene's frames); default all.
    #[arg(long)]
    frames: Option<String>,
    /// Process every N-th frame of the range.
    #[arg(long, default_value_t = 1)]
    every: usize,
    /// A new keyframe when the camera centre moved this far from the last, metres.
    #[arg(long, default_value_t = 0.1)]
    keyframe_baseline: f64,
    /// ... or its orientation turned this far, degrees.
    #[arg(long, default_value_t = 15.0)]
    keyframe_rotation: f64,
    /// A usable source is at least this far from the frame, metres...
    #[arg(long, default_value_t = 0.05)]
    min_source_baseline: f64,
    /// ... at most this far, metres ...
    #[arg(long, default_value_t = 1.0)]
    max_source_baseline: f64,
    /// ... and turned at most this far, degrees. A frame estimated from a
    /// source outside these limits gets a warning (no usable parallax or no
    /// overlap: the estimate may be poor).
    #[arg(long, default_value_t = 30.0)]
    max_source_rotation: f64,
    /// Keyframes the ring holds.
    #[arg(long, default_value_t = 4)]
    keyframes: usize,
    /// Encode every source again for each frame (one-shot `Engine::run`), to
    /// compare speed; the depth is the same bit for bit.
    #[arg(long)]
    no_cache: bool,
    /// Threads per inference: 2 runs part of the encoders and half of the source
    /// views' flow stage on a second thread (`Engine::run_split`), 1 runs
    /// everything on one. Default: 2 where the machine has two or more cores. The
    /// depth is the same bit for bit.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=2))]
    threads: Option<u32>,
}

impl VideoArgs {
    /// Whether each inference is split over two threads (see `--threads`).
    fn split(&self) -> bool {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        self.threads.map_or(cores >= 2, |n| n >= 2)
    }
}

/// One processed frame.
struct FrameResult {
    index: usize,
    keyframe: bool,
    sources: Vec<usize>,
    metrics: Option<Metrics>,
    entry: FrameEntry,
}

pub fn run(args: &VideoArgs) -> Result<()> {
    if args.backend.backend != "core" {
        bail!("video streams on the core engine: use --backend core (the default)");
    }
    let weights = load_weights(&args.net)?;
    let (manifest, dir) = open_sequence(&args.scene)?;
    let indices = frame_indices(&manifest, args)?;
    let core = make_core(&weights, &args.net, &args.backend)?.context("no core network")?;
    let policy = KeyframePolicy {
        baseline: args.keyframe_baseline,
        rotation: args.keyframe_rotation,
        min_source_baseline: args.min_source_baseline,
        max_source_baseline: args.max_source_baseline,
        max_source_rotation: args.max_source_rotation,
    };
    let started = Instant::now();
    // The whole output commits at once (io::StagedDir): a killed run leaves the
    // previous one intact, never a mix.
    let staged = StagedDir::begin(&args.out, "summary.json")?;
    let (results, seconds) = stream_frames(
        &core,
        &manifest,
        &dir,
        &indices,
        &policy,
        args,
        staged.path(),
    )?;
    write_sequence(&results, &core, staged.path(), (seconds, args.split()))?;
    staged.commit()?;
    let estimated = results.iter().filter(|r| !r.sources.is_empty()).count();
    println!(
        "{estimated} of {} frames estimated ({} keyframes) in {:.1} s of network time, {:.2} frames/s ({}, {}); total {:.1} s; wrote {}",
        results.len(),
        results.iter().filter(|r| r.keyframe).count(),
        seconds,
        estimated as f64 / seconds.max(1e-9),
        if args.no_cache { "no cache: every source encoded again" } else { "cached features" },
        if args.split() { "two threads per inference" } else { "one thread" },
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    if let Some(mean) = Metrics::mean(&results.iter().filter_map(|r| r.metrics).collect::<Vec<_>>())
    {
        println!(
            "sequence AbsRel {:.4}, d<1.25 {:.1}%",
            mean.abs_rel,
            100.0 * mean.delta1
        );
    }
    warn_untrained(&weights);
    Ok(())
}

/// The manifest frames the run processes, in order.
fn frame_indices(manifest: &Manifest, args: &VideoArgs) -> Result<Vec<usize>> {
    let count = manifest.frames.len();
    let (first, last) = match &args.frames {
        Some(range) => parse_range(range)?,
        None => (0, count.saturating_sub(1)),
    };
    if count == 0 || last >= count {
        bail!("--frames {first}..{last}: the scene has {count} frames");
    }
    if args.every == 0 {
        bail!("--every must be at least 1");
    }
    Ok((first..=last).step_by(args.every).collect())
}

/// Warns (above the progress bar) when a frame's sources include one outside the
/// policy's usable baselines and rotation.
fn warn_unusable(
    progress: &indicatif::ProgressBar,
    policy: &KeyframePolicy,
    index: usize,
    pose: &Pose,
    ids: &[u32],
    poses: &[(u32, Pose)],
) {
    let bad: Vec<String> = ids
        .iter()
        .filter_map(|id| poses.iter().find(|(i, _)| i == id))
        .filter(|(_, p)| !policy.usable(pose, p))
        .map(|(id, p)| {
            format!(
                "keyframe {id} at {:.3} m, {:.0} deg",
                corrdepth_host::video::baseline(pose, p),
                corrdepth_host::video::rotation_degrees(pose, p)
            )
        })
        .collect();
    if !bad.is_empty() {
        super::say(progress, format!(
            "warning: frame {index}: no usable source (baseline {}..{} m, rotation <= {} deg) for {}; the estimate may be poor",
            policy.min_source_baseline,
            policy.max_source_baseline,
            policy.max_source_rotation,
            bad.join(", ")
        ));
    }
}

/// A keyframe in the ring: its frame index, camera and (for --no-cache) image.
struct Cached {
    id: u32,
    pose: Pose,
    k: [f64; 4],
    rgb8: Vec<u8>,
}

/// Runs the sequence; returns the frames and the seconds spent in the network.
fn stream_frames(
    core: &CoreNet,
    manifest: &Manifest,
    dir: &Path,
    indices: &[usize],
    policy: &KeyframePolicy,
    args: &VideoArgs,
    out: &Path,
) -> Result<(Vec<FrameResult>, f64)> {
    let engine = core.engine();
    let spec = *engine.spec();
    let views = spec.views as usize;
    if args.keyframes < views || args.keyframes > MAX_KEYFRAMES {
        bail!("--keyframes must be {views} to {MAX_KEYFRAMES} (the spec reads {views} sources)");
    }
    let mut arena = vec![0u8; Stream::arena_len(&spec, engine.precision(), args.keyframes)];
    let mut ring = Stream::new(engine, &mut arena, args.keyframes).map_err(core_error)?;
    let mut helper = args.split().then(|| HelperArena::new(engine)).transpose()?;
    let mut one_shot = if args.no_cache {
        vec![0u8; Engine::arena_len(&spec, engine.precision())]
    } else {
        Vec::new()
    };
    let mut cached: Vec<Cached> = Vec::new();
    let progress = bar(indices.len() as u64, "video");
    let (mut results, mut seconds) = (Vec::new(), 0.0);
    for (n, &index) in indices.iter().enumerate() {
        let view = load_view(manifest, dir, index)?.fit(spec.width as usize, spec.height as usize);
        let rgb8 = to_rgb8(&view.rgb);
        let poses: Vec<(u32, Pose)> = cached.iter().map(|c| (c.id, c.pose)).collect();
        let sources = policy.sources(&view.pose, &poses, views);
        if let Some(ids) = &sources {
            warn_unusable(&progress, policy, index, &view.pose, ids, &poses);
        }
        let keyframe =
            sources.is_none() || policy.is_keyframe(&view.pose, cached.last().map(|c| &c.pose));
        let id = index as u32;
        let timer = Instant::now();
        let depth = match &sources {
            None if args.no_cache => None,
            None => {
                ring.add(id, &rgb8).map_err(core_error)?;
                None
            }
            Some(ids) => {
                let chosen: Vec<&Cached> = ids
                    .iter()
                    .filter_map(|s| cached.iter().find(|c| c.id == *s))
                    .collect();
                let keep = keyframe.then_some(id);
                let run = Run {
                    engine,
                    view: &view,
                    rgb8: &rgb8,
                    sources: &chosen,
                };
                let depth = if args.no_cache {
                    run.one_shot(&mut one_shot, helper.as_mut())
                } else {
                    run.streamed(&mut ring, ids, keep, helper.as_mut())
                };
                let depth = depth.and_then(|d| check_depth(&d).map(|()| d));
                Some(depth.with_context(|| format!("frame {index}"))?)
            }
        };
        seconds += timer.elapsed().as_secs_f64();
        let (entry, metrics) = write_frame(&view, depth.as_deref(), index, out)?;
        corrdepth_host::io::kill_point(&format!("video-frame-{}", results.len()));
        if keyframe {
            cached.push(Cached {
                id,
                pose: view.pose,
                k: view.k,
                rgb8,
            });
            if cached.len() > args.keyframes {
                cached.remove(0);
            }
        }
        results.push(FrameResult {
            index,
            keyframe,
            sources: sources
                .unwrap_or_default()
                .iter()
                .map(|&s| s as usize)
                .collect(),
            metrics,
            entry,
        });
        progress.set_position(n as u64 + 1);
        progress.set_message(format!(
            "video {:.2} frames/s",
            (n + 1) as f64 / seconds.max(1e-9)
        ));
    }
    progress.finish_and_clear();
    Ok((results, seconds))
}

fn core_error(e: corrdepth_core::Error) -> anyhow::Error {
    anyhow::anyhow!("core engine: {e}")
}

/// One frame's inference: the frame and its chosen cached sources.
struct Run<'r> {
    engine: &'r Engine<'r>,
    view: &'r View,
    rgb8: &'r [u8],
    sources: &'r [&'r Cached],
}

impl Run<'_> {
    fn cameras(&self) -> Result<corrdepth_core::geometry::Cameras> {
        let k: Vec<[f64; 4]> = std::iter::once(self.view.k)
            .chain(self.sources.iter().map(|c| c.k))
            .collect();
        let poses: Vec<Pose> = std::iter::once(self.view.pose)
            .chain(self.sources.iter().map(|c| c.pose))
            .collect();
        cameras(&k, &poses)
    }

    /// From the ring: the frame encoded once, the sources' features cached; with
    /// `keep` its features join the ring. With `helper`, on two threads.
    fn streamed(
        &self,
        ring: &mut Stream<'_, '_, '_>,
        ids: &[u32],
        keep: Option<u32>,
        helper: Option<&mut HelperArena>,
    ) -> Result<Vec<f32>> {
        let mut depth = vec![0f32; self.view.width * self.view.height];
        let cams = self.cameras()?;
        match helper {
            Some(h) => {
                ring.estimate_split(&mut h.helper(), self.rgb8, &cams, ids, keep, &mut depth)
            }
            None => ring.estimate(self.rgb8, &cams, ids, keep, &mut depth, &mut NoTaps),
        }
        .map_err(core_error)?;
        Ok(depth)
    }

    /// One-shot `Engine::run`: every image encoded again. With `helper`, on two
    /// threads.
    fn one_shot(&self, arena: &mut [u8], helper: Option<&mut HelperArena>) -> Result<Vec<f32>> {
        let mut depth = vec![0f32; self.view.width * self.view.height];
        let images: Vec<&[u8]> = std::iter::once(self.rgb8)
            .chain(self.sources.iter().map(|c| c.rgb8.as_slice()))
            .collect();
        let cams = self.cameras()?;
        let input = Input {
            images: &images,
            cameras: &cams,
        };
        match helper {
            Some(h) => self
                .engine
                .run_split(arena, &mut h.helper(), &input, &mut depth),
            None => self.engine.run(arena, &input, &mut depth, &mut NoTaps),
        }
        .map_err(core_error)?;
        Ok(depth)
    }
}

/// Writes one frame's pictures (atomically, together) and returns its manifest
/// entry (relative to the output folder) and its metrics against ground truth.
fn write_frame(
    view: &View,
    depth: Option<&[f32]>,
    index: usize,
    out: &Path,
) -> Result<(FrameEntry, Option<Metrics>)> {
    let (w, h) = (view.width, view.height);
    let stem = format!("frames/{index:06}");
    let rgb8 = to_rgb8(&view.rgb);
    let mut files: Vec<(PathBuf, Vec<u8>)> =
        vec![(out.join(format!("{stem}.png")), png_rgb8(w, h, &rgb8)?)];
    let mut metrics = None;
    if let Some(depth) = depth {
        files.push((
            out.join(format!("{stem}.depth.png")),
            png_gray16(w, h, &millimetres(depth))?,
        ));
        let range = view
            .depth
            .as_deref()
            .and_then(depth_range)
            .or_else(|| depth_range(depth))
            .unwrap_or((0.1, 10.0));
        let mut row = vec![
            Picture::from_rgb_f32(w, h, &view.rgb),
            depth_picture(w, h, depth, range),
        ];
        if let Some(gt) = &view.depth {
            row.push(depth_picture(w, h, gt, range));
            metrics = compute(depth, gt);
        }
        let picture = Picture::row(&row.iter().collect::<Vec<_>>(), 4);
        files.push((
            out.join(format!("{stem}.depth_color.png")),
            png_rgb8(picture.width, picture.height, &picture.rgb)?,
        ));
    }
    let list: Vec<(PathBuf, &[u8])> = files
        .iter()
        .map(|(p, b)| (p.clone(), b.as_slice()))
        .collect();
    write_all_atomic(&list)?;
    let entry = FrameEntry {
        image: format!("{stem}.png"),
        depth: depth.map(|_| format!("{stem}.depth.png")),
        depth_scale: 0.001,
        depth_invalid: None,
        depth_k: None,
        depth_from_disparity: None,
        depth_range: None,
        k: view.k,
        pose: view.pose,
    };
    Ok((entry, metrics))
}

/// manifest.json, metrics.csv and summary.json, written together.
/// The output files; `seconds` of network time, on two threads per inference
/// when `split`.
fn write_sequence(
    results: &[FrameResult],
    core: &CoreNet,
    out: &Path,
    (seconds, split): (f64, bool),
) -> Result<()> {
    let spec = *core.engine().spec();
    let position = |index: usize| results.iter().position(|r| r.index == index);
    let tuples = results
        .iter()
        .enumerate()
        .filter(|(_, r)| !r.sources.is_empty())
        .map(|(i, r)| Tuple {
            reference: i,
            sources: r.sources.iter().filter_map(|&s| position(s)).collect(),
        })
        .collect();
    let manifest = Manifest {
        version: MANIFEST_VERSION,
        width: spec.width as usize,
        height: spec.height as usize,
        seed: None,
        frames: results.iter().map(|r| r.entry.clone()).collect(),
        tuples,
        skipped: Vec::new(),
    };
    let mut csv = String::from("frame,keyframe,sources,abs_rel,abs,rmse,delta1,delta2,delta3\n");
    for r in results {
        let sources: Vec<String> = r.sources.iter().map(usize::to_string).collect();
        let m = r.metrics.map_or(",,,,,".to_string(), |m| {
            format!(
                "{:.5},{:.5},{:.5},{:.4},{:.4},{:.4}",
                m.abs_rel, m.abs, m.rmse, m.delta1, m.delta2, m.delta3
            )
        });
        csv += &format!(
            "{},{},{},{m}\n",
            r.index,
            r.keyframe as u8,
            sources.join(" ")
        );
    }
    let estimated = results.iter().filter(|r| !r.sources.is_empty()).count();
    let metrics: Vec<Metrics> = results.iter().filter_map(|r| r.metrics).collect();
    let summary = serde_json::json!({
        "frames": results.len(),
        "estimated": estimated,
        "keyframes": results.iter().filter(|r| r.keyframe).count(),
        "network_seconds": seconds,
        "frames_per_second": estimated as f64 / seconds.max(1e-9),
        "threads_per_inference": if split { 2 } else { 1 },
        "mean": Metrics::mean(&metrics),
    });
    write_all_atomic(&[
        (
            out.join("manifest.json"),
            serde_json::to_string_pretty(&manifest)?.as_bytes(),
        ),
        (out.join("metrics.csv"), csv.as_bytes()),
        (
            out.join("summary.json"),
            serde_json::to_string_pretty(&summary)?.as_bytes(),
        ),
    ])
}
