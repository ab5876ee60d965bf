//! Redwood / ICL-NUIM / Open3D sequences: a `.log` trajectory (per frame a line
//! `id id next`, then the 4x4 camera-to-world matrix in four rows), an Open3D
//! intrinsics `.json` (`intrinsic_matrix`: 3x3 column-major), and colour and depth
//! folders (`image/`, `color/` or `rgb/`; `depth/`, 16-bit millimetres) whose files,
//! sorted by name, are the trajectory's frames in order.

use super::parse::{files_with, matrix4, numbers, path_string};
use crate::io::FrameEntry;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// The one `.log` file of a folder.
pub fn find_log(dir: &Path) -> Result<PathBuf> {
    let logs = files_with(dir, &["log"])?;
    match logs.as_slice() {
        [one] => Ok(one.clone()),
        [] => bail!("no .log trajectory in {}", dir.display()),
        _ => bail!("several .log files in {}: keep one", dir.display()),
    }
}

/// `(fx, fy, cx, cy)` from an Open3D `PinholeCameraIntrinsic` JSON.
pub fn read_intrinsics_json(path: &Path) -> Result<[f64; 4]> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    let m: Vec<f64> = v
        .get("intrinsic_matrix")
        .and_then(|m| m.as_array())
        .map(|a| a.iter().filter_map(serde_json::Value::as_f64).collect())
        .with_context(|| format!("{}: no intrinsic_matrix", path.display()))?;
    if m.len() != 9 {
        bail!("{}: intrinsic_matrix needs 9 numbers", path.display());
    }
    // Column-major: m[0] = fx, m[4] = fy, m[6] = cx, m[7] = cy.
    Ok([m[0], m[4], m[6], m[7]])
}

/// The camera-to-world poses of a `.log` trajectory, in file order.
pub fn read_log(path: &Path) -> Result<Vec<[[f64; 4]; 4]>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    if !lines.len().is_multiple_of(5) {
        bail!(
            "{}: {} lines, not a multiple of 5 (header + 4 rows)",
            path.display(),
            lines.len()
        );
    }
    lines
        .chunks(5)
        .enumerate()
        .map(|(i, c)| {
            let v = numbers(&c[1..].join(" "))
                .with_context(|| format!("{} entry {i}", path.display()))?;
            matrix4(&v).with_context(|| format!("{} entry {i}", path.display()))
        })
        .collect()
}

/// The frames of a Redwood/ICL folder.
pub fn read(dir: &Path) -> Result<Vec<FrameEntry>> {
    let poses = read_log(&find_log(dir)?)?;
    let json = files_with(dir, &["json"])?
        .into_iter()
        .next()
        .with_context(|| format!("no intrinsics .json in {}", dir.display()))?;
    let k = read_intrinsics_json(&json)?;
    let colour = ["image", "color", "rgb"]
        .iter()
        .map(|d| dir.join(d))
        .find(|d| d.is_dir())
        .with_context(|| format!("no image/, color/ or rgb/ folder in {}", dir.display()))?;
    let images = files_with(&colour, &["jpg", "png"])?;
    let depths = files_with(&dir.join("depth"), &["png"])?;
    if images.len() != poses.len() || depths.len() != poses.len() {
        bail!(
            "{}: {} poses, {} colour and {} depth images (they must match)",
            dir.display(),
            poses.len(),
            images.len(),
            depths.len()
        );
    }
    images
        .iter()
        .zip(&depths)
        .zip(poses)
        .map(|((image, depth), pose)| {
            Ok(FrameEntry {
                image: path_string(image)?,
                depth: Some(path_string(depth)?),
                depth_scale: 0.001,
                depth_invalid: None,
                depth_k: None,
                depth_from_disparity: None,
                depth_range: None,
                k,
                pose,
            })
        })
        .collect()
}
