//! ScanNet's exported frames (what its `SensReader` writes): `color/N.jpg`,
//! `depth/N.png` (16-bit millimetres, often 640x480 beside 1296x968 colour),
//! `pose/N.txt` (4x4 camera-to-world; ScanNet marks lost tracking with `-inf`, and
//! such frames are skipped) and `intrinsic/intrinsic_color.txt` /
//! `intrinsic_depth.txt` (4x4). When the depth intrinsics differ from the colour
//! ones, the frame carries `depth_k` and the depth is resampled onto the colour grid
//! when loaded ([`crate::io::resample_depth`]).

use super::camera::intrinsics_of;
use super::parse::{files_with, frame, read_matrix4, sort_numerically};
use crate::io::FrameEntry;
use anyhow::{Context, Result};
use std::path::Path;

/// The frames of a ScanNet export folder, by frame number.
pub fn read(dir: &Path) -> Result<Vec<FrameEntry>> {
    let k = intrinsics_of(&read_matrix4(&dir.join("intrinsic/intrinsic_color.txt"))?);
    let dk = match dir.join("intrinsic/intrinsic_depth.txt") {
        p if p.is_file() => Some(intrinsics_of(&read_matrix4(&p)?)),
        _ => None,
    };
    let mut images = files_with(&dir.join("color"), &["jpg", "png"])?;
    sort_numerically(&mut images);
    let mut frames = Vec::new();
    for image in images {
        let stem = image
            .file_stem()
            .and_then(|s| s.to_str())
            .context("colour file without a name")?
            .to_string();
        let pose = read_matrix4(&dir.join("pose").join(format!("{stem}.txt")))?;
        if pose.iter().flatten().any(|v| !v.is_finite()) {
            continue;
        }
        let depth = dir.join("depth").join(format!("{stem}.png"));
        let mut f = frame(&image, &depth, 0.001, k, pose)?;
        f.depth_k = dk.filter(|d| d != &k);
        frames.push(f);
    }
    Ok(frames)
}
