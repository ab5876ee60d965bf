//! A classical, non-learned baseline: plane-sweep stereo with ZNCC.
//!
//! For fronto-parallel planes of the reference camera uniform in inverse depth over a
//! fixed prior range (never taken from the evaluated tuple's ground truth; 0.5-8 m
//! indoors by default), every source image is warped onto the reference through the
//! plane (bilinear, in f64, computed here from the poses, not with the core's
//! reprojection), and the matching cost is `1 - ZNCC` over a square window of the
//! grey images (pixels whose warp leaves the source are left out of the window; a
//! window with fewer than half its pixels is no match), averaged over the sources
//! that match. Winner-take-all over the planes, refined to sub-plane precision by a
//! parabola through the best plane's cost and its neighbours' (in inverse depth).
//! Pixels that no plane matches get the median of the matched pixels' depth.

use crate::io::View;

/// Parameters of the sweep.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SweepConfig {
    /// Nearest plane, metres.
    pub near: f64,
    /// Farthest plane, metres.
    pub far: f64,
    /// Number of planes (uniform in inverse depth).
    pub planes: usize,
    /// Window side (odd), pixels.
    pub window: usize,
}

impl Default for SweepConfig {
    fn default() -> Self {
        SweepConfig {
            near: 0.5,
            far: 8.0,
            planes: 64,
            window: 5,
        }
    }
}

/// Grey value (Rec. 601 luma) of an RGB `[0, 1]` HWC image.
fn grey(v: &View) -> Vec<f64> {
    v.rgb
        .chunks_exact(3)
        .map(|c| 0.299 * c[0] as f64 + 0.587 * c[1] as f64 + 0.114 * c[2] as f64)
        .collect()
}

/// `T_src^-1 T_ref` of two camera-to-world poses as `(R, t)`: `X_src = R X_ref + t`.
pub fn relative(ref_pose: &[[f64; 4]; 4], src_pose: &[[f64; 4]; 4]) -> ([[f64; 3]; 3], [f64; 3]) {
    let mut r = [[0.0; 3]; 3];
    let mut t = [0.0; 3];
    for i in 0..3 {
        for j in 0..3 {
            // (R_src^T R_ref)_ij
            r[i][j] = (0..3).map(|k| src_pose[k][i] * ref_pose[k][j]).sum();
        }
        t[i] = (0..3)
            .map(|k| src_pose[k][i] * (ref_pose[k][3] - src_pose[k][3]))
            .sum();
    }
    (r, t)
}

/// The source grey image warped onto the reference grid through the plane at depth
/// `d`; NaN where the warp leaves the source or falls behind it.
fn warp(ref_view: &View, src: &View, src_grey: &[f64], d: f64) -> Vec<f64> {
    let (w, h) = (ref_view.width, ref_view.height);
    let [fx, fy, cx, cy] = ref_view.k;
    let [sfx, sfy, scx, scy] = src.k;
    let (r, t) = relative(&ref_view.pose, &src.pose);
    let mut out = vec![f64::NAN; w * h];
    for y in 0..h {
        for x in 0..w {
            let p = [(x as f64 - cx) / fx * d, (y as f64 - cy) / fy * d, d];
            let q: Vec<f64> = (0..3)
                .map(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + t[i])
                .collect();
            if q[2] <= 1e-6 {
                continue;
            }
            let u = sfx * q[0] / q[2] + scx;
            let v = sfy * q[1] / q[2] + scy;
            if u < 0.0 || v < 0.0 || u > (src.width - 1) as f64 || v > (src.height - 1) as f64 {
                continue;
            }
            let (u0, v0) = (u.floor() as usize, v.floor() as usize);
            let (u1, v1) = ((u0 + 1).min(src.width - 1), (v0 + 1).min(src.height - 1));
            let (a, b) = (u - u0 as f64, v - v0 as f64);
            let at = |xx: usize, yy: usize| src_grey[yy * src.width + xx];
            out[y * w + x] = (1.0 - b) * ((1.0 - a) * at(u0, v0) + a * at(u1, v0))
                + b * ((1.0 - a) * at(u0, v1) + a * at(u1, v1));
        }
    }
    out
}

/// `1 - ZNCC` per pixel between `a` and `b` over a `win x win` window, using only the
/// pixels where `b` is finite; NaN where fewer than half the window is usable or
/// either patch is flat.
fn zncc_cost(a: &[f64], b: &[f64], w: usize, h: usize, win: usize) -> Vec<f64> {
    let r = (win / 2) as isize;
    let need = (win * win).div_ceil(2);
    let mut out = vec![f64::NAN; w * h];
    for y in 0..h as isize {
        for x in 0..w as isize {
            let (mut n, mut sa, mut sb, mut saa, mut sbb, mut sab) =
                (0usize, 0.0, 0.0, 0.0, 0.0, 0.0);
            for dy in -r..=r {
                for dx in -r..=r {
                    let (xx, yy) = (x + dx, y + dy);
                    if xx < 0 || yy < 0 || xx >= w as isize || yy >= h as isize {
                        continue;
                    }
                    let i = yy as usize * w + xx as usize;
                    if !b[i].is_finite() {
                        continue;
                    }
                    n += 1;
                    sa += a[i];
                    sb += b[i];
                    saa += a[i] * a[i];
                    sbb += b[i] * b[i];
                    sab += a[i] * b[i];
                }
            }
            if n < need {
                continue;
            }
            let nf = n as f64;
            let va = saa - sa * sa / nf;
            let vb = sbb - sb * sb / nf;
            if va <= 1e-9 || vb <= 1e-9 {
                continue;
            }
            let cov = sab - sa * sb / nf;
            out[y as usize * w + x as usize] = 1.0 - cov / (va * vb).sqrt();
        }
    }
    out
}

/// Plane-sweep depth of `views[0]` (metres, its `width x height`) from the others.
pub fn plane_sweep(views: &[View], cfg: &SweepConfig) -> Vec<f32> {
    let reference = &views[0];
    let (w, h) = (reference.width, reference.height);
    let planes = cfg.planes.max(2);
    let (inv_near, inv_far) = (1.0 / cfg.near, 1.0 / cfg.far);
    let inv = |i: f64| inv_far + (inv_near - inv_far) * i / (planes - 1) as f64;
    let ref_grey = grey(reference);
    let src_grey: Vec<Vec<f64>> = views[1..].iter().map(grey).collect();
    // cost[plane][pixel], NaN = no source matched.
    let mut cost = vec![vec![f64::NAN; w * h]; planes];
    for (i, plane_cost) in cost.iter_mut().enumerate() {
        let d = 1.0 / inv(i as f64);
        let mut sum = vec![0.0; w * h];
        let mut count = vec![0u32; w * h];
        for (src, sg) in views[1..].iter().zip(&src_grey) {
            let c = zncc_cost(&ref_grey, &warp(reference, src, sg, d), w, h, cfg.window);
            for p in 0..w * h {
                if c[p].is_finite() {
                    sum[p] += c[p];
                    count[p] += 1;
                }
            }
        }
        for p in 0..w * h {
            if count[p] > 0 {
                plane_cost[p] = sum[p] / count[p] as f64;
            }
        }
    }
    let mut depth = vec![f32::NAN; w * h];
    for (p, dp) in depth.iter_mut().enumerate() {
        let best = (0..planes)
            .filter(|&i| cost[i][p].is_finite())
            .min_by(|&a, &b| cost[a][p].total_cmp(&cost[b][p]));
        let Some(b) = best else { continue };
        let mut offset = 0.0;
        if b > 0 && b + 1 < planes {
            let (c0, c1, c2) = (cost[b - 1][p], cost[b][p], cost[b + 1][p]);
            let curvature = c0 - 2.0 * c1 + c2;
            if c0.is_finite() && c2.is_finite() && curvature > 1e-12 {
                offset = (0.5 * (c0 - c2) / curvature).clamp(-0.5, 0.5);
            }
        }
        *dp = (1.0 / inv(b as f64 + offset)) as f32;
    }
    let mut matched: Vec<f32> = depth.iter().copied().filter(|d| d.is_finite()).collect();
    let fill = if matched.is_empty() {
        ((cfg.near * cfg.far).sqrt()) as f32
    } else {
        let mid = matched.len() / 2;
        *matched.select_nth_unstable_by(mid, f32::total_cmp).1
    };
    for d in &mut depth {
        if !d.is_finite() {
            *d = fill;
        }
    }
    depth
}
