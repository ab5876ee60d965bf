//! Multi-frame depth fusion: a sparse TSDF volume, surface extraction, a mesh type with
//! PLY input/output, a software renderer and point-cloud comparison metrics.
//!
//! Conventions shared by every submodule:
//! - intrinsics `k = [fx, fy, cx, cy]` in pixels, pixel (u, v) has its centre at (u, v), so a
//!   camera point (x, y, z) projects to `u = fx*x/z + cx`, `v = fy*y/z + cy`;
//! - poses are camera-to-world, row-major 4x4 `[[f64; 4]; 4]`; the camera looks along +z with
//!   x right and y down;
//! - depth maps are row-major `height x width` `f32` metres, 0 or non-finite meaning no value;
//! - colour images are RGB8, row-major, interleaved (HWC);
//! - all world coordinates are metres.

pub mod compare;
pub mod mesh;
pub mod render;
pub mod surface;
pub mod tsdf;

/// Row-major 4x4 camera-to-world transform.
pub type Pose = [[f64; 4]; 4];

/// Applies the rigid (or affine) transform `pose` to `point`.
pub(crate) fn transform_point(pose: &Pose, point: [f64; 3]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (row, value) in out.iter_mut().enumerate() {
        *value = pose[row][0] * point[0]
            + pose[row][1] * point[1]
            + pose[row][2] * point[2]
            + pose[row][3];
    }
    out
}

/// Inverse of a rigid camera-to-world pose (rotation transposed, translation rotated back).
pub(crate) fn invert_rigid(pose: &Pose) -> Pose {
    let mut inverse = [[0.0; 4]; 4];
    for row in 0..3 {
        for col in 0..3 {
            inverse[row][col] = pose[col][row];
        }
        inverse[row][3] = -(0..3).map(|i| pose[i][row] * pose[i][3]).sum::<f64>();
    }
    inverse[3][3] = 1.0;
    inverse
}

/// Errors unless every pose entry is finite and the 3x3 part is a rotation (orthonormal to 1e-3).
pub(crate) fn check_pose(pose: &Pose) -> anyhow::Result<()> {
    if pose.iter().flatten().any(|value| !value.is_finite()) {
        anyhow::bail!("pose has non-finite entries: {pose:?}");
    }
    for a in 0..3 {
        for b in 0..3 {
            let dot: f64 = (0..3).map(|i| pose[i][a] * pose[i][b]).sum();
            let expected = if a == b { 1.0 } else { 0.0 };
            if (dot - expected).abs() > 1e-3 {
                anyhow::bail!("pose rotation is not orthonormal (columns {a},{b} dot {dot})");
            }
        }
    }
    Ok(())
}

/// Errors unless `k = [fx, fy, cx, cy]` is finite with positive focal lengths.
pub(crate) fn check_intrinsics(k: &[f64; 4]) -> anyhow::Result<()> {
    if k.iter().any(|value| !value.is_finite()) || k[0] <= 0.0 || k[1] <= 0.0 {
        anyhow::bail!("intrinsics must be finite with fx, fy > 0, got {k:?}");
    }
    Ok(())
}
