//! Loaders for the layouts real RGB-D captures come in, each producing the one
//! manifest model of [`crate::io`] (frames with image, depth, intrinsics and a
//! camera-to-world pose; tuples chosen from the poses by [`tuples`]).
//!
//! | format | layout | depth |
//! |---|---|---|
//! | `7scenes` ([`seven_scenes`]) | `frame-XXXXXX.{color.png\|color.jpg,depth.png,pose.txt}`, optional `camera-intrinsics.txt` | mm, 0 and 65535 = no value |
//! | `tum` ([`tum`]) | `rgb.txt`, `depth.txt`, `groundtruth.txt` (timestamps associated, quaternion poses) | 1/5000 m |
//! | `scannet` ([`scannet`]) | exported `color/N.jpg`, `depth/N.png`, `pose/N.txt`, `intrinsic/intrinsic_{color,depth}.txt` | mm, resampled onto the colour grid |
//! | `redwood` ([`redwood`]) | a `.log` trajectory, an Open3D intrinsics `.json`, `image/` (or `color/`, `rgb/`) and `depth/` | mm |
//! | `slambook` ([`slambook`]) | `color/N.png`, `depth/N.pgm`, `pose.txt` (`t q` per line) | mm (PGM) |
//! | `middlebury` ([`middlebury`]) | a rectified pair: `im0.png`, `im1.png`, `disp0.pfm`, `calib.txt` (ETH3D two-view too) | from disparity |
//! | `demon` ([`demon`]) | DeMoN's two-view test pairs: sample folders with `0000.jpg`, `0001.jpg`, `*.depth.png`, `cam.txt`, world-to-camera `poses.txt` | 16-bit, the set's scale |
//!
//! Manifests written by `corrdepth import` point at the original files by absolute
//! path (no copies). Wherever a command takes `--scene`, a dataset folder can be
//! given directly ([`open_scene`]): its format is detected and the default tuple
//! selection ([`tuples::Selection::default`]) applies.

pub mod camera;
pub mod centres;
pub mod demon;
pub mod middlebury;
pub mod parse;
pub mod redwood;
pub mod scannet;
pub mod seven_scenes;
pub mod slambook;
pub mod tum;
pub mod tuples;

use crate::io::{read_rgb8, FrameEntry, Manifest, SkippedFrame, Tuple, MANIFEST_VERSION};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::str::FromStr;

pub use camera::{check_intrinsics_matrix, check_rigid, pose_from_quaternion};
pub use tuples::{select_tuples, Selection, Sides};

/// A dataset layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// Microsoft 7-Scenes sequence folders.
    SevenScenes,
    /// TUM RGB-D sequences.
    Tum,
    /// ScanNet's exported frames (the `SensReader` output).
    ScanNet,
    /// Redwood / ICL-NUIM / Open3D: `.log` trajectory plus intrinsics JSON.
    Redwood,
    /// slambook's RGB-D folders (`color/`, `depth/*.pgm`, `pose.txt`).
    Slambook,
    /// A rectified stereo pair in the Middlebury / ETH3D layout.
    Middlebury,
    /// DeMoN's two-view test pairs (one set: `sun3d`, `rgbd`, `scenes11` or `mvs`).
    Demon,
}

impl FromStr for Format {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Format> {
        Ok(match s {
            "7scenes" => Format::SevenScenes,
            "tum" => Format::Tum,
            "scannet" => Format::ScanNet,
            "redwood" | "icl" => Format::Redwood,
            "slambook" => Format::Slambook,
            "middlebury" | "eth3d" => Format::Middlebury,
            "demon" => Format::Demon,
            other => bail!("unknown format `{other}`: use {FORMAT_NAMES}"),
        })
    }
}

/// The format names `corrdepth import --format` takes.
pub const FORMAT_NAMES: &str = "7scenes, tum, scannet, redwood, slambook, middlebury or demon";

/// The layout of a dataset folder, recognised by its files; `None` if none fits.
pub fn detect(dir: &Path) -> Option<Format> {
    if seven_scenes::looks_like(dir) {
        Some(Format::SevenScenes)
    } else if dir.join("rgb.txt").is_file() && dir.join("groundtruth.txt").is_file() {
        Some(Format::Tum)
    } else if dir.join("pose").is_dir() && dir.join("intrinsic").is_dir() {
        Some(Format::ScanNet)
    } else if redwood::find_log(dir).is_ok() {
        Some(Format::Redwood)
    } else if dir.join("pose.txt").is_file() && dir.join("color").is_dir() {
        Some(Format::Slambook)
    } else if dir.join("calib.txt").is_file() && dir.join("im0.png").is_file() {
        Some(Format::Middlebury)
    } else if demon::looks_like(dir) {
        Some(Format::Demon)
    } else {
        None
    }
}

/// What a loader read from a dataset folder.
#[derive(Clone, Debug, Default)]
pub struct Loaded {
    /// Every usable frame, in capture order, with absolute paths.
    pub frames: Vec<FrameEntry>,
    /// The frames left out, and why.
    pub skipped: Vec<SkippedFrame>,
}

/// Every frame of a dataset folder, in capture order, with absolute paths, and the
/// frames the loader skipped. (DeMoN sets: both views of every sample, with the
/// table's depth scale; their tuples come from [`import_demon`].)
pub fn read_frames(format: Format, dir: &Path) -> Result<Loaded> {
    let dir = dir
        .canonicalize()
        .with_context(|| format!("cannot open dataset folder {}", dir.display()))?;
    let plain = |frames: Result<Vec<FrameEntry>>| {
        frames.map(|frames| Loaded {
            frames,
            ..Loaded::default()
        })
    };
    take_notes(); // none left from an earlier read
    let loaded = match format {
        Format::SevenScenes => seven_scenes::read(&dir),
        Format::Tum => plain(tum::read(&dir)),
        Format::ScanNet => plain(scannet::read(&dir)),
        Format::Redwood => plain(redwood::read(&dir)),
        Format::Slambook => plain(slambook::read(&dir)),
        Format::Middlebury => plain(middlebury::read(&dir)),
        Format::Demon => plain(demon::read(&dir, &Default::default()).map(|(f, _)| f)),
    }
    .with_context(|| format!("reading {} as {format:?}", dir.display()))?;
    let mut loaded = loaded;
    screen_poses(&mut loaded)?;
    let notes = take_notes();
    if loaded.frames.is_empty() {
        bail!(
            "no frames found in {} ({format:?} layout){}",
            dir.display(),
            skipped_summary(&loaded.skipped)
        );
    }
    for line in notes {
        eprintln!("{line}");
    }
    Ok(loaded)
}

/// Notes a loader makes while reading (which defaults it used), printed by
/// [`read_frames`] once the read succeeds, so that a failing command's stderr is
/// its one error line.
static NOTES: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());

/// Queues a note for [`read_frames`] to print.
pub(crate) fn note(line: String) {
    if let Ok(mut notes) = NOTES.lock() {
        notes.push(line);
    }
}

/// Takes the queued notes.
fn take_notes() -> Vec<String> {
    NOTES
        .lock()
        .map(|mut n| std::mem::take(&mut *n))
        .unwrap_or_default()
}

/// Every format's poses by one rule: a frame whose pose has a non-finite entry
/// is skipped and listed (the loader could not place it); a finite pose that is
/// not rigid ([`check_rigid`]) fails the import, naming the frame's image.
fn screen_poses(loaded: &mut Loaded) -> Result<()> {
    let mut kept = Vec::with_capacity(loaded.frames.len());
    for f in loaded.frames.drain(..) {
        if f.pose.iter().flatten().all(|v| v.is_finite()) {
            check_rigid(&f.pose).with_context(|| format!("the pose of {}", f.image))?;
            kept.push(f);
        } else {
            loaded.skipped.push(SkippedFrame {
                frame: f.image.clone(),
                reason: "the pose has a non-finite entry".into(),
            });
        }
    }
    loaded.frames = kept;
    Ok(())
}

/// ": N skipped (first: why)" for an error message, or "" when none was skipped.
fn skipped_summary(skipped: &[SkippedFrame]) -> String {
    match skipped.first() {
        Some(s) => format!(
            ": {} frame(s) skipped, e.g. {}: {}",
            skipped.len(),
            s.frame,
            s.reason
        ),
        None => String::new(),
    }
}

/// Imports a dataset folder: its frames and the tuples chosen by `sel`, as a
/// manifest whose paths are absolute (written next to nothing; see `corrdepth import`).
/// The manifest keeps only the frames that some tuple uses, and lists the frames
/// the loader skipped. A DeMoN set takes its pairs as tuples ([`import_demon`]).
pub fn import(format: Format, dir: &Path, sel: &Selection) -> Result<Manifest> {
    if format == Format::Demon {
        return import_demon(dir, &demon::DemonOptions::default(), sel);
    }
    let loaded = read_frames(format, dir)?;
    let tuples = select_tuples(&loaded.frames, sel)?;
    if tuples.is_empty() {
        bail!(
            "no tuple fits the selection ({}) in {}{}",
            sel.describe(),
            dir.display(),
            skipped_summary(&loaded.skipped)
        );
    }
    let tuples = tuples
        .into_iter()
        .map(|t| Tuple {
            reference: t.reference,
            sources: t.sources,
        })
        .collect();
    manifest_of(&loaded.frames, tuples, loaded.skipped)
}

/// Imports a DeMoN set folder ([`demon`]): one tuple per sample, its one source
/// repeated to `sel.sources` when `sel.repeat_sources` (the other selection fields
/// do not apply to fixed pairs).
pub fn import_demon(
    dir: &Path,
    options: &demon::DemonOptions,
    sel: &Selection,
) -> Result<Manifest> {
    let canonical = dir
        .canonicalize()
        .with_context(|| format!("cannot open dataset folder {}", dir.display()))?;
    let (frames, mut tuples) = demon::read(&canonical, options)
        .with_context(|| format!("reading {} as a DeMoN set", dir.display()))?;
    if tuples.is_empty() {
        bail!("no sample folders in {} (DeMoN layout)", dir.display());
    }
    if sel.repeat_sources {
        for t in &mut tuples {
            while t.sources.len() < sel.sources {
                t.sources.push(t.sources[t.sources.len() - 1]);
            }
        }
    }
    manifest_of(&frames, tuples, Vec::new())
}

/// A manifest of the frames the tuples use (in their original order, renumbered),
/// sized by the first used frame's image.
fn manifest_of(
    frames: &[FrameEntry],
    tuples: Vec<Tuple>,
    skipped: Vec<SkippedFrame>,
) -> Result<Manifest> {
    let mut used: Vec<usize> = tuples
        .iter()
        .flat_map(|t| std::iter::once(t.reference).chain(t.sources.iter().copied()))
        .collect();
    used.sort_unstable();
    used.dedup();
    let index = |i: usize| used.binary_search(&i).unwrap_or(0);
    let tuples = tuples
        .into_iter()
        .map(|t| Tuple {
            reference: index(t.reference),
            sources: t.sources.into_iter().map(index).collect(),
        })
        .collect();
    let first = &frames[used[0]];
    let (w, h, _) = read_rgb8(Path::new(&first.image))?;
    for &i in &used {
        crate::io::check_frame_files(&frames[i], Path::new("/"), (w, h))?;
    }
    let m = Manifest {
        version: MANIFEST_VERSION,
        width: w,
        height: h,
        seed: None,
        frames: used.iter().map(|&i| frames[i].clone()).collect(),
        tuples,
        skipped,
    };
    m.validate()?;
    Ok(m)
}

/// Opens `--scene PATH`: a manifest file, a folder with `manifest.json`, or a dataset
/// folder in one of the [`Format`]s (default tuple selection). Returns the manifest
/// and the folder its relative paths start from.
pub fn open_scene(path: &Path) -> Result<(Manifest, PathBuf)> {
    if path.is_file() || path.join("manifest.json").is_file() {
        return Manifest::load(path);
    }
    match detect(path) {
        Some(f) => Ok((import(f, path, &Selection::default())?, path.to_path_buf())),
        None if path.is_dir() => bail!(
            "{} has no manifest.json and is not a dataset folder of a known layout ({FORMAT_NAMES})",
            path.display()
        ),
        None => bail!("scene {} does not exist", path.display()),
    }
}

/// Opens `--scene PATH` as a sequence (`corrdepth video`, `corrdepth fuse`): a
/// manifest as it is, or every frame of a dataset folder in time order (no
/// tuples). Returns the manifest and the folder its relative paths start from.
pub fn open_sequence(path: &Path) -> Result<(Manifest, PathBuf)> {
    if path.is_file() || path.join("manifest.json").is_file() {
        return Manifest::load(path);
    }
    let Some(format) = detect(path) else {
        return open_scene(path);
    };
    let loaded = read_frames(format, path)?;
    let (w, h, _) = read_rgb8(Path::new(&loaded.frames[0].image))?;
    let m = Manifest {
        version: MANIFEST_VERSION,
        width: w,
        height: h,
        seed: None,
        frames: loaded.frames,
        tuples: Vec::new(),
        skipped: loaded.skipped,
    };
    m.validate()?;
    Ok((m, path.to_path_buf()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One rule for every format's poses: non-finite ones are skipped and
    /// listed, finite non-rigid ones (a scaled rotation) fail naming the image.
    #[test]
    fn poses_are_screened() {
        let frame = |image: &str, pose: [[f64; 4]; 4]| FrameEntry {
            image: image.into(),
            depth: None,
            depth_scale: 1.0,
            depth_invalid: None,
            depth_k: None,
            depth_from_disparity: None,
            depth_range: None,
            k: [1.0, 1.0, 0.0, 0.0],
            pose,
        };
        let eye = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let mut nan = eye;
        nan[0][3] = f64::NAN;
        let mut loaded = Loaded {
            frames: vec![frame("a.png", eye), frame("b.png", nan)],
            ..Loaded::default()
        };
        screen_poses(&mut loaded).unwrap();
        assert_eq!(loaded.frames.len(), 1);
        assert_eq!(loaded.skipped[0].frame, "b.png");
        let mut scaled = eye;
        scaled[0][0] = 1.5;
        let mut loaded = Loaded {
            frames: vec![frame("c.png", scaled)],
            ..Loaded::default()
        };
        let err = format!("{:#}", screen_poses(&mut loaded).unwrap_err());
        assert!(err.contains("c.png") && err.contains("not rigid"), "{err}");
    }
}
