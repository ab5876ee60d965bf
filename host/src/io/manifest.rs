//! The scene manifest (`manifest.json`, format in the [module docs](super)) and
//! the relative paths it stores.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::fs;
use std::path::{Path, PathBuf};

/// Manifest format version written and accepted.
pub const MANIFEST_VERSION: u32 = 1;

/// One view of a scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameEntry {
    /// RGB image, relative to the manifest.
    pub image: String,
    /// Depth map, relative to the manifest (`.npy` f32 or 16-bit `.png`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<String>,
    /// Metres per stored depth unit.
    #[serde(default = "one")]
    pub depth_scale: f64,
    /// A stored depth value that means "no value" besides 0 (7-Scenes writes 65535).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_invalid: Option<f64>,
    /// Intrinsics of the depth map when it has another size than the image (ScanNet
    /// exports 640x480 depth beside 1296x968 colour); the depth is then resampled onto
    /// the image's pixel grid through the two intrinsics (same camera centre and pose,
    /// nearest depth pixel). Absent: the depth map is the image's size.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_k: Option<[f64; 4]>,
    /// The depth file holds disparity `d` (pixels) of a rectified pair: depth =
    /// `fb / (d + doffs)` with `[fb, doffs]` = (focal length x baseline in pixel
    /// metres, disparity offset); non-finite or non-positive = no value.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_from_disparity: Option<[f64; 2]>,
    /// The set's evaluation range `[near, far]`, metres: ground truth outside it counts
    /// as no value (DeMoN's sets; `corrdepth import --format demon` writes it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_range: Option<[f64; 2]>,
    /// Intrinsics `(fx, fy, cx, cy)`, pixels.
    pub k: [f64; 4],
    /// Camera-to-world, row-major 4x4.
    pub pose: [[f64; 4]; 4],
}

fn one() -> f64 {
    1.0
}

/// A reference frame and its source frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tuple {
    /// Index into `frames`.
    pub reference: usize,
    /// Indices into `frames`.
    pub sources: Vec<usize>,
}

/// The manifest of a scene folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_VERSION`].
    pub version: u32,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Generator seed (synthetic scenes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// The views.
    pub frames: Vec<FrameEntry>,
    /// Reference/source tuples.
    pub tuples: Vec<Tuple>,
    /// Frames of the dataset folder that `corrdepth import` left out, and why.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub skipped: Vec<SkippedFrame>,
}

/// A frame a loader left out of a manifest (a missing pose or image, a non-finite
/// pose), and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkippedFrame {
    /// The frame's name in its dataset (e.g. `frame-000010`).
    pub frame: String,
    /// Why it was left out.
    pub reason: String,
}

impl Manifest {
    /// Reads and checks `dir/manifest.json` (or the file itself if `path` is a file).
    pub fn load(path: &Path) -> Result<(Manifest, PathBuf)> {
        let file = if path.is_dir() {
            path.join("manifest.json")
        } else {
            path.to_path_buf()
        };
        let text =
            fs::read_to_string(&file).with_context(|| format!("cannot read {}", file.display()))?;
        let m: Manifest = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a valid manifest", file.display()))?;
        m.validate()
            .with_context(|| format!("in {}", file.display()))?;
        let dir = file.parent().map(Path::to_path_buf).unwrap_or_default();
        Ok((m, dir))
    }

    /// The manifest with every absolute image and depth path made relative to the
    /// folder `dir` (created if missing), so the manifest folder and the data can
    /// move together; a path on another root stays absolute.
    pub fn relative_to(mut self, dir: &Path) -> Result<Manifest> {
        fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let base = dir
            .canonicalize()
            .with_context(|| format!("cannot resolve {}", dir.display()))?;
        let relative = |p: &str| -> String {
            relative_path(Path::new(p), &base)
                .map_or(p.to_string(), |r| r.to_string_lossy().into_owned())
        };
        for f in &mut self.frames {
            f.image = relative(&f.image);
            f.depth = f.depth.as_deref().map(relative);
        }
        Ok(self)
    }

    /// Checks the version, indices, intrinsics and poses.
    pub fn validate(&self) -> Result<()> {
        if self.version != MANIFEST_VERSION {
            bail!(
                "manifest version {} (this build reads version {MANIFEST_VERSION})",
                self.version
            );
        }
        if self.width == 0 || self.height == 0 {
            bail!("image size {}x{} has a zero side", self.width, self.height);
        }
        for (i, f) in self.frames.iter().enumerate() {
            let [fx, fy, cx, cy] = f.k;
            if !(fx > 0.0
                && fy > 0.0
                && fx.is_finite()
                && fy.is_finite()
                && cx.is_finite()
                && cy.is_finite())
            {
                bail!("frame {i}: intrinsics {:?} need finite fx, fy > 0", f.k);
            }
            if f.pose.iter().flatten().any(|v| !v.is_finite()) {
                bail!("frame {i}: pose has a non-finite entry");
            }
            if let Some([near, far]) = f.depth_range {
                if !(near >= 0.0 && far > near && far.is_finite()) {
                    bail!("frame {i}: depth_range [{near}, {far}] needs 0 <= near < far, finite");
                }
            }
            if !(f.depth_scale > 0.0 && f.depth_scale.is_finite()) {
                bail!(
                    "frame {i}: depth_scale {} must be finite and > 0",
                    f.depth_scale
                );
            }
        }
        for (i, t) in self.tuples.iter().enumerate() {
            if t.reference >= self.frames.len() || t.sources.iter().any(|&s| s >= self.frames.len())
            {
                bail!(
                    "tuple {i} names a frame beyond the {} frames",
                    self.frames.len()
                );
            }
            if t.sources.is_empty() {
                bail!("tuple {i} has no source frame");
            }
        }
        Ok(())
    }
}

/// `path` as seen from the folder `base` (both absolute; `..` where needed), or
/// `None` when `path` is relative or the two share no root.
pub fn relative_path(path: &Path, base: &Path) -> Option<PathBuf> {
    use std::path::Component;
    if !path.is_absolute() || !base.is_absolute() {
        return None;
    }
    let (a, b): (Vec<Component>, Vec<Component>) =
        (path.components().collect(), base.components().collect());
    let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
    if common == 0 || !matches!(a.first(), Some(Component::RootDir | Component::Prefix(_))) {
        return None;
    }
    let mut out = PathBuf::new();
    for _ in common..b.len() {
        out.push("..");
    }
    for c in &a[common..] {
        out.push(c);
    }
    Some(out)
}
