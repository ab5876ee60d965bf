//! Rectified stereo pairs in the Middlebury / ETH3D two-view layout: `im0.png`
//! (reference, left), `im1.png`, `disp0.pfm` (disparity of im0 in pixels, PFM,
//! `inf` = no value) and `calib.txt` (`cam0=[fx 0 cx; 0 fy cy; 0 0 1]`, `doffs`,
//! `baseline` in millimetres). Two frames: cam0 at the origin, cam1 translated by
//! +baseline along x (camera-to-world). Depth = fx (baseline / 1000) / (d + doffs),
//! converted when the depth is read (the frame's `depth_from_disparity`).

use super::parse::{numbers, path_string};
use crate::io::FrameEntry;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// `key=value` of calib.txt.
fn calib_value<'a>(text: &'a str, key: &str) -> Result<&'a str> {
    text.lines()
        .find_map(|l| l.trim().strip_prefix(key).and_then(|r| r.strip_prefix('=')))
        .with_context(|| format!("calib.txt has no `{key}=`"))
}

/// The two frames of a stereo pair folder.
pub fn read(dir: &Path) -> Result<Vec<FrameEntry>> {
    let text = std::fs::read_to_string(dir.join("calib.txt")).context("cannot read calib.txt")?;
    let cam0 = numbers(&calib_value(&text, "cam0")?.replace(['[', ']', ';'], " "))?;
    if cam0.len() != 9 {
        bail!("calib.txt: cam0 needs a 3x3 matrix");
    }
    let k = [cam0[0], cam0[4], cam0[2], cam0[5]];
    let baseline = calib_value(&text, "baseline")?
        .trim()
        .parse::<f64>()
        .context("calib.txt baseline")?
        / 1000.0;
    let doffs = calib_value(&text, "doffs")?
        .trim()
        .parse::<f64>()
        .context("calib.txt doffs")?;
    if !(baseline > 0.0 && baseline.is_finite()) {
        bail!("calib.txt: baseline must be positive");
    }
    let pose = |x: f64| {
        [
            [1.0, 0.0, 0.0, x],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    };
    let disparity = dir.join("disp0.pfm");
    let frame = |image: &str, depth: Option<String>, x: f64| -> Result<FrameEntry> {
        Ok(FrameEntry {
            image: path_string(&dir.join(image))?,
            depth_from_disparity: depth.as_ref().map(|_| [k[0] * baseline, doffs]),
            depth_range: None,
            depth,
            depth_scale: 1.0,
            depth_invalid: None,
            depth_k: None,
            k,
            pose: pose(x),
        })
    };
    let d0 = if disparity.is_file() {
        Some(path_string(&disparity)?)
    } else {
        None
    };
    Ok(vec![
        frame("im0.png", d0, 0.0)?,
        frame("im1.png", None, baseline)?,
    ])
}
