//! Camera checks and conversions the dataset loaders share: rigid poses,
//! intrinsics matrices, quaternions.

use anyhow::{bail, ensure, Result};

/// Refuses a pose (4x4) that is not rigid, by the core's own rule
/// ([`corrdepth_core::geometry::Pose::from_matrix`], tolerance
/// [`corrdepth_core::geometry::ROTATION_TOL`]), so that an import refuses what
/// `estimate` would: a non-finite entry, a rotation block that is not orthonormal
/// (scaled, sheared), a reflection, or a last row other than `0 0 0 1`.
pub fn check_rigid(m: &[[f64; 4]; 4]) -> Result<()> {
    let m32 = m.map(|row| row.map(|v| v as f32));
    match corrdepth_core::geometry::Pose::from_matrix(&m32, 0) {
        Ok(_) => Ok(()),
        Err(corrdepth_core::Error::BadPose { what, .. }) => bail!(
            "the pose is not rigid: {what} (tolerance {})",
            corrdepth_core::geometry::ROTATION_TOL
        ),
        Err(e) => bail!("the pose is refused: {e}"),
    }
}

/// Refuses a 3x3 K (row-major, 9 numbers) the manifest's `fx fy cx cy` cannot
/// represent: fx or fy not finite and > 0, a skew, or a last row other than `0 0 1`.
pub fn check_intrinsics_matrix(v: &[f64]) -> Result<()> {
    ensure!(v.len() == 9, "a 3x3 K needs 9 numbers, found {}", v.len());
    ensure!(
        v.iter().all(|x| x.is_finite()),
        "K has a non-finite entry: {v:?}"
    );
    ensure!(
        v[0] > 0.0 && v[4] > 0.0,
        "K needs fx > 0 and fy > 0, found fx = {} and fy = {}",
        v[0],
        v[4]
    );
    ensure!(
        v[1] == 0.0,
        "K has a skew term ({} at row 1, column 2): only fx, fy, cx, cy are supported",
        v[1]
    );
    ensure!(
        v[3] == 0.0 && v[6..9] == [0.0, 0.0, 1.0],
        "K's lower rows are [{}, {}, {}] and {:?}: an upper-triangular K with last row 0 0 1 \
         is needed",
        v[3],
        v[4],
        v[5],
        &v[6..9]
    );
    Ok(())
}

/// Camera-to-world from a translation and a unit quaternion `(qx, qy, qz, qw)`
/// (normalised here), as TUM's `groundtruth.txt` stores them.
pub fn pose_from_quaternion(t: [f64; 3], q: [f64; 4]) -> Result<[[f64; 4]; 4]> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(n > 1e-9 && n.is_finite()) || t.iter().any(|v| !v.is_finite()) {
        bail!("degenerate pose: translation {t:?}, quaternion {q:?}");
    }
    let [x, y, z, w] = q.map(|v| v / n);
    Ok([
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
            t[0],
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
            t[1],
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
            t[2],
        ],
        [0.0, 0.0, 0.0, 1.0],
    ])
}

/// Intrinsics `(fx, fy, cx, cy)` from the upper-left 3x3 of a row-major matrix.
pub(crate) fn intrinsics_of(m: &[[f64; 4]; 4]) -> [f64; 4] {
    [m[0][0], m[1][1], m[0][2], m[1][2]]
}
