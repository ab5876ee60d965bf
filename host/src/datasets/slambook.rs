//! The slambook RGB-D layout (chapter 5 `joinMap` of the public "14 lectures on
//! visual SLAM" repository): `color/{1..N}.png`, `depth/{1..N}.pgm` (16-bit
//! millimetres, 0 = no value) and `pose.txt`, line i for frame i:
//! `tx ty tz qx qy qz qw`, camera-to-world. Intrinsics from `intrinsics.txt`
//! (`fx fy cx cy`) when present, else the ones `joinMap` uses ([`DEFAULT_K`]).

use super::camera::pose_from_quaternion;
use super::parse::{frame, intrinsics_file, numbers};
use crate::io::FrameEntry;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// The Kinect intrinsics of slambook's `joinMap` (640x480).
pub const DEFAULT_K: [f64; 4] = [518.0, 519.0, 325.5, 253.5];

/// The frames of a slambook folder, in `pose.txt` order.
pub fn read(dir: &Path) -> Result<Vec<FrameEntry>> {
    let text = std::fs::read_to_string(dir.join("pose.txt")).context("cannot read pose.txt")?;
    let k = intrinsics_file(dir, "intrinsics.txt", DEFAULT_K)?;
    let mut frames = Vec::new();
    for (i, line) in text.lines().filter(|l| !l.trim().is_empty()).enumerate() {
        let v = numbers(line).with_context(|| format!("pose.txt line {}", i + 1))?;
        if v.len() != 7 {
            bail!("pose.txt line {}: expected `tx ty tz qx qy qz qw`", i + 1);
        }
        let image = dir.join(format!("color/{}.png", i + 1));
        let depth = dir.join(format!("depth/{}.pgm", i + 1));
        if !image.is_file() {
            bail!(
                "pose.txt has {} lines but {} is missing",
                i + 1,
                image.display()
            );
        }
        let pose = pose_from_quaternion([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]])?;
        frames.push(frame(&image, &depth, 0.001, k, pose)?);
    }
    Ok(frames)
}
