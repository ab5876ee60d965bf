//! Parallax: how far a reference pixel's match moves in a source view because the
//! camera *translated* (rotation alone moves every pixel's match the same way
//! whatever its depth, so it carries no depth information).
//!
//! For reference pixel `p` with ground-truth depth `d` and source view `s`,
//! `parallax_s(p) = |m_s(p, d) - m_s(p, inf)|` in full-resolution source pixels,
//! where `m_s(p, d)` is the projection of the point at depth `d` on `p`'s ray
//! ([`crate::training::supervision::matches_from_depth`]) and `m_s(p, inf)` the projection of
//! the ray's vanishing point. A pixel's parallax is the largest over its sources
//! (the best-conditioned view). A depth error of relative size `e` moves the match
//! by about `e * parallax` pixels, so a pixel with one pixel of parallax needs
//! sub-0.1-pixel matching for 10 % depth error — at the network's 1/8 resolution,
//! 1/80 of a feature pixel.
//!
//! [`Binned`] pools per-pixel errors by parallax bin ([`EDGES`]), to show where the
//! error of a method comes from.

use crate::training::supervision::matches_from_depth;
use corrdepth_core::geometry::Cameras;
use serde::Serialize;

/// Lower edges of the parallax bins, full-resolution pixels; the last bin is open.
pub const EDGES: [f64; 6] = [0.0, 1.0, 2.0, 4.0, 8.0, 16.0];

/// The depth standing in for infinity, metres (matches then move by < 1e-6 px).
const FAR: f32 = 1e9;

/// Parallax of every pixel of the reference depth map `depth` (`w x h`, metres;
/// pixels without depth get NaN), the largest over the source views of `cams`.
pub fn parallax_map(depth: &[f32], w: usize, h: usize, cams: &Cameras) -> Vec<f32> {
    let mut out = vec![f32::NAN; w * h];
    let far = vec![FAR; w * h];
    for s in cams.sources.iter() {
        let near = matches_from_depth(depth, w, h, &cams.k_ref, &s.k, &s.rel);
        let inf = matches_from_depth(&far, w, h, &cams.k_ref, &s.k, &s.rel);
        for (i, o) in out.iter_mut().enumerate() {
            let (dx, dy) = (near[2 * i] - inf[2 * i], near[2 * i + 1] - inf[2 * i + 1]);
            let p = (dx * dx + dy * dy).sqrt();
            if p.is_finite() && (o.is_nan() || p > *o) {
                *o = p;
            }
        }
    }
    out
}

/// Index of the bin of parallax `p` (pixels), `None` for NaN.
pub fn bin_of(p: f32) -> Option<usize> {
    if !p.is_finite() {
        return None;
    }
    Some(EDGES.iter().rposition(|&e| p as f64 >= e).unwrap_or(0))
}

/// Per-pixel errors pooled over images by parallax bin.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Binned {
    /// Valid ground-truth pixels per bin.
    pub pixels: [usize; EDGES.len()],
    /// Sum of |d - g| / g over the pixels with a usable prediction, per bin.
    pub abs_rel_sum: [f64; EDGES.len()],
    /// Pixels with a usable prediction, per bin.
    pub used: [usize; EDGES.len()],
    /// Pixels with max(d / g, g / d) < 1.25, per bin (misses count against it, as in
    /// [`crate::metrics`]).
    pub delta1: [usize; EDGES.len()],
}

impl Binned {
    /// Adds one image: prediction `pred`, ground truth `gt`, parallax `par` (same
    /// lengths; the same validity rules as [`crate::metrics::compute`]).
    pub fn add(&mut self, pred: &[f32], gt: &[f32], par: &[f32]) {
        for ((&d, &g), &p) in pred.iter().zip(gt).zip(par) {
            let Some(b) = bin_of(p) else { continue };
            if !(g.is_finite() && g > 0.0) {
                continue;
            }
            self.pixels[b] += 1;
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let (d, g) = (d as f64, g as f64);
            self.used[b] += 1;
            self.abs_rel_sum[b] += (d - g).abs() / g;
            if (d / g).max(g / d) < 1.25 {
                self.delta1[b] += 1;
            }
        }
    }

    /// Pixel-pooled AbsRel of bin `b` (NaN when empty).
    pub fn abs_rel(&self, b: usize) -> f64 {
        self.abs_rel_sum[b] / self.used[b] as f64
    }

    /// Fraction of bin `b`'s pixels within 1.25 (NaN when empty).
    pub fn delta1(&self, b: usize) -> f64 {
        self.delta1[b] as f64 / self.pixels[b] as f64
    }

    /// Pixel-pooled AbsRel and δ<1.25 over all bins: what the method would score if
    /// every image had the same number of pixels (the paper's per-image mean,
    /// [`crate::metrics::Metrics::mean`], weighs images equally instead).
    pub fn pooled(&self) -> (f64, f64) {
        let used: usize = self.used.iter().sum();
        let pixels: usize = self.pixels.iter().sum();
        (
            self.abs_rel_sum.iter().sum::<f64>() / used as f64,
            self.delta1.iter().sum::<usize>() as f64 / pixels as f64,
        )
    }
}

/// A bin's label, e.g. `2-4 px` or `>= 16 px`.
pub fn label(b: usize) -> String {
    match EDGES.get(b + 1) {
        Some(hi) => format!("{}-{} px", EDGES[b], hi),
        None => format!(">= {} px", EDGES[b]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use corrdepth_core::geometry::{Intrinsics, Pose};

    fn cams(t: [f32; 3]) -> Cameras {
        let k = Intrinsics::new(100.0, 100.0, 15.5, 11.5).unwrap();
        let id = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let mut m = id;
        for i in 0..3 {
            m[i][3] = t[i];
        }
        let r = Pose::from_matrix(&id, 0).unwrap();
        let s = Pose::from_matrix(&m, 1).unwrap();
        Cameras::new(k, &r, &[(k, s)]).unwrap()
    }

    #[test]
    fn sideways_parallax_is_focal_times_baseline_over_depth() {
        // 10 cm to the right, depth 2 m, f = 100 px: 5 px everywhere.
        let c = cams([0.1, 0.0, 0.0]);
        let p = parallax_map(&[2.0; 32 * 24], 32, 24, &c);
        assert!(p.iter().all(|&v| (v - 5.0).abs() < 1e-3), "{:?}", &p[..4]);
        // No ground truth, no parallax.
        let p = parallax_map(&[0.0; 4], 2, 2, &c);
        assert!(p.iter().all(|v| v.is_nan()));
    }

    #[test]
    fn forward_motion_has_no_parallax_at_the_epipole() {
        let c = cams([0.0, 0.0, 0.2]);
        let p = parallax_map(&[2.0; 32 * 24], 32, 24, &c);
        // The principal point (15.5, 11.5) is the focus of expansion: the four pixels
        // around it move least, the corners most.
        let centre = p[11 * 32 + 15];
        assert!(centre < 0.1, "centre {centre}");
        assert!(p[0] > 10.0 * centre);
    }

    #[test]
    fn bins_and_pooling() {
        assert_eq!(bin_of(0.5), Some(0));
        assert_eq!(bin_of(1.0), Some(1));
        assert_eq!(bin_of(7.9), Some(3));
        assert_eq!(bin_of(100.0), Some(EDGES.len() - 1));
        assert_eq!(bin_of(f32::NAN), None);
        assert_eq!(label(2), "2-4 px");
        assert_eq!(label(EDGES.len() - 1), ">= 16 px");
        let mut b = Binned::default();
        // Bin 0: exact; bin 3: 50 % too deep (a δ miss) and a missing prediction.
        b.add(&[1.0, 3.0, f32::NAN], &[1.0, 2.0, 2.0], &[0.5, 5.0, 5.0]);
        assert_eq!(b.pixels[0], 1);
        assert_eq!(b.pixels[3], 2);
        assert_eq!(b.abs_rel(0), 0.0);
        assert!((b.abs_rel(3) - 0.5).abs() < 1e-12);
        assert_eq!(b.delta1(3), 0.0);
        let (a, d) = b.pooled();
        assert!((a - 0.25).abs() < 1e-12 && (d - 1.0 / 3.0).abs() < 1e-12);
    }
}
