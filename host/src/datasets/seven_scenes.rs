//! Microsoft 7-Scenes sequence folders: `frame-XXXXXX.color.png` (or `.color.jpg`),
//! `frame-XXXXXX.depth.png` (16-bit millimetres; 0 and 65535 = no value) and
//! `frame-XXXXXX.pose.txt` (4x4 camera-to-world, row-major, metres). Intrinsics from
//! `camera-intrinsics.txt` (3x3 K) when present, else the dataset's published
//! fx = fy = 585, cx = 320, cy = 240.
//!
//! Frame numbers may start anywhere and have gaps (SUN3D and 3DMatch exports in
//! this layout start at 935 and step by 1 or 2): frames are read in number order,
//! a number with none of its files is simply not a frame, and a frame with some of
//! its files but no pose or no colour image is skipped and reported
//! ([`Loaded::skipped`]); one without depth is kept (a source view without ground
//! truth; `corrdepth import` reports those it imports).

use super::camera::check_rigid;
use super::parse::{frame, numbers, read_matrix4};
use super::Loaded;
use crate::io::SkippedFrame;
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The intrinsics 7-Scenes publishes for its Kinect colour camera (640x480).
pub const DEFAULT_K: [f64; 4] = [585.0, 585.0, 320.0, 240.0];

/// The files one frame number has.
#[derive(Default)]
struct FrameFiles {
    /// The digits as written (`000935`), for names in messages.
    digits: String,
    colour: Option<PathBuf>,
    depth: Option<PathBuf>,
    pose: Option<PathBuf>,
}

/// The frames of a 7-Scenes sequence folder, in frame-number order.
pub fn read(dir: &Path) -> Result<Loaded> {
    let k = intrinsics(dir)?;
    let mut loaded = Loaded::default();
    for files in numbered_files(dir)?.into_values() {
        let name = format!("frame-{}", files.digits);
        let (Some(pose_path), Some(colour)) = (&files.pose, &files.colour) else {
            let missing = if files.pose.is_none() {
                "no pose file (.pose.txt)"
            } else {
                "no colour image (.color.png or .color.jpg)"
            };
            loaded.skipped.push(SkippedFrame {
                frame: name,
                reason: missing.to_string(),
            });
            continue;
        };
        let pose = read_matrix4(pose_path)?;
        if pose.iter().flatten().any(|v| !v.is_finite()) {
            loaded.skipped.push(SkippedFrame {
                frame: name,
                reason: "the pose has a non-finite entry".to_string(),
            });
            continue;
        }
        check_rigid(&pose).with_context(|| format!("in {}", pose_path.display()))?;
        let depth = files.depth.clone().unwrap_or_default();
        let mut f = frame(colour, &depth, 0.001, k, pose)?;
        f.depth_invalid = Some(65535.0);
        loaded.frames.push(f);
    }
    Ok(loaded)
}

/// Whether `dir` holds at least one `frame-N.pose.txt` (format detection).
pub fn looks_like(dir: &Path) -> bool {
    numbered_files(dir).is_ok_and(|m| m.values().any(|f| f.pose.is_some()))
}

/// `camera-intrinsics.txt` as `fx fy cx cy`, or [`DEFAULT_K`] when there is none.
fn intrinsics(dir: &Path) -> Result<[f64; 4]> {
    let path = dir.join("camera-intrinsics.txt");
    let Ok(text) = std::fs::read_to_string(&path) else {
        super::note(format!(
            "note: no camera-intrinsics.txt in {}: using the published 7-Scenes intrinsics fx fy cx cy = {:?}",
            dir.display(),
            DEFAULT_K
        ));
        return Ok(DEFAULT_K);
    };
    let v = numbers(&text).context("in camera-intrinsics.txt")?;
    if v.len() < 9 {
        bail!(
            "camera-intrinsics.txt needs a 3x3 matrix, found {} numbers",
            v.len()
        );
    }
    super::check_intrinsics_matrix(&v[..9]).context("in camera-intrinsics.txt")?;
    Ok([v[0], v[4], v[2], v[5]])
}

/// The `frame-<digits>.<kind>` files of `dir`, grouped by frame number.
fn numbered_files(dir: &Path) -> Result<BTreeMap<u64, FrameFiles>> {
    let mut frames: BTreeMap<u64, FrameFiles> = BTreeMap::new();
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?;
    for entry in entries.filter_map(|e| e.ok()) {
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some(rest) = name.strip_prefix("frame-") else {
            continue;
        };
        let Some((digits, kind)) = rest.split_once('.') else {
            continue;
        };
        let Ok(number) = digits.parse::<u64>() else {
            continue;
        };
        let slot = frames.entry(number).or_default();
        slot.digits = digits.to_string();
        let path = entry.path();
        match kind {
            "pose.txt" => slot.pose = Some(path),
            "depth.png" => slot.depth = Some(path),
            // A PNG colour image wins over a JPEG of the same frame.
            "color.png" => slot.colour = Some(path),
            "color.jpg" if slot.colour.is_none() => slot.colour = Some(path),
            _ => {}
        }
    }
    Ok(frames)
}
