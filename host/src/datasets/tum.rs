//! TUM RGB-D sequences: `rgb.txt` and `depth.txt` (`timestamp path` per line, `#`
//! comments), `groundtruth.txt` (`timestamp tx ty tz qx qy qz qw`, camera-to-world).
//! Each colour frame is associated with the depth frame and the pose nearest in time,
//! within [`MAX_DT`] seconds (frames without both are skipped). Depth PNGs are 16-bit,
//! 5000 per metre. TUM stores no intrinsics: [`DEFAULT_K`] (the ROS default the
//! benchmark documents) unless `intrinsics.txt` in the folder holds `fx fy cx cy`.

use super::camera::pose_from_quaternion;
use super::parse::{intrinsics_file, numbers, path_string};
use crate::io::FrameEntry;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// The largest timestamp difference accepted when associating streams, seconds.
pub const MAX_DT: f64 = 0.02;
/// The intrinsics TUM documents for uncalibrated use (640x480).
pub const DEFAULT_K: [f64; 4] = [525.0, 525.0, 319.5, 239.5];

/// `(timestamp, rest of the line)` of a TUM list file, sorted by time.
fn read_list(path: &Path) -> Result<Vec<(f64, String)>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (t, rest) = line.split_once(char::is_whitespace).with_context(|| {
            format!(
                "{} line {}: expected `timestamp value`",
                path.display(),
                n + 1
            )
        })?;
        let t: f64 = t
            .parse()
            .with_context(|| format!("{} line {}: bad timestamp `{t}`", path.display(), n + 1))?;
        out.push((t, rest.trim().to_string()));
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(out)
}

/// Index of the entry nearest in time to `t`, if within [`MAX_DT`].
fn nearest(list: &[(f64, String)], t: f64) -> Option<usize> {
    let i = list.partition_point(|e| e.0 < t);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter(|&j| j < list.len())
        .min_by(|&a, &b| (list[a].0 - t).abs().total_cmp(&(list[b].0 - t).abs()))
        .filter(|&j| (list[j].0 - t).abs() <= MAX_DT)
}

/// The associated frames of a TUM sequence folder, in colour-time order.
pub fn read(dir: &Path) -> Result<Vec<FrameEntry>> {
    let rgb = read_list(&dir.join("rgb.txt"))?;
    let depth = read_list(&dir.join("depth.txt"))?;
    let poses = read_list(&dir.join("groundtruth.txt"))?;
    let k = intrinsics_file(dir, "intrinsics.txt", DEFAULT_K)?;
    let mut frames = Vec::new();
    for (t, image) in &rgb {
        let (Some(d), Some(p)) = (nearest(&depth, *t), nearest(&poses, *t)) else {
            continue;
        };
        let v =
            numbers(&poses[p].1).with_context(|| format!("groundtruth.txt at {}", poses[p].0))?;
        if v.len() != 7 {
            bail!(
                "groundtruth.txt at {}: expected `tx ty tz qx qy qz qw`",
                poses[p].0
            );
        }
        frames.push(FrameEntry {
            image: path_string(&dir.join(image))?,
            depth: Some(path_string(&dir.join(&depth[d].1))?),
            depth_scale: 1.0 / 5000.0,
            depth_invalid: None,
            depth_k: None,
            depth_from_disparity: None,
            depth_range: None,
            k,
            pose: pose_from_quaternion([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]])?,
        });
    }
    Ok(frames)
}
