//! Files: the scene manifest, images, depth maps, and atomic writes.
//!
//! # Scene folder
//! ```text
//! scene/
//!   manifest.json
//!   frames/000.png        8-bit RGB
//!   frames/000.depth.npy  f32 depth in metres (or a 16-bit PNG with depth_scale)
//!   ...
//! ```
//! `manifest.json` (version 1):
//! ```json
//! { "version": 1, "width": 160, "height": 128, "seed": 42,
//!   "frames": [ { "image": "frames/000.png", "depth": "frames/000.depth.npy",
//!                 "depth_scale": 1.0, "k": [fx, fy, cx, cy],
//!                 "pose": [[r00, r01, r02, tx], [..], [..], [0, 0, 0, 1]] } ],
//!   "tuples": [ { "reference": 0, "sources": [1, 2, 3, 4] } ] }
//! ```
//! - Paths are relative to the manifest. `depth` may be absent (no ground truth).
//! - Depth in metres = stored value * `depth_scale` (1.0 for `.npy` float depth,
//!   0.001 for millimetre PNGs as in ScanNet/TUM). 0 or non-finite = no value.
//! - `k` in pixels at the image's resolution, pixel centres at integers.
//! - `pose` is camera-to-world, row-major.
//! - Optional per frame: `depth_invalid` (a stored value meaning no depth, e.g. 65535
//!   in 7-Scenes) and `depth_k` (the depth map's own intrinsics when its size differs
//!   from the image's, as in ScanNet exports), `depth_range` (`[near, far]` metres:
//!   ground truth outside counts as no value, a set's evaluation range).
//! - Optional `skipped`: the dataset frames `corrdepth import` left out, each with
//!   its name and the reason.
//! - Paths may be absolute: `corrdepth import` writes manifests that point at a
//!   dataset's original files instead of copying them.
//! - `seed` is present for synthetic scenes only.

use anyhow::{bail, ensure, Context, Result};
use corrdepth_core::geometry::{scale_coord, unscale_coord};
use serde::{Deserialize, Serialize};
use std::fs;
use std::io::Write;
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

/// The largest image side the loaders decode, pixels (larger files are refused
/// before decoding, so a corrupt or hostile header cannot ask for gigabytes).
pub const MAX_IMAGE_SIDE: usize = 16384;

/// Whether `bytes` start as a JPEG (SOI marker `FF D8`) but lack the end-of-image
/// marker `FF D9` in their last 64 bytes (a file cut short; writers may append a
/// few padding bytes after the marker, hence the window).
pub fn is_truncated_jpeg(bytes: &[u8]) -> bool {
    let tail = &bytes[bytes.len().saturating_sub(64)..];
    bytes.starts_with(&[0xFF, 0xD8]) && !tail.windows(2).any(|w| w == [0xFF, 0xD9])
}

/// Whether an RGB8 image's last full row of 16x16 tiles is one textured tile
/// repeated across the whole width (at least 4 tiles). A JPEG decoder that runs
/// out of data (a file cut short and closed with an end marker) decodes every
/// missing block from the same padding bits, so they come out identical; a
/// photograph has no such row (a uniform border is identical but flat, and is
/// not counted).
pub fn looks_cut_short(w: usize, h: usize, rgb: &[u8]) -> bool {
    const T: usize = 16;
    let (tiles, rows) = (w / T, h / T);
    if tiles < 4 || rows == 0 || rgb.len() != w * h * 3 {
        return false;
    }
    let y0 = (rows - 1) * T;
    let tile =
        |t: usize, y: usize| &rgb[((y0 + y) * w + t * T) * 3..((y0 + y) * w + t * T + T) * 3];
    let first: Vec<&[u8]> = (0..T).map(|y| tile(0, y)).collect();
    let textured = first
        .iter()
        .any(|row| row.chunks(3).any(|p| p != &row[..3]))
        || first.iter().any(|row| row != &first[0]);
    textured && (1..tiles).all(|t| (0..T).all(|y| tile(t, y) == first[y]))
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

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, then
/// a rename, so a failure never leaves a half-written file behind.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_all_atomic(&[(path.to_path_buf(), bytes)])
}

/// Writes several files as one step, all or nothing: every file goes to a
/// temporary name first (`.NAME.tmpPID` beside it); when all are written, each
/// existing target is moved aside (`.NAME.oldPID`) and the new file renamed into
/// place. If any step fails, the files already placed are taken out again and the
/// old ones moved back, so every target keeps its old content (or stays absent),
/// and no temporary file is left. Temporary and set-aside files of the same names
/// that a killed writer left behind (its process gone) are cleaned up first: a
/// set-aside file whose target is missing is moved back, the rest removed.
pub fn write_all_atomic(files: &[(PathBuf, &[u8])]) -> Result<()> {
    let pid = std::process::id();
    let mut staged: Vec<Staged> = Vec::new();
    let result = (|| -> Result<()> {
        for (path, bytes) in files {
            let (dir, name) = split_target(path);
            create_folder(&dir)?;
            clean_orphans(&dir, &name)?;
            let tmp = dir.join(format!(".{name}.tmp{pid}"));
            staged.push(Staged {
                tmp: tmp.clone(),
                aside: dir.join(format!(".{name}.old{pid}")),
                path: path.clone(),
                had_old: false,
                placed: false,
            });
            let mut f = fs::File::create(&tmp)
                .with_context(|| format!("cannot write {}", tmp.display()))?;
            f.write_all(bytes)
                .and_then(|()| f.sync_all())
                .with_context(|| format!("cannot write {} (disk full?)", path.display()))?;
        }
        for st in &mut staged {
            st.place()?;
        }
        Ok(())
    })();
    match &result {
        Ok(()) => {
            for st in &staged {
                let _ = fs::remove_file(&st.aside);
            }
        }
        Err(_) => {
            for st in staged.iter().rev() {
                st.undo();
            }
        }
    }
    result
}

/// One file of [`write_all_atomic`] on its way into place.
struct Staged {
    tmp: PathBuf,
    aside: PathBuf,
    path: PathBuf,
    had_old: bool,
    placed: bool,
}

impl Staged {
    /// Moves the old target aside (if any) and the temporary file into place.
    fn place(&mut self) -> Result<()> {
        if fs::symlink_metadata(&self.path).is_ok_and(|m| m.is_file()) {
            fs::rename(&self.path, &self.aside)
                .with_context(|| format!("cannot replace {}", self.path.display()))?;
            self.had_old = true;
        }
        fs::rename(&self.tmp, &self.path)
            .with_context(|| format!("cannot write {}", self.path.display()))?;
        self.placed = true;
        Ok(())
    }

    /// Undoes [`Staged::place`] as far as it went, and removes the temporary file.
    fn undo(&self) {
        if self.placed {
            let _ = fs::remove_file(&self.path);
        }
        if self.had_old {
            let _ = fs::rename(&self.aside, &self.path);
        }
        let _ = fs::remove_file(&self.tmp);
    }
}

/// Creates an output folder (and its parents), saying so when a file stands in
/// the way (e.g. `--out` naming an existing file).
pub fn create_folder(dir: &Path) -> Result<()> {
    if dir.is_file() {
        bail!(
            "the output folder {} is an existing file: choose another path",
            dir.display()
        );
    }
    fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))
}

/// A folder written as one unit: everything goes into a fresh staging folder
/// `.NAME.tmpPID` beside the target, and [`StagedDir::commit`] puts it in the
/// target's place (the previous folder set aside as `.NAME.oldPID`, then removed).
/// Until the commit the previous output is untouched; a run killed before it
/// leaves only its staging folder, which the next [`StagedDir::begin`] of the
/// same target removes (and a set-aside folder whose target is missing is moved
/// back), so a folder never mixes two runs.
pub struct StagedDir {
    target: PathBuf,
    staging: PathBuf,
    committed: bool,
}

impl StagedDir {
    /// Starts writing `target`: an error when `target` exists and is not a
    /// folder this command wrote before (`marker` in it) and not empty, so that
    /// a wrong `--out` never replaces someone's folder.
    pub fn begin(target: &Path, marker: &str) -> Result<StagedDir> {
        let (dir, name) = split_target(target);
        create_folder(&dir)?;
        clean_orphan_folders(&dir, &name)?;
        if target.exists() {
            let empty = fs::read_dir(target).map(|mut d| d.next().is_none());
            if !target.is_dir() || !(target.join(marker).is_file() || empty.unwrap_or(false)) {
                bail!(
                    "{} exists and is not an earlier output of this command (no {marker}): choose another --out",
                    target.display()
                );
            }
        }
        let staging = dir.join(format!(".{name}.tmp{}", std::process::id()));
        if staging.exists() {
            fs::remove_dir_all(&staging)
                .with_context(|| format!("cannot clear {}", staging.display()))?;
        }
        create_folder(&staging)?;
        Ok(StagedDir {
            target: target.to_path_buf(),
            staging,
            committed: false,
        })
    }

    /// Where to write until the commit.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// Puts the staging folder in the target's place (two renames; a kill
    /// between them is repaired by the next `begin`), then removes the old one.
    pub fn commit(mut self) -> Result<()> {
        let (dir, name) = split_target(&self.target);
        let aside = dir.join(format!(".{name}.old{}", std::process::id()));
        let had_old = self.target.exists();
        if had_old {
            fs::rename(&self.target, &aside)
                .with_context(|| format!("cannot set {} aside", self.target.display()))?;
        }
        kill_point("video-between-renames");
        if let Err(e) = fs::rename(&self.staging, &self.target) {
            if had_old {
                let _ = fs::rename(&aside, &self.target);
            }
            return Err(e).with_context(|| format!("cannot write {}", self.target.display()));
        }
        self.committed = true;
        if had_old {
            fs::remove_dir_all(&aside)
                .with_context(|| format!("cannot remove the old {}", aside.display()))?;
        }
        Ok(())
    }
}

impl Drop for StagedDir {
    /// An uncommitted run (an error) removes its staging folder.
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.staging);
        }
    }
}

/// Aborts the process when `CORRDEPTH_KILL_AT` names this point (the kill tests).
pub fn kill_point(name: &str) {
    if std::env::var("CORRDEPTH_KILL_AT").is_ok_and(|v| v == name) {
        std::process::abort();
    }
}

/// The folder (`.` for a bare name) and file name of a target path.
fn split_target(path: &Path) -> (PathBuf, String) {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    (dir.to_path_buf(), name)
}

/// Removes the `.NAME.tmpPID` files of `name` in `dir` whose writer is gone, and
/// puts back a `.NAME.oldPID` whose target is missing (a writer killed between
/// its renames); other set-aside files of dead writers are removed.
fn clean_orphans(dir: &Path, name: &str) -> Result<()> {
    clean_leftovers(dir, name, false)
}

/// [`clean_orphans`] for the staging and set-aside folders of [`StagedDir`].
fn clean_orphan_folders(dir: &Path, name: &str) -> Result<()> {
    clean_leftovers(dir, name, true)
}

/// The leftovers of dead writers of `name` in `dir`: files, or with `folders`
/// folders (see [`clean_orphans`]).
fn clean_leftovers(dir: &Path, name: &str, folders: bool) -> Result<()> {
    let Ok(entries) = fs::read_dir(dir) else {
        return Ok(());
    };
    let target = dir.join(name);
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = file.strip_prefix(&format!(".{name}.")) else {
            continue;
        };
        let (kind, pid) = rest.split_at(rest.len().min(3));
        let Ok(pid) = pid.parse::<u32>() else {
            continue;
        };
        let path = entry.path();
        if !matches!(kind, "tmp" | "old") || path.is_dir() != folders || !writer_gone(pid, &path) {
            continue;
        }
        if kind == "old" && !target.exists() {
            fs::rename(&path, &target)
        } else if folders {
            fs::remove_dir_all(&path)
        } else {
            fs::remove_file(&path)
        }
        .with_context(|| format!("cannot clean up {}", path.display()))?;
    }
    Ok(())
}

/// Whether the process `pid` that wrote `file` is gone: not this process, and no
/// `/proc/PID` (Linux); where there is no `/proc`, when the file is a day old.
pub fn writer_gone(pid: u32, file: &Path) -> bool {
    if pid == std::process::id() {
        return false;
    }
    if Path::new("/proc/self").exists() {
        return !Path::new("/proc").join(pid.to_string()).exists();
    }
    fs::metadata(file)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.elapsed().ok())
        .is_some_and(|age| age.as_secs() > 24 * 3600)
}

/// Encodes an 8-bit RGB image as PNG.
pub fn png_rgb8(width: usize, height: usize, rgb: &[u8]) -> Result<Vec<u8>> {
    let img = image::RgbImage::from_raw(width as u32, height as u32, rgb.to_vec())
        .context("RGB buffer size does not match the image size")?;
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)?;
    Ok(out)
}

/// Encodes a 16-bit grey image as PNG.
pub fn png_gray16(width: usize, height: usize, v: &[u16]) -> Result<Vec<u8>> {
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
        width as u32,
        height as u32,
        v.to_vec(),
    )
    .context("buffer size does not match the image size")?;
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)?;
    Ok(out)
}

/// Reads an image (PNG, JPEG, ...) as 8-bit RGB: `(width, height, rgb)`.
pub fn read_rgb8(path: &Path) -> Result<(usize, usize, Vec<u8>)> {
    let bytes = fs::read(path).with_context(|| format!("cannot read image {}", path.display()))?;
    ensure!(
        !is_truncated_jpeg(&bytes),
        "image {} is a truncated JPEG (no end-of-image marker): the decoder would fill \
         the missing rows with grey",
        path.display()
    );
    let reader = image::ImageReader::new(std::io::Cursor::new(&bytes))
        .with_guessed_format()
        .with_context(|| format!("cannot read image {}", path.display()))?;
    let (w, h) = reader
        .into_dimensions()
        .with_context(|| format!("cannot read image {}", path.display()))?;
    ensure!(
        w as usize <= MAX_IMAGE_SIDE && h as usize <= MAX_IMAGE_SIDE,
        "image {} is {w}x{h}, above the largest image read, {MAX_IMAGE_SIDE} on a side",
        path.display()
    );
    let img = image::load_from_memory(&bytes)
        .with_context(|| format!("cannot read image {}", path.display()))?
        .to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    if bytes.starts_with(&[0xFF, 0xD8]) && looks_cut_short(w, h, img.as_raw()) {
        eprintln!(
            "warning: image {}: its last row of 16x16 blocks repeats one textured block across the \
             whole width, as a JPEG cut short and closed with an end marker decodes; the file is \
             probably damaged",
            path.display()
        );
    }
    Ok((w, h, img.into_raw()))
}

/// Encodes a little-endian f32 `.npy` array (format 1.0) of shape `(h, w)`.
pub fn npy_f32(height: usize, width: usize, v: &[f32]) -> Vec<u8> {
    let mut header =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({height}, {width}), }}");
    // Magic (6) + version (2) + header length (2) + header + '\n' padded to 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + 4 * v.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

/// Decodes a 2-D little-endian f32 or f64 `.npy` array (C order): `(h, w, values)`.
pub fn parse_npy(bytes: &[u8]) -> Result<(usize, usize, Vec<f32>)> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        bail!("not a .npy file");
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => bail!(".npy version {v} not supported"),
    };
    let header = std::str::from_utf8(
        bytes
            .get(start..start + hlen)
            .context("truncated .npy header")?,
    )?;
    let descr = if header.contains("'<f4'") {
        4
    } else if header.contains("'<f8'") {
        8
    } else {
        bail!(".npy dtype must be little-endian f4 or f8: {header}");
    };
    if header.contains("'fortran_order': True") {
        bail!("Fortran-order .npy not supported");
    }
    let shape_txt = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split('(').nth(1))
        .and_then(|s| s.split(')').next())
        .context("no shape in .npy header")?;
    let dims: Vec<usize> = shape_txt
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let (h, w) = match dims.as_slice() {
        [h, w] => (*h, *w),
        [h, w, 1] => (*h, *w),
        _ => bail!(".npy depth must be 2-D, got shape {dims:?}"),
    };
    let data = &bytes[start + hlen..];
    if data.len() != h * w * descr {
        bail!(
            ".npy holds {} bytes, shape ({h}, {w}) needs {}",
            data.len(),
            h * w * descr
        );
    }
    let v = if descr == 4 {
        data.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    } else {
        data.chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32)
            .collect()
    };
    Ok((h, w, v))
}

/// Decodes a greyscale PFM (`Pf`, scale < 0 little-endian, > 0 big-endian, rows
/// stored bottom to top): `(width, height, values)` top row first.
pub fn parse_pfm(bytes: &[u8]) -> Result<(usize, usize, Vec<f32>)> {
    // Three whitespace-separated header tokens after the magic, then one byte.
    let mut fields = Vec::new();
    let mut pos = 0;
    while fields.len() < 4 {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            bail!("truncated PFM header");
        }
        fields.push(std::str::from_utf8(&bytes[start..pos])?.to_string());
    }
    pos += 1;
    if fields[0] != "Pf" {
        bail!(
            "only greyscale PFM (`Pf`) is supported, found `{}`",
            fields[0]
        );
    }
    let w: usize = fields[1].parse().context("PFM width")?;
    let h: usize = fields[2].parse().context("PFM height")?;
    let scale: f64 = fields[3].parse().context("PFM scale")?;
    let need = w
        .checked_mul(h)
        .and_then(|n| n.checked_mul(4))
        .context("PFM size overflows")?;
    let data = bytes
        .get(pos..pos + need)
        .context("PFM data shorter than its header says")?;
    let mut out = vec![0.0f32; w * h];
    for (i, c) in data.chunks_exact(4).enumerate() {
        let b = [c[0], c[1], c[2], c[3]];
        let v = if scale < 0.0 {
            f32::from_le_bytes(b)
        } else {
            f32::from_be_bytes(b)
        };
        let (row, col) = (i / w, i % w);
        out[(h - 1 - row) * w + col] = v;
    }
    Ok((w, h, out))
}

/// Reads a depth map in metres: `.npy` (f32/f64), `.pfm`, or a 16-bit PNG/PGM, times `scale`.
/// Returns `(width, height, depth)`; no-value pixels (stored 0, non-finite, or equal to
/// `invalid`) are 0.
pub fn read_depth(
    path: &Path,
    scale: f64,
    invalid: Option<f64>,
) -> Result<(usize, usize, Vec<f32>)> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let (w, h, raw) = if ext == "pfm" {
        let bytes = fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        parse_pfm(&bytes).with_context(|| format!("in {}", path.display()))?
    } else if ext == "npy" {
        let bytes = fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        let (h, w, v) = parse_npy(&bytes).with_context(|| format!("in {}", path.display()))?;
        (w, h, v)
    } else {
        let img =
            image::open(path).with_context(|| format!("cannot read depth {}", path.display()))?;
        let img = match img {
            // An 8-bit grey image cannot hold millimetres; PGM with maxval > 255 is 16-bit.
            image::DynamicImage::ImageLuma16(i) => i,
            other => bail!(
                "{}: depth PNG must be 16-bit grey, got {:?}",
                path.display(),
                other.color()
            ),
        };
        (
            img.width() as usize,
            img.height() as usize,
            img.into_raw().into_iter().map(f32::from).collect(),
        )
    };
    let depth = raw
        .into_iter()
        .map(|v| {
            let d = (v as f64 * scale) as f32;
            if d.is_finite() && d > 0.0 && Some(v as f64) != invalid {
                d
            } else {
                0.0
            }
        })
        .collect();
    Ok((w, h, depth))
}

/// The PNG end chunk (`IEND`, length 0, its CRC): the last 12 bytes of every
/// complete PNG file.
const PNG_END: [u8; 12] = [0, 0, 0, 0, 0x49, 0x45, 0x4E, 0x44, 0xAE, 0x42, 0x60, 0x82];

/// Whether `path` is a PNG (by its signature) whose last 12 bytes are not the
/// end chunk: a file cut short.
fn is_truncated_png(path: &Path) -> Result<bool> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut head = [0u8; 8];
    if f.read_exact(&mut head).is_err()
        || head != [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1A, b'\n']
    {
        return Ok(false);
    }
    let mut tail = [0u8; 12];
    let ok = f.seek(SeekFrom::End(-12)).is_ok() && f.read_exact(&mut tail).is_ok();
    Ok(!ok || tail != PNG_END)
}

/// Checks a frame's files from their headers, without decoding them: the image
/// is `size` (the set's), complete (a PNG ends with its end chunk, a JPEG with
/// its end marker); a PNG or PGM depth map is 16-bit grey and, unless it has
/// intrinsics of its own (`depth_k`), the image's size. Errors name the file.
pub fn check_frame_files(frame: &FrameEntry, dir: &Path, size: (usize, usize)) -> Result<()> {
    let image = dir.join(&frame.image);
    let dims = image::ImageReader::open(&image)
        .and_then(|r| r.with_guessed_format())
        .with_context(|| format!("cannot read image {}", image.display()))?
        .into_dimensions()
        .with_context(|| format!("cannot read image {}", image.display()))?;
    ensure!(
        (dims.0 as usize, dims.1 as usize) == size,
        "image {} is {}x{}, the set's images are {}x{}",
        image.display(),
        dims.0,
        dims.1,
        size.0,
        size.1
    );
    ensure!(
        !is_truncated_png(&image)?,
        "image {} is a truncated PNG (no end chunk)",
        image.display()
    );
    let bytes_tail = {
        let b = fs::read(&image).with_context(|| format!("cannot read {}", image.display()))?;
        is_truncated_jpeg(&b)
    };
    ensure!(
        !bytes_tail,
        "image {} is a truncated JPEG (no end-of-image marker)",
        image.display()
    );
    let Some(depth) = &frame.depth else {
        return Ok(());
    };
    let depth = dir.join(depth);
    let ext = depth
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if ext == "npy" || ext == "pfm" {
        return Ok(());
    }
    ensure!(
        !is_truncated_png(&depth)?,
        "depth {} is a truncated PNG (no end chunk)",
        depth.display()
    );
    let decoder = image::ImageReader::open(&depth)
        .and_then(|r| r.with_guessed_format())
        .with_context(|| format!("cannot read depth {}", depth.display()))?
        .into_decoder()
        .with_context(|| format!("cannot read depth {}", depth.display()))?;
    use image::ImageDecoder;
    let (colour, (w, h)) = (decoder.color_type(), decoder.dimensions());
    ensure!(
        colour == image::ColorType::L16,
        "depth {} is {colour:?}, depth maps must be 16-bit grey",
        depth.display()
    );
    ensure!(
        frame.depth_k.is_some() || (w as usize, h as usize) == size,
        "depth {} is {w}x{h}, its image {}x{}",
        depth.display(),
        size.0,
        size.1
    );
    Ok(())
}

/// A loaded view: image as f32 RGB in `[0, 1]` (HWC), optional depth, camera.
#[derive(Clone, Debug)]
pub struct View {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// RGB in `[0, 1]`, row-major HWC.
    pub rgb: Vec<f32>,
    /// Depth in metres (0 = no value), if the frame has ground truth.
    pub depth: Option<Vec<f32>>,
    /// Intrinsics `(fx, fy, cx, cy)`.
    pub k: [f64; 4],
    /// Camera-to-world.
    pub pose: [[f64; 4]; 4],
}

/// Loads frame `i` of a manifest whose folder is `dir`.
pub fn load_view(m: &Manifest, dir: &Path, i: usize) -> Result<View> {
    let f = m.frames.get(i).with_context(|| format!("no frame {i}"))?;
    let (w, h, rgb) = read_rgb8(&dir.join(&f.image))?;
    ensure!(
        (w, h) == (m.width, m.height),
        "frame {i}: the image {} is {w}x{h} but the manifest says {}x{} (its intrinsics are \
         for that size)",
        f.image,
        m.width,
        m.height
    );
    let depth = match &f.depth {
        Some(p) => {
            let (dw, dh, mut d) = read_depth(&dir.join(p), f.depth_scale, f.depth_invalid)?;
            if let Some([fb, doffs]) = f.depth_from_disparity {
                for v in &mut d {
                    let z = fb / (*v as f64 + doffs);
                    *v = if *v > 0.0 && z.is_finite() && z > 0.0 {
                        z as f32
                    } else {
                        0.0
                    };
                }
            }
            if let Some([near, far]) = f.depth_range {
                for v in &mut d {
                    if !((near as f32..=far as f32).contains(v)) {
                        *v = 0.0;
                    }
                }
            }
            match f.depth_k {
                Some(dk) => Some(resample_depth(&d, dw, dh, &dk, w, h, &f.k)),
                None if (dw, dh) == (w, h) => Some(d),
                None => bail!("frame {i}: the depth map {p} is {dw}x{dh} but its image {} is {w}x{h} (and the frame has no depth_k)", f.image),
            }
        }
        None => None,
    };
    Ok(View {
        width: w,
        height: h,
        rgb: rgb.into_iter().map(|v| v as f32 / 255.0).collect(),
        depth,
        k: f.k,
        pose: f.pose,
    })
}

/// Resamples a `dw x dh` depth map with intrinsics `dk` onto a `w x h` grid with
/// intrinsics `k` of the same camera (same centre and orientation): image pixel
/// `(u, v)` takes the nearest depth pixel on its ray, `dk (K^-1 (u, v, 1))`; rays that
/// leave the depth map get 0 (no value).
pub fn resample_depth(
    d: &[f32],
    dw: usize,
    dh: usize,
    dk: &[f64; 4],
    w: usize,
    h: usize,
    k: &[f64; 4],
) -> Vec<f32> {
    let mut out = vec![0.0f32; w * h];
    for v in 0..h {
        for u in 0..w {
            let x = (u as f64 - k[2]) / k[0] * dk[0] + dk[2];
            let y = (v as f64 - k[3]) / k[1] * dk[1] + dk[3];
            let (xi, yi) = (x.round(), y.round());
            if xi >= 0.0 && yi >= 0.0 && (xi as usize) < dw && (yi as usize) < dh {
                out[v * w + u] = d[yi as usize * dw + xi as usize];
            }
        }
    }
    out
}

impl View {
    /// Resizes and centre-crops to `width x height`, adjusting the intrinsics by
    /// the project's pixel-centre rule (`x' = (x + 0.5) / s - 0.5`, then minus the
    /// crop offset). The image is scaled uniformly so that it covers the target, then
    /// cropped. Colour is resampled bilinearly (area-averaged when shrinking by 2 or
    /// more); depth takes the nearest source pixel so that no depth is invented
    /// across an edge.
    pub fn fit(&self, width: usize, height: usize) -> View {
        let s = (self.width as f64 / width as f64).min(self.height as f64 / height as f64);
        // Size after scaling, then the crop offset in scaled pixels.
        let sw = self.width as f64 / s;
        let sh = self.height as f64 / s;
        let ox = ((sw - width as f64) / 2.0).floor();
        let oy = ((sh - height as f64) / 2.0).floor();
        // The project's one scaling rule: target pixel x (plus the crop offset) to
        // source pixel, and the principal point the other way.
        let to_src = |x: f64, o: f64| unscale_coord((x + o) as f32, s as f32) as f64;
        let mut rgb = vec![0.0f32; width * height * 3];
        let mut depth = self.depth.as_ref().map(|_| vec![0.0f32; width * height]);
        let taps = (s.floor() as usize).max(1);
        for y in 0..height {
            for x in 0..width {
                let (sx, sy) = (to_src(x as f64, ox), to_src(y as f64, oy));
                let mut acc = [0.0f64; 3];
                for ty in 0..taps {
                    for tx in 0..taps {
                        let px = sx + (tx as f64 + 0.5) / taps as f64 * s - s / 2.0;
                        let py = sy + (ty as f64 + 0.5) / taps as f64 * s - s / 2.0;
                        let c = self.bilinear(px, py);
                        for ch in 0..3 {
                            acc[ch] += c[ch];
                        }
                    }
                }
                for ch in 0..3 {
                    rgb[(y * width + x) * 3 + ch] = (acc[ch] / (taps * taps) as f64) as f32;
                }
                if let (Some(out), Some(src)) = (depth.as_mut(), self.depth.as_ref()) {
                    let xi = (sx.round().max(0.0) as usize).min(self.width - 1);
                    let yi = (sy.round().max(0.0) as usize).min(self.height - 1);
                    out[y * width + x] = src[yi * self.width + xi];
                }
            }
        }
        let [fx, fy, cx, cy] = self.k;
        View {
            width,
            height,
            rgb,
            depth,
            k: [
                fx / s,
                fy / s,
                scale_coord(cx as f32, s as f32) as f64 - ox,
                scale_coord(cy as f32, s as f32) as f64 - oy,
            ],
            pose: self.pose,
        }
    }

    fn bilinear(&self, x: f64, y: f64) -> [f64; 3] {
        let x = x.clamp(0.0, (self.width - 1) as f64);
        let y = y.clamp(0.0, (self.height - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let px = |xx: usize, yy: usize, c: usize| self.rgb[(yy * self.width + xx) * 3 + c] as f64;
        let mut o = [0.0; 3];
        for (c, oc) in o.iter_mut().enumerate() {
            *oc = (1.0 - fx) * (1.0 - fy) * px(x0, y0, c)
                + fx * (1.0 - fy) * px(x1, y0, c)
                + (1.0 - fx) * fy * px(x0, y1, c)
                + fx * fy * px(x1, y1, c);
        }
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An image whose header asks for more than the largest side is refused before
    /// it is decoded (a PNM header of 20000x20000 with three bytes of data).
    #[test]
    fn images_past_the_largest_side_are_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("huge.ppm");
        fs::write(&path, b"P6\n20000 20000\n255\nabc").unwrap();
        let err = format!("{:#}", read_rgb8(&path).unwrap_err());
        assert!(err.contains("above the largest image"), "{err}");
        let small = tmp.path().join("small.ppm");
        fs::write(&small, b"P6\n1 1\n255\nabc").unwrap();
        assert_eq!(read_rgb8(&small).unwrap(), (1, 1, b"abc".to_vec()));
    }

    /// A JPEG cut short is an error naming the file; the whole file reads.
    #[test]
    fn truncated_jpegs_are_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let img =
            image::RgbImage::from_fn(32, 24, |x, y| image::Rgb([x as u8 * 8, y as u8 * 10, 7]));
        let mut jpeg = Vec::new();
        img.write_to(
            &mut std::io::Cursor::new(&mut jpeg),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
        assert!(!is_truncated_jpeg(&jpeg));
        let whole = tmp.path().join("whole.jpg");
        fs::write(&whole, &jpeg).unwrap();
        assert_eq!(read_rgb8(&whole).unwrap().0, 32);
        let cut = tmp.path().join("cut.jpg");
        fs::write(&cut, &jpeg[..jpeg.len() * 2 / 3]).unwrap();
        let err = format!("{:#}", read_rgb8(&cut).unwrap_err());
        assert!(
            err.contains("truncated JPEG") && err.contains("cut.jpg"),
            "{err}"
        );
    }

    /// A rename that fails part-way (the third target is a folder) leaves every
    /// target as it was and no temporary or set-aside file; orphans of a dead
    /// writer are cleaned up by the next write (a set-aside file with its target
    /// missing is put back).
    #[test]
    fn multi_file_writes_are_all_or_nothing_and_orphans_are_cleaned() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        let (a, b, c) = (d.join("a.png"), d.join("b.png"), d.join("c.json"));
        fs::write(&a, b"old a").unwrap();
        fs::write(&b, b"old b").unwrap();
        fs::create_dir(&c).unwrap();
        let files = [
            (a.clone(), &b"new a"[..]),
            (b.clone(), &b"new b"[..]),
            (c.clone(), &b"new c"[..]),
        ];
        let err = write_all_atomic(&files).unwrap_err();
        assert!(format!("{err:#}").contains("c.json"), "{err:#}");
        assert_eq!(fs::read(&a).unwrap(), b"old a");
        assert_eq!(fs::read(&b).unwrap(), b"old b");
        let names = |d: &Path| -> Vec<String> {
            let mut v: Vec<String> = fs::read_dir(d)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        };
        assert_eq!(names(d), ["a.png", "b.png", "c.json"]);
        fs::remove_dir(&c).unwrap();
        write_all_atomic(&files).unwrap();
        assert_eq!(fs::read(&c).unwrap(), b"new c");
        // A dead writer's leftovers: a temporary file, a set-aside file whose target
        // is there, and one whose target is missing.
        let dead = u32::MAX - 1;
        fs::write(d.join(format!(".a.png.tmp{dead}")), b"half").unwrap();
        fs::write(d.join(format!(".a.png.old{dead}")), b"older a").unwrap();
        fs::remove_file(d.join("b.png")).unwrap();
        fs::write(d.join(format!(".b.png.old{dead}")), b"old b").unwrap();
        write_atomic(&a, b"newer a").unwrap();
        write_atomic(&d.join("b.txt"), b"x").unwrap();
        // Only the written name's orphans are touched: b.png's set-aside file stays.
        let aside = format!(".b.png.old{dead}");
        assert_eq!(names(d), [aside.as_str(), "a.png", "b.txt", "c.json"]);
        assert_eq!(fs::read(&a).unwrap(), b"newer a");
        clean_orphans(d, "b.png").unwrap();
        assert_eq!(fs::read(&b).unwrap(), b"old b");
        assert_eq!(names(d), ["a.png", "b.png", "b.txt", "c.json"]);
    }

    #[test]
    fn npy_round_trip() {
        let v: Vec<f32> = (0..12).map(|i| i as f32 * 0.5 - 1.0).collect();
        let bytes = npy_f32(3, 4, &v);
        // The header (magic, version, length, text) is padded to 64 bytes.
        assert_eq!((bytes.len() - 4 * v.len()) % 64, 0);
        let (h, w, back) = parse_npy(&bytes).unwrap();
        assert_eq!((h, w), (3, 4));
        assert_eq!(back, v);
        assert!(parse_npy(&bytes[..bytes.len() - 1]).is_err());
        assert!(parse_npy(b"hello world").is_err());
    }

    #[test]
    fn fit_keeps_the_pixel_centre_rule() {
        // A 640x480 view fitted to 160x128: s = 4 (width-limited: 480/128 = 3.75
        // is smaller, so s = 3.75 and the width is cropped).
        let v = View {
            width: 640,
            height: 480,
            rgb: vec![0.5; 640 * 480 * 3],
            depth: Some(vec![2.0; 640 * 480]),
            k: [500.0, 500.0, 319.5, 239.5],
            pose: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
        };
        let f = v.fit(160, 128);
        let s = 3.75;
        assert!((f.k[0] - 500.0 / s).abs() < 1e-9);
        // The principal point at the centre stays at the centre.
        assert!(
            (f.k[2] - 79.5).abs() < 0.5 && (f.k[3] - 63.5).abs() < 1e-9,
            "{:?}",
            f.k
        );
        assert!(f.depth.unwrap().iter().all(|&d| d == 2.0));
        assert!(f.rgb.iter().all(|&c| (c - 0.5).abs() < 1e-6));
    }
}

#[cfg(test)]
mod header_tests {
    use super::*;

    fn frame(image: &str, depth: Option<&str>) -> FrameEntry {
        FrameEntry {
            image: image.into(),
            depth: depth.map(Into::into),
            depth_scale: 0.001,
            depth_invalid: None,
            depth_k: None,
            depth_from_disparity: None,
            depth_range: None,
            k: [10.0, 10.0, 8.0, 4.0],
            pose: [[0.0; 4]; 4],
        }
    }

    /// Header checks at import: the right size and kind pass; another size, an
    /// 8-bit depth map and a PNG cut short fail, naming the file.
    #[test]
    fn frame_files_are_checked_from_their_headers() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let rgb = image::RgbImage::from_pixel(16, 8, image::Rgb([10, 20, 30]));
        rgb.save(d.join("a.png")).unwrap();
        image::RgbImage::new(8, 8)
            .save(d.join("small.png"))
            .unwrap();
        image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(16, 8, image::Luma([1000u16]))
            .save(d.join("depth.png"))
            .unwrap();
        image::GrayImage::new(16, 8)
            .save(d.join("depth8.png"))
            .unwrap();
        let bytes = fs::read(d.join("a.png")).unwrap();
        fs::write(d.join("cut.png"), &bytes[..bytes.len() - 20]).unwrap();
        let check = |f: FrameEntry| check_frame_files(&f, d, (16, 8));
        check(frame("a.png", Some("depth.png"))).unwrap();
        for (f, name) in [
            (frame("small.png", None), "small.png"),
            (frame("a.png", Some("depth8.png")), "depth8.png"),
            (frame("cut.png", None), "cut.png"),
        ] {
            let err = format!("{:#}", check(f).unwrap_err());
            assert!(err.contains(name), "{err}");
        }
    }
}

#[cfg(test)]
mod jpeg_tests {
    use super::*;

    /// A JPEG the test encodes reads back clean; cut in half and closed with an
    /// end marker it decodes without an error (the decoder fills the rest), with
    /// one textured block repeated along its bottom, which read_rgb8 warns of.
    #[test]
    fn a_half_jpeg_with_an_end_marker_is_recognised() {
        let (w, h) = (64u32, 48u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
        let mut bytes = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 90)
            .encode(&rgb, w, h, image::ExtendedColorType::Rgb8)
            .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.jpg");
        fs::write(&good, &bytes).unwrap();
        let mut cut = bytes[..bytes.len() / 2].to_vec();
        cut.extend_from_slice(&[0xFF, 0xD9]);
        let bad = dir.path().join("cut.jpg");
        fs::write(&bad, &cut).unwrap();
        // It decodes without an error, so read_rgb8 warns from its pixels.
        let (_, _, pixels) = read_rgb8(&bad).unwrap();
        assert!(looks_cut_short(64, 48, &pixels));
        let (_, _, pixels) = read_rgb8(&good).unwrap();
        assert!(!looks_cut_short(64, 48, &pixels));
        // A flat border (identical, untextured tiles) is not taken for damage.
        let mut border = pixels.clone();
        border[(32 * 64 * 3)..].fill(0);
        assert!(!looks_cut_short(64, 48, &border));
    }
}
