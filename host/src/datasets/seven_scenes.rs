//! Microsoft 7-Scenes sequence folders: `frame-XXXXXX.color.png` (or `.color.jpg`),
//! `frame-XXXXXX.depth.png` (16-bit millimetres; 0 and 65535 = no value) and
//! `frame-XXXXXX.pose.txt` (4x4 camera-to-world, row-major, metres). Intrinsics from
//! `camera-intrinsics.txt` (3x3 K) when present, else the dataset's published
//! fx = fy = 585, cx = 320, cy = 240.

use super::{frame, numbers, read_matrix4};
use crate::io::FrameEntry;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// The intrinsics 7-Scenes publishes for its Kinect colour camera (640x480).
pub const DEFAULT_K: [f64; 4] = [585.0, 585.0, 320.0, 240.0];

/// The frames of a 7-Scenes sequence folder, in frame order.
pub fn read(dir: &Path) -> Result<Vec<FrameEntry>> {
    let k = match std::fs::read_to_string(dir.join("camera-intrinsics.txt")) {
        Ok(text) => {
            let v = numbers(&text).context("in camera-intrinsics.txt")?;
            if v.len() < 9 {
                bail!(
                    "camera-intrinsics.txt needs a 3x3 matrix, found {} numbers",
                    v.len()
                );
            }
            [v[0], v[4], v[2], v[5]]
        }
        Err(_) => DEFAULT_K,
    };
    let mut frames = Vec::new();
    for i in 0.. {
        let stem = dir.join(format!("frame-{i:06}"));
        let pose_path = stem.with_extension("pose.txt");
        if !pose_path.is_file() {
            break;
        }
        let image = ["color.png", "color.jpg"]
            .iter()
            .map(|e| stem.with_extension(e))
            .find(|p| p.is_file())
            .with_context(|| format!("frame {i}: no frame-{i:06}.color.png or .color.jpg"))?;
        let depth = stem.with_extension("depth.png");
        let mut f = frame(&image, &depth, 0.001, k, read_matrix4(&pose_path)?)?;
        f.depth_invalid = Some(65535.0);
        frames.push(f);
    }
    Ok(frames)
}
