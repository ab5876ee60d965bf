//! Cameras and multi-view geometry.
//!
//! # Conventions
//! - Pixels: x right, y down, pixel centres at integer coordinates (`(0, 0)` is the
//!   centre of the top-left pixel).
//! - Resolution changes go through [`scale_coord`] / [`Intrinsics::scaled`] and
//!   nothing else: for a downscale by `s`, `x_low = (x + 0.5) / s - 0.5`.
//! - Intrinsics `K = (fx, fy, cx, cy)` in pixels, one per view.
//! - Poses are camera-to-world (ScanNet `pose/*.txt`): `X_world = R X_cam + t`.
//!   The relative pose from the reference to source k is `T_k^-1 * T_ref`, so that
//!   `X_k = R_k X_ref + t_k` ([`RelativePose`]).
//! - Depth is the camera-frame `z`, in metres.

mod camera;
mod reproject;
mod triangulate;

pub use camera::{
    scale_coord, unscale_coord, Cameras, Intrinsics, Pose, RelativePose, SourceView,
    MAX_SOURCE_VIEWS, ROTATION_TOL,
};
pub use reproject::{reproject, MIN_Z};
pub use triangulate::{
    flags, triangulate_map, triangulate_point, PointEstimate, TriangulationConfig,
    TriangulationStats,
};

/// Pixels `w * h` and interleaved-coordinate length `2 w h` of a map, or an error
/// for a zero side or a size that overflows `usize`.
pub(crate) fn map_len(w: usize, h: usize) -> Result<(usize, usize), crate::error::Error> {
    if w == 0 || h == 0 {
        return Err(crate::error::Error::BadDimensions {
            what: "map has a zero dimension",
        });
    }
    let big = crate::error::Error::BadDimensions {
        what: "map too large",
    };
    let n = w.checked_mul(h).ok_or(big)?;
    Ok((n, n.checked_mul(2).ok_or(big)?))
}
