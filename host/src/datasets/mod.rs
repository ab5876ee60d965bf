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

pub mod centres;
pub mod demon;
pub mod middlebury;
pub mod redwood;
pub mod scannet;
pub mod seven_scenes;
pub mod slambook;
pub mod tum;
pub mod tuples;

use crate::io::{read_rgb8, FrameEntry, Manifest, SkippedFrame, Tuple, MANIFEST_VERSION};
use anyhow::{bail, ensure, Context, Result};
use std::path::{Path, PathBuf};
use std::str::FromStr;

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

/// A frame with the optional manifest fields absent: depth (if the file exists) in
/// units of `depth_scale` metres.
pub(crate) fn frame(
    image: &Path,
    depth: &Path,
    depth_scale: f64,
    k: [f64; 4],
    pose: [[f64; 4]; 4],
) -> Result<FrameEntry> {
    Ok(FrameEntry {
        image: path_string(image)?,
        depth: if depth.is_file() {
            Some(path_string(depth)?)
        } else {
            None
        },
        depth_scale,
        depth_invalid: None,
        depth_k: None,
        depth_from_disparity: None,
        depth_range: None,
        k,
        pose,
    })
}

/// `fx fy cx cy` from the text file `dir/name`, or `default` when there is none.
pub(crate) fn intrinsics_file(dir: &Path, name: &str, default: [f64; 4]) -> Result<[f64; 4]> {
    match std::fs::read_to_string(dir.join(name)) {
        Ok(t) => match numbers(&t)
            .with_context(|| format!("in {name}"))?
            .as_slice()
        {
            &[fx, fy, cx, cy] => {
                let positive = |v: f64| v.is_finite() && v > 0.0;
                ensure!(
                    positive(fx) && positive(fy) && cx.is_finite() && cy.is_finite(),
                    "{name}: fx {fx}, fy {fy} must be finite and > 0, cx {cx}, cy {cy} finite"
                );
                Ok([fx, fy, cx, cy])
            }
            _ => bail!("{name} must hold `fx fy cx cy`"),
        },
        Err(_) => {
            note(format!(
                "note: no {name} in {}: using the data set's published intrinsics fx fy cx cy = {default:?}",
                dir.display()
            ));
            Ok(default)
        }
    }
}

/// Parses whitespace-separated numbers.
pub(crate) fn numbers(text: &str) -> Result<Vec<f64>> {
    text.split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .with_context(|| format!("`{t}` is not a number"))
        })
        .collect()
}

/// A 4x4 row-major matrix from 16 numbers in a text file.
pub(crate) fn read_matrix4(path: &Path) -> Result<[[f64; 4]; 4]> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    matrix4(&numbers(&text).with_context(|| format!("in {}", path.display()))?)
        .with_context(|| format!("in {}", path.display()))
}

/// The first 16 numbers as a row-major 4x4 matrix.
pub(crate) fn matrix4(v: &[f64]) -> Result<[[f64; 4]; 4]> {
    if v.len() < 16 {
        bail!("a 4x4 matrix needs 16 numbers, found {}", v.len());
    }
    let mut m = [[0.0; 4]; 4];
    for (i, row) in m.iter_mut().enumerate() {
        row.copy_from_slice(&v[4 * i..4 * i + 4]);
    }
    Ok(m)
}

/// Refuses a pose (4x4) that is not rigid, by the core's own rule
/// ([`corrdepth_core::geometry::Pose::from_matrix`], tolerance
/// [`corrdepth_core::geometry::ROTATION_TOL`]), so that an import refuses what
/// `estimate` would: a non-finite entry, a rotation block that is not orthonormal
/// (scaled, sheared), a reflection, or a last row other than `0 0 0 1`.
pub fn check_rigid(m: &[[f64; 4]; 4]) -> Result<()> {
    let m32 = m.map(|row| row.map(|v| v as f32));
    match corrdepth_core::geometry::Pose::from_matrix(&m32, 0) {
        Ok(_) => Ok(()),
        Err(corrdepth_core::Error::BadPose { what, .. }) => bail!(
            "the pose is not rigid: {what} (tolerance {})",
            corrdepth_core::geometry::ROTATION_TOL
        ),
        Err(e) => bail!("the pose is refused: {e}"),
    }
}

/// Refuses a 3x3 K (row-major, 9 numbers) the manifest's `fx fy cx cy` cannot
/// represent: fx or fy not finite and > 0, a skew, or a last row other than `0 0 1`.
pub fn check_intrinsics_matrix(v: &[f64]) -> Result<()> {
    ensure!(v.len() == 9, "a 3x3 K needs 9 numbers, found {}", v.len());
    ensure!(
        v.iter().all(|x| x.is_finite()),
        "K has a non-finite entry: {v:?}"
    );
    ensure!(
        v[0] > 0.0 && v[4] > 0.0,
        "K needs fx > 0 and fy > 0, found fx = {} and fy = {}",
        v[0],
        v[4]
    );
    ensure!(
        v[1] == 0.0,
        "K has a skew term ({} at row 1, column 2): only fx, fy, cx, cy are supported",
        v[1]
    );
    ensure!(
        v[3] == 0.0 && v[6..9] == [0.0, 0.0, 1.0],
        "K's lower rows are [{}, {}, {}] and {:?}: an upper-triangular K with last row 0 0 1 \
         is needed",
        v[3],
        v[4],
        v[5],
        &v[6..9]
    );
    Ok(())
}

/// Camera-to-world from a translation and a unit quaternion `(qx, qy, qz, qw)`
/// (normalised here), as TUM's `groundtruth.txt` stores them.
pub fn pose_from_quaternion(t: [f64; 3], q: [f64; 4]) -> Result<[[f64; 4]; 4]> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(n > 1e-9 && n.is_finite()) || t.iter().any(|v| !v.is_finite()) {
        bail!("degenerate pose: translation {t:?}, quaternion {q:?}");
    }
    let [x, y, z, w] = q.map(|v| v / n);
    Ok([
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
            t[0],
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
            t[1],
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
            t[2],
        ],
        [0.0, 0.0, 0.0, 1.0],
    ])
}

/// Intrinsics `(fx, fy, cx, cy)` from the upper-left 3x3 of a row-major matrix.
pub(crate) fn intrinsics_of(m: &[[f64; 4]; 4]) -> [f64; 4] {
    [m[0][0], m[1][1], m[0][2], m[1][2]]
}

/// A path as the manifest stores it (absolute, UTF-8).
pub(crate) fn path_string(p: &Path) -> Result<String> {
    p.to_str()
        .map(str::to_string)
        .with_context(|| format!("path {} is not UTF-8", p.display()))
}

/// The file names in `dir` ending in one of `exts`, sorted.
pub(crate) fn files_with(dir: &Path, exts: &[&str]) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| exts.contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    v.sort();
    Ok(v)
}

/// Frames named by a number (`123.jpg`) sorted by that number, not by text.
pub(crate) fn sort_numerically(v: &mut [PathBuf]) {
    v.sort_by_key(|p| {
        p.file_stem()
            .and_then(|s| s.to_str())
            .and_then(|s| s.parse::<u64>().ok())
            .unwrap_or(u64::MAX)
    });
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

    /// `fx fy cx cy` files: read when valid, refused when fx or fy is not
    /// finite and positive, the default (with a note) when absent.
    #[test]
    fn intrinsics_files_are_checked() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let default = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(
            intrinsics_file(d, "intrinsics.txt", default).unwrap(),
            default
        );
        std::fs::write(d.join("intrinsics.txt"), "500 501 320 240").unwrap();
        assert_eq!(
            intrinsics_file(d, "intrinsics.txt", default).unwrap(),
            [500.0, 501.0, 320.0, 240.0]
        );
        for bad in [
            "0 500 320 240",
            "500 nan 320 240",
            "500 500 inf 240",
            "500 500 320",
        ] {
            std::fs::write(d.join("intrinsics.txt"), bad).unwrap();
            assert!(
                intrinsics_file(d, "intrinsics.txt", default).is_err(),
                "{bad}"
            );
        }
    }
}
