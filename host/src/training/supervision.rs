//! Ground truth at the network's 1/8 resolution, from full-resolution depth and
//! poses: the low-resolution depth and the flow (matches) it implies.
//!
//! Rule: low-resolution pixel `(x, y)` (scale `s`, normally 8) takes the depth of
//! full-resolution pixel `(s x + s/2, s y + s/2)` — the lower-right of the central
//! pixels of its block (its exact centre `s x + (s - 1) / 2` falls between pixels).
//! Its ground-truth match in a source view is the projection of the point at that
//! depth on the low-resolution reference ray through `(x, y)`, so the low-resolution
//! depth and matches are exactly consistent with each other (triangulating the
//! matches returns the depth), computed in f64.

use corrdepth_core::geometry::{Intrinsics, RelativePose};

/// Low-resolution depth (metres, 0 = no value) of a `width x height` full-res map.
pub fn low_res_depth(
    depth: &[f32],
    width: usize,
    height: usize,
    s: usize,
) -> (usize, usize, Vec<f32>) {
    let (w, h) = (width / s, height / s);
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (
                (s * x + s / 2).min(width - 1),
                (s * y + s / 2).min(height - 1),
            );
            let d = depth[fy * width + fx];
            out[y * w + x] = if d.is_finite() && d > 0.0 { d } else { 0.0 };
        }
    }
    (w, h, out)
}

/// Matches `(x, y)` in a source view of every pixel of a `w x h` depth map, in
/// f64: `K_src (R K_ref^-1 (x, y, 1) d + t)`. Pixels without depth, or behind the
/// source camera, get NaN.
pub fn matches_from_depth(
    depth: &[f32],
    w: usize,
    h: usize,
    k_ref: &Intrinsics,
    k_src: &Intrinsics,
    rel: &RelativePose,
) -> Vec<f32> {
    let r = rel.r.map(|row| row.map(|v| v as f64));
    let t = rel.t.map(|v| v as f64);
    let mut out = vec![f32::NAN; 2 * w * h];
    for y in 0..h {
        for x in 0..w {
            let d = depth[y * w + x] as f64;
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let v = [
                (x as f64 - k_ref.cx as f64) / k_ref.fx as f64 * d,
                (y as f64 - k_ref.cy as f64) / k_ref.fy as f64 * d,
                d,
            ];
            let q: Vec<f64> = (0..3)
                .map(|i| r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2] + t[i])
                .collect();
            if q[2] <= 1e-9 {
                continue;
            }
            let i = y * w + x;
            out[2 * i] = (k_src.fx as f64 * q[0] / q[2] + k_src.cx as f64) as f32;
            out[2 * i + 1] = (k_src.fy as f64 * q[1] / q[2] + k_src.cy as f64) as f32;
        }
    }
    out
}
