//! The DeMoN two-view test layout (as the public DPSNet repository bundles it): a
//! set folder (`sun3d`, `rgbd`, `scenes11`, `mvs`) of sample folders, each with
//!
//! - `0000.jpg` (reference) and `0001.jpg` (source), RGB;
//! - `0000.depth.png`, `0001.depth.png`: 16-bit, 0 = no value, depth = value x the
//!   set's scale ([`SETS`], or `--depth-scale`); or, as DPSNet ships them,
//!   `0000.npy`, `0001.npy`: f32 metres;
//! - `cam.txt`: the 3x3 K of both images;
//! - `poses.txt`: one line per image, a 3x4 row-major **world-to-camera** matrix
//!   (inverted here to the manifest's camera-to-world).
//!
//! Each sample becomes one tuple (reference 0000, source 0001). Every frame gets
//! the set's evaluation depth range ([`SETS`]) as its `depth_range`.

use super::camera::{check_intrinsics_matrix, check_rigid};
use super::parse::{frame, numbers};
use crate::io::{FrameEntry, Tuple};
use anyhow::{bail, ensure, Context, Result};
use std::path::Path;

/// A DeMoN set as the importer knows it by its folder name.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SetInfo {
    /// The folder name.
    pub name: &'static str,
    /// Metres per stored depth unit of its 16-bit PNGs.
    pub depth_scale: f64,
    /// The evaluation range `[near, far]`, metres: ground truth outside it counts
    /// as no value, and the plane sweep searches it.
    pub depth_range: [f64; 2],
}

/// The four DeMoN test sets. Depth scales: millimetres for the Kinect / Xtion
/// sets, 2 mm for Scenes11 and 1 cm for MVS (the units their 16-bit export
/// uses). Depth ranges: 0.5-8 m indoors (the working range of the sensors that
/// recorded SUN3D and TUM RGB-D); 0.5-32 m for Scenes11 and MVS, the window the
/// DPSNet and NAS evaluations count (minimum depth 0.5 m times their 64 depth
/// labels). None of these come from test scores.
pub const SETS: [SetInfo; 4] = [
    SetInfo {
        name: "sun3d",
        depth_scale: 0.001,
        depth_range: [0.5, 8.0],
    },
    SetInfo {
        name: "rgbd",
        depth_scale: 0.001,
        depth_range: [0.5, 8.0],
    },
    SetInfo {
        name: "scenes11",
        depth_scale: 0.002,
        depth_range: [0.5, 32.0],
    },
    SetInfo {
        name: "mvs",
        depth_scale: 0.01,
        depth_range: [0.5, 32.0],
    },
];

/// The [`SETS`] entry named like the folder `dir`, if any.
pub fn set_of(dir: &Path) -> Option<SetInfo> {
    let name = dir.file_name()?.to_str()?.to_ascii_lowercase();
    SETS.iter().copied().find(|s| s.name == name)
}

/// How to read a set: depth scale and range, from [`SETS`] unless given.
#[derive(Clone, Copy, Debug, Default)]
pub struct DemonOptions {
    /// Metres per stored depth unit (overrides the table).
    pub depth_scale: Option<f64>,
    /// Evaluation depth range (overrides the table).
    pub depth_range: Option<[f64; 2]>,
}

/// Whether `dir` is a DeMoN set folder: a sample folder with `cam.txt` and `poses.txt`.
pub fn looks_like(dir: &Path) -> bool {
    sample_dirs(dir).is_ok_and(|v| {
        v.first()
            .is_some_and(|s| s.join("cam.txt").is_file() && s.join("poses.txt").is_file())
    })
}

/// The frames (two per sample, in sample order) and one tuple per sample.
pub fn read(dir: &Path, options: &DemonOptions) -> Result<(Vec<FrameEntry>, Vec<Tuple>)> {
    let set = set_of(dir);
    let scale = match (options.depth_scale, set) {
        (Some(s), _) => s,
        (None, Some(set)) => set.depth_scale,
        (None, None) => bail!(
            "{} is not one of the DeMoN sets ({}): give its depth scale with --depth-scale",
            dir.display(),
            set_names()
        ),
    };
    ensure!(
        scale > 0.0 && scale.is_finite(),
        "depth scale {scale} must be finite and > 0"
    );
    let range = options.depth_range.or(set.map(|s| s.depth_range));
    let mut frames = Vec::new();
    let mut tuples = Vec::new();
    for sample in sample_dirs(dir)? {
        let pair = read_sample(&sample, scale, range)
            .with_context(|| format!("in sample {}", sample.display()))?;
        tuples.push(Tuple {
            reference: frames.len(),
            sources: vec![frames.len() + 1],
        });
        frames.extend(pair);
    }
    Ok((frames, tuples))
}

/// "sun3d, rgbd, scenes11, mvs".
fn set_names() -> String {
    SETS.map(|s| s.name).join(", ")
}

/// The sample folders of a set, sorted by name.
fn sample_dirs(dir: &Path) -> Result<Vec<std::path::PathBuf>> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    v.sort();
    Ok(v)
}

/// The reference and source frames of one sample folder.
fn read_sample(dir: &Path, scale: f64, range: Option<[f64; 2]>) -> Result<[FrameEntry; 2]> {
    let k = read_k(&dir.join("cam.txt"))?;
    let poses = read_poses(&dir.join("poses.txt"))?;
    let view = |i: usize| -> Result<FrameEntry> {
        let image = dir.join(format!("{i:04}.jpg"));
        ensure!(image.is_file(), "missing image {}", image.display());
        // The 16-bit conversion, else DPSNet's own f32 metres.
        let png = dir.join(format!("{i:04}.depth.png"));
        let npy = dir.join(format!("{i:04}.npy"));
        let (depth, scale) = match (png.is_file(), npy.is_file()) {
            (true, _) => (png, scale),
            (false, true) => (npy, 1.0),
            (false, false) => bail!("missing depth {} (or {})", png.display(), npy.display()),
        };
        let mut f = frame(&image, &depth, scale, k, poses[i])?;
        f.depth_range = range;
        Ok(f)
    };
    Ok([view(0)?, view(1)?])
}

/// `cam.txt`: a 3x3 K with fx, fy > 0, no skew and last row `0 0 1`.
fn read_k(path: &Path) -> Result<[f64; 4]> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("missing {}", path.display()))?;
    let v = numbers(&text).with_context(|| format!("in {}", path.display()))?;
    ensure!(
        v.len() == 9,
        "{}: a 3x3 K needs 9 numbers, found {}",
        path.display(),
        v.len()
    );
    check_intrinsics_matrix(&v).with_context(|| format!("in {}", path.display()))?;
    Ok([v[0], v[4], v[2], v[5]])
}

/// `poses.txt`: two world-to-camera 3x4 lines, returned camera-to-world.
fn read_poses(path: &Path) -> Result<[[[f64; 4]; 4]; 2]> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("missing {}", path.display()))?;
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    ensure!(
        lines.len() == 2,
        "{}: expected 2 pose lines (reference, source), found {}",
        path.display(),
        lines.len()
    );
    let mut out = [[[0.0; 4]; 4]; 2];
    for (i, line) in lines.iter().enumerate() {
        let at = || format!("{} line {}", path.display(), i + 1);
        let v = numbers(line).with_context(at)?;
        ensure!(
            v.len() == 12,
            "{}: a 3x4 pose needs 12 numbers, found {}",
            at(),
            v.len()
        );
        let mut w2c = [[0.0, 0.0, 0.0, 1.0]; 4];
        for (r, row) in w2c.iter_mut().take(3).enumerate() {
            row.copy_from_slice(&v[4 * r..4 * r + 4]);
        }
        ensure!(
            w2c.iter().flatten().all(|x| x.is_finite()),
            "{}: the pose has a non-finite entry",
            at()
        );
        check_rigid(&w2c).with_context(at)?;
        out[i] = invert_rigid(&w2c);
    }
    Ok(out)
}

/// The inverse of a rigid transform `[R | t]`: `[R^T | -R^T t]`.
pub fn invert_rigid(m: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut out = [[0.0, 0.0, 0.0, 1.0]; 4];
    for r in 0..3 {
        for c in 0..3 {
            out[r][c] = m[c][r];
        }
        out[r][3] = -(0..3).map(|c| m[c][r] * m[c][3]).sum::<f64>();
    }
    out
}
