//! Closed-form multi-view triangulation of a reference pixel from its matches.
//!
//! For reference pixel `p` with ray `v = K^-1 p̄` and matches `p_k` in source views
//! with rays `u_k = K_k^-1 p̄_k`, the depth `d` minimises (the paper's eq. 2)
//!
//! ```text
//! E(d) = sum_k | u_k x (R_k v d + t_k) |^2 = sum_k | d a_k + b_k |^2,
//! a_k = u_k x (R_k v),  b_k = u_k x t_k,   so   d = -sum(a_k . b_k) / sum(a_k . a_k).
//! ```
//!
//! # Precision
//! `a_k` is the cross product of two nearly parallel rays: its size is the sine of
//! the parallax angle, and forming it in f32 costs a few `eps_f32 / parallax` of
//! relative depth (about 1e-4 for a point 20 m away seen over a 5 cm baseline). The
//! per-pixel terms are therefore evaluated in **f64** (inputs and outputs stay
//! f32). This deviates from the design's "geometry in f32" (docs/architecture.md, "Deviations"): on the Cortex-M4F/M7
//! f64 is software-emulated, but triangulation runs once per 1/8-resolution pixel
//! (a few hundred pixels for `tiny`), a negligible share of an inference.
//!
//! # Validity and the fill rule
//! A pixel is flagged (see [`flags`]) when its RMS parallax sine
//! `sqrt(sum |a_k|^2 / sum |u_k|^2 |R_k v|^2)` is below
//! [`TriangulationConfig::min_parallax`] or not finite (no parallax), when `d` is
//! not finite, when `d <= 0`, when `d` lies outside `[min_depth, max_depth]`, or
//! when the point is behind a source camera. Views whose match is not finite are
//! left out of the sums; a pixel with no usable view is flagged non-finite.
//!
//! Flagged pixels of a map are filled, so the refinement stage always starts from a
//! usable depth: each gets the arithmetic mean of the *unflagged* pixels in its 3x3
//! neighbourhood, or, when it has none, the geometric mean of all unflagged depths
//! of the map, or, when the map has none, [`TriangulationConfig::fallback_depth`].
//! Filled pixels keep their reason flag and gain [`flags::FILLED`].

use super::{Intrinsics, SourceView, MAX_SOURCE_VIEWS};
use crate::error::{check_len, Error};
use crate::kernel::Kernel;
use wide::f64x4;

/// Per-pixel validity flags written by [`triangulate_map`] (bit set).
pub mod flags {
    /// Triangulated depth is valid.
    pub const VALID: u8 = 0;
    /// Rays (nearly) parallel: pure rotation, or a point at the epipole or at infinity.
    pub const NO_PARALLAX: u8 = 1;
    /// Depth `<= 0`: the point is behind the reference camera.
    pub const NOT_POSITIVE: u8 = 2;
    /// The point lies behind (or on the plane of) a source camera.
    pub const BEHIND_SOURCE: u8 = 4;
    /// A non-finite intermediate, or no view with a finite match.
    pub const NON_FINITE: u8 = 8;
    /// Positive and finite, but outside `[min_depth, max_depth]`.
    pub const OUT_OF_RANGE: u8 = 16;
    /// The stored depth is a fill value (see the module docs), not a triangulation.
    pub const FILLED: u8 = 0x80;
}

/// Thresholds of the triangulation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriangulationConfig {
    /// Smallest accepted RMS sine of the parallax angle (radians for small angles).
    pub min_parallax: f32,
    /// Smallest accepted depth, metres.
    pub min_depth: f32,
    /// Largest accepted depth, metres.
    pub max_depth: f32,
    /// Depth given to every pixel when no pixel of the map is valid, metres.
    pub fallback_depth: f32,
}

impl Default for TriangulationConfig {
    /// `min_parallax = 1e-3` (0.06 deg), depths in `[1e-3, 1e3]` m, fallback 1 m.
    fn default() -> Self {
        TriangulationConfig {
            min_parallax: 1e-3,
            min_depth: 1e-3,
            max_depth: 1e3,
            fallback_depth: 1.0,
        }
    }
}

impl TriangulationConfig {
    fn validate(&self) -> Result<(), Error> {
        let ok = self.min_parallax.is_finite()
            && self.min_parallax >= 0.0
            && self.min_depth.is_finite()
            && self.min_depth >= 0.0
            && self.max_depth.is_finite()
            && self.max_depth > self.min_depth
            && self.fallback_depth.is_finite()
            && self.fallback_depth > 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::BadParameter {
                what: "triangulation config needs finite min_parallax >= 0, 0 <= min_depth < max_depth, fallback_depth > 0",
            })
        }
    }
}

/// The triangulation of one pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointEstimate {
    /// Depth in metres; meaningful only when `flag == flags::VALID`.
    pub depth: f32,
    /// [`flags::VALID`] or the reason bits.
    pub flag: u8,
    /// RMS parallax sine over the views used.
    pub parallax: f32,
}

/// Counts of a map triangulation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TriangulationStats {
    /// Pixels with a valid triangulated depth.
    pub valid: usize,
    /// Pixels flagged [`flags::NO_PARALLAX`].
    pub no_parallax: usize,
    /// Pixels flagged [`flags::NOT_POSITIVE`].
    pub not_positive: usize,
    /// Pixels flagged [`flags::BEHIND_SOURCE`].
    pub behind_source: usize,
    /// Pixels flagged [`flags::NON_FINITE`].
    pub non_finite: usize,
    /// Pixels flagged [`flags::OUT_OF_RANGE`].
    pub out_of_range: usize,
    /// The global fill value used (geometric mean of valid depths, or the fallback).
    pub fill_depth: f32,
}

/// Sums of one pixel over its views, and what the classification needs per view.
#[derive(Clone, Copy, Default)]
struct Sums {
    aa: f64,
    ab: f64,
    nn: f64,
    /// `(R_k v).z` and `t_k.z` per view, and whether the view was used.
    mz: [f64; MAX_SOURCE_VIEWS],
    tz: [f64; MAX_SOURCE_VIEWS],
    used: [bool; MAX_SOURCE_VIEWS],
}

/// A view's constants in f64.
#[derive(Clone, Copy)]
struct ViewF64 {
    r: [[f64; 3]; 3],
    t: [f64; 3],
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

impl ViewF64 {
    fn new(v: &SourceView) -> Self {
        let mut r = [[0.0; 3]; 3];
        for (ro, ri) in r.iter_mut().zip(v.rel.r.iter()) {
            for (o, i) in ro.iter_mut().zip(ri.iter()) {
                *o = *i as f64;
            }
        }
        ViewF64 {
            r,
            t: [v.rel.t[0] as f64, v.rel.t[1] as f64, v.rel.t[2] as f64],
            fx: v.k.fx as f64,
            fy: v.k.fy as f64,
            cx: v.k.cx as f64,
            cy: v.k.cy as f64,
        }
    }
}

fn classify(s: &Sums, nviews: usize, cfg: &TriangulationConfig) -> PointEstimate {
    let invalid = |flag, parallax| PointEstimate {
        depth: 0.0,
        flag,
        parallax,
    };
    if !s.used[..nviews].iter().any(|&u| u) {
        return invalid(flags::NON_FINITE, 0.0);
    }
    let par2 = s.aa / s.nn;
    let parallax = libm::sqrt(par2) as f32;
    let minp = cfg.min_parallax as f64;
    if !par2.is_finite() || par2 < minp * minp || s.aa <= 0.0 {
        return invalid(flags::NO_PARALLAX, parallax);
    }
    let d = -s.ab / s.aa;
    if !d.is_finite() {
        return invalid(flags::NON_FINITE, parallax);
    }
    if d <= 0.0 {
        return invalid(flags::NOT_POSITIVE, parallax);
    }
    for k in 0..nviews {
        if s.used[k] && d * s.mz[k] + s.tz[k] <= super::MIN_Z as f64 {
            return invalid(flags::BEHIND_SOURCE, parallax);
        }
    }
    let df = d as f32;
    // The f32 value must itself be a usable depth (no overflow to inf, no underflow to 0).
    if !(df.is_finite() && df > 0.0) || df < cfg.min_depth || df > cfg.max_depth {
        return invalid(flags::OUT_OF_RANGE, parallax);
    }
    PointEstimate {
        depth: df,
        flag: flags::VALID,
        parallax,
    }
}

/// Scalar reference: the sums of pixel ray `v = (vx, vy, 1)` over `views`.
/// Every operation is written in the order the SIMD kernel uses.
fn sums_scalar(vx: f64, vy: f64, views: &[ViewF64], matches: &[[f32; 2]]) -> Sums {
    let mut s = Sums::default();
    for (k, (vw, m)) in views.iter().zip(matches.iter()).enumerate() {
        if !(m[0].is_finite() && m[1].is_finite()) {
            continue;
        }
        let r = &vw.r;
        let mx = r[0][0] * vx + r[0][1] * vy + r[0][2];
        let my = r[1][0] * vx + r[1][1] * vy + r[1][2];
        let mz = r[2][0] * vx + r[2][1] * vy + r[2][2];
        let u0 = (m[0] as f64 - vw.cx) / vw.fx;
        let u1 = (m[1] as f64 - vw.cy) / vw.fy;
        let a0 = u1 * mz - my;
        let a1 = mx - u0 * mz;
        let a2 = u0 * my - u1 * mx;
        let b0 = u1 * vw.t[2] - vw.t[1];
        let b1 = vw.t[0] - u0 * vw.t[2];
        let b2 = u0 * vw.t[1] - u1 * vw.t[0];
        s.aa += a0 * a0 + a1 * a1 + a2 * a2;
        s.ab += a0 * b0 + a1 * b1 + a2 * b2;
        s.nn += (u0 * u0 + u1 * u1 + 1.0) * (mx * mx + my * my + mz * mz);
        s.mz[k] = mz;
        s.tz[k] = vw.t[2];
        s.used[k] = true;
    }
    s
}

fn check_views(
    k_ref: &Intrinsics,
    views: &[SourceView],
) -> Result<[ViewF64; MAX_SOURCE_VIEWS], Error> {
    if views.is_empty() || views.len() > MAX_SOURCE_VIEWS {
        return Err(Error::ViewCount {
            got: views.len(),
            min: 1,
            max: MAX_SOURCE_VIEWS,
        });
    }
    k_ref.validate(0)?;
    let mut out = [ViewF64::new(&views[0]); MAX_SOURCE_VIEWS];
    for (i, v) in views.iter().enumerate() {
        v.k.validate(i + 1)?;
        if v.rel
            .r
            .iter()
            .flatten()
            .chain(v.rel.t.iter())
            .any(|x| !x.is_finite())
        {
            return Err(Error::BadPose {
                view: i + 1,
                what: "non-finite relative pose",
            });
        }
        out[i] = ViewF64::new(v);
    }
    Ok(out)
}

/// Triangulates reference pixel `(x, y)` from its matches (source pixel
/// coordinates, one per view, same order as `views`).
pub fn triangulate_point(
    x: f32,
    y: f32,
    k_ref: &Intrinsics,
    views: &[SourceView],
    matches: &[[f32; 2]],
    cfg: &TriangulationConfig,
) -> Result<PointEstimate, Error> {
    let vf = check_views(k_ref, views)?;
    check_len("matches", matches, views.len())?;
    cfg.validate()?;
    if !(x.is_finite() && y.is_finite()) {
        return Ok(PointEstimate {
            depth: 0.0,
            flag: flags::NON_FINITE,
            parallax: 0.0,
        });
    }
    let vx = (x as f64 - k_ref.cx as f64) / k_ref.fx as f64;
    let vy = (y as f64 - k_ref.cy as f64) / k_ref.fy as f64;
    let s = sums_scalar(vx, vy, &vf[..views.len()], matches);
    Ok(classify(&s, views.len(), cfg))
}

/// Triangulates every pixel of a `w` x `h` reference map.
///
/// `matches[k]` holds, for each reference pixel in row-major order, the matching
/// pixel `(x, y)` in source view `k` (interleaved, `2 * w * h` values; e.g. the
/// pixel plus its optical flow), at the resolution of `views[k].k`. Writes depths
/// (metres) to `out_depth` and [`flags`] to `out_flags`; flagged pixels are filled
/// as the module docs describe.
pub fn triangulate_map(
    kernel: Kernel,
    w: usize,
    h: usize,
    k_ref: &Intrinsics,
    views: &[SourceView],
    matches: &[&[f32]],
    cfg: &TriangulationConfig,
    out_depth: &mut [f32],
    out_flags: &mut [u8],
) -> Result<TriangulationStats, Error> {
    let vf = check_views(k_ref, views)?;
    let vf = &vf[..views.len()];
    cfg.validate()?;
    let (n, n2) = super::map_len(w, h)?;
    check_len("matches", matches, views.len())?;
    for m in matches {
        check_len("matches[k]", m, n2)?;
    }
    check_len("out_depth", out_depth, n)?;
    check_len("out_flags", out_flags, n)?;

    let (fx, fy, cx, cy) = (
        k_ref.fx as f64,
        k_ref.fy as f64,
        k_ref.cx as f64,
        k_ref.cy as f64,
    );
    let mut stats = TriangulationStats::default();
    let mut log_sum = 0.0f64;
    let mut put = |i: usize, e: PointEstimate, stats: &mut TriangulationStats| {
        out_depth[i] = e.depth;
        out_flags[i] = e.flag;
        match e.flag {
            flags::VALID => {
                stats.valid += 1;
                log_sum += libm::log(e.depth as f64);
            }
            flags::NO_PARALLAX => stats.no_parallax += 1,
            flags::NOT_POSITIVE => stats.not_positive += 1,
            flags::BEHIND_SOURCE => stats.behind_source += 1,
            flags::OUT_OF_RANGE => stats.out_of_range += 1,
            _ => stats.non_finite += 1,
        }
    };
    let mut mbuf = [[0.0f32; 2]; MAX_SOURCE_VIEWS];
    for y in 0..h {
        let vy = (y as f64 - cy) / fy;
        let mut x = 0;
        if kernel != Kernel::Scalar {
            while x + 4 <= w {
                let i0 = y * w + x;
                let sums = sums_simd4(x, vy, fx, cx, vf, matches, i0);
                for (l, s) in sums.iter().enumerate() {
                    put(i0 + l, classify(s, vf.len(), cfg), &mut stats);
                }
                x += 4;
            }
        }
        while x < w {
            let i = y * w + x;
            for (mb, m) in mbuf.iter_mut().zip(matches.iter()) {
                *mb = [m[2 * i], m[2 * i + 1]];
            }
            let vx = (x as f64 - cx) / fx;
            let s = sums_scalar(vx, vy, vf, &mbuf[..vf.len()]);
            put(i, classify(&s, vf.len(), cfg), &mut stats);
            x += 1;
        }
    }
    stats.fill_depth = if stats.valid > 0 {
        libm::exp(log_sum / stats.valid as f64) as f32
    } else {
        cfg.fallback_depth
    };
    fill(w, h, out_depth, out_flags, stats.fill_depth);
    Ok(stats)
}

/// Fills flagged pixels (module docs): 3x3 mean of unflagged neighbours, else `global`.
fn fill(w: usize, h: usize, depth: &mut [f32], fl: &mut [u8], global: f32) {
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if fl[i] == flags::VALID {
                continue;
            }
            let (mut sum, mut cnt) = (0.0f32, 0u32);
            for yy in y.saturating_sub(1)..(y + 2).min(h) {
                for xx in x.saturating_sub(1)..(x + 2).min(w) {
                    let j = yy * w + xx;
                    // Only original triangulations count, never earlier fills.
                    if fl[j] == flags::VALID {
                        sum += depth[j];
                        cnt += 1;
                    }
                }
            }
            depth[i] = if cnt > 0 { sum / cnt as f32 } else { global };
            fl[i] |= flags::FILLED;
        }
    }
}

/// SIMD kernel: the sums of the 4 pixels `x..x + 4` of a row, 4 lanes of f64.
/// Bit-identical to [`sums_scalar`]: same operations, same order, no FMA; a view
/// whose match is not finite contributes an exact zero.
fn sums_simd4(
    x: usize,
    vy: f64,
    fx: f64,
    cx: f64,
    views: &[ViewF64],
    matches: &[&[f32]],
    i0: usize,
) -> [Sums; 4] {
    let s = f64x4::splat;
    let xs = f64x4::new([x as f64, (x + 1) as f64, (x + 2) as f64, (x + 3) as f64]);
    let vx = (xs - s(cx)) / s(fx);
    let vy = s(vy);
    let mut aa = s(0.0);
    let mut ab = s(0.0);
    let mut nn = s(0.0);
    let mut out = [Sums::default(); 4];
    for (k, (vw, m)) in views.iter().zip(matches.iter()).enumerate() {
        let mut mxs = [0.0f64; 4];
        let mut mys = [0.0f64; 4];
        let mut use_ = [0.0f64; 4];
        for l in 0..4 {
            let (a, b) = (m[2 * (i0 + l)], m[2 * (i0 + l) + 1]);
            if a.is_finite() && b.is_finite() {
                mxs[l] = a as f64;
                mys[l] = b as f64;
                use_[l] = 1.0;
                out[l].used[k] = true;
            } else {
                // Any finite stand-in; its contribution is multiplied by zero.
                mxs[l] = vw.cx;
                mys[l] = vw.cy;
            }
        }
        let r = &vw.r;
        let mx = s(r[0][0]) * vx + s(r[0][1]) * vy + s(r[0][2]);
        let my = s(r[1][0]) * vx + s(r[1][1]) * vy + s(r[1][2]);
        let mz = s(r[2][0]) * vx + s(r[2][1]) * vy + s(r[2][2]);
        let u0 = (f64x4::new(mxs) - s(vw.cx)) / s(vw.fx);
        let u1 = (f64x4::new(mys) - s(vw.cy)) / s(vw.fy);
        let a0 = u1 * mz - my;
        let a1 = mx - u0 * mz;
        let a2 = u0 * my - u1 * mx;
        let (t0, t1, t2) = (s(vw.t[0]), s(vw.t[1]), s(vw.t[2]));
        let b0 = u1 * t2 - t1;
        let b1 = t0 - u0 * t2;
        let b2 = u0 * t1 - u1 * t0;
        let w = f64x4::new(use_);
        aa += (a0 * a0 + a1 * a1 + a2 * a2) * w;
        ab += (a0 * b0 + a1 * b1 + a2 * b2) * w;
        nn += ((u0 * u0 + u1 * u1 + s(1.0)) * (mx * mx + my * my + mz * mz)) * w;
        let mza = mz.to_array();
        for l in 0..4 {
            out[l].mz[k] = mza[l];
            out[l].tz[k] = vw.t[2];
        }
    }
    let (aa, ab, nn) = (aa.to_array(), ab.to_array(), nn.to_array());
    for l in 0..4 {
        out[l].aa = aa[l];
        out[l].ab = ab[l];
        out[l].nn = nn[l];
    }
    out
}
