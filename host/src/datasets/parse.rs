//! The text and file helpers the dataset loaders share: frame entries, numbers,
//! 4x4 matrices and intrinsics files, and listing a folder's files in order.

use super::note;
use crate::io::FrameEntry;
use anyhow::{bail, ensure, Context, Result};
use std::path::{Path, PathBuf};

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
