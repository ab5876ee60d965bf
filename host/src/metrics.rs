//! Depth metrics as in the paper (Eigen et al.): over the pixels with valid ground
//! truth (finite and > 0) and a finite, positive prediction,
//!
//! - AbsRel = mean |d - g| / g
//! - Abs    = mean |d - g|            (metres)
//! - SqRel  = mean (d - g)^2 / g      (metres)
//! - RMSE   = sqrt(mean (d - g)^2)    (metres)
//! - δ < 1.25^k = fraction with max(d / g, g / d) < 1.25^k, k = 1, 2, 3
//!
//! computed per image, then averaged over images ([`Metrics::mean`]). A predicted
//! value that is not finite or not positive at a valid ground-truth pixel counts
//! as a miss: it is left out of the error means but counts against the δ
//! thresholds (so a method cannot gain by refusing pixels); [`Metrics::coverage`]
//! reports the fraction of valid pixels predicted.

use serde::Serialize;

/// The metrics of one image, or a mean over images.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Metrics {
    /// Mean absolute relative error.
    pub abs_rel: f64,
    /// Mean absolute error, metres.
    pub abs: f64,
    /// Mean squared relative error, metres.
    pub sq_rel: f64,
    /// Root mean squared error, metres.
    pub rmse: f64,
    /// Fraction with ratio below 1.25.
    pub delta1: f64,
    /// Fraction with ratio below 1.25^2.
    pub delta2: f64,
    /// Fraction with ratio below 1.25^3.
    pub delta3: f64,
    /// Valid ground-truth pixels.
    pub valid: usize,
    /// Fraction of the valid pixels with a usable prediction.
    pub coverage: f64,
}

/// Metrics of `pred` against `gt` (same length, metres). `None` when the image
/// has no valid ground truth or the lengths differ.
pub fn compute(pred: &[f32], gt: &[f32]) -> Option<Metrics> {
    if pred.len() != gt.len() {
        return None;
    }
    let (mut n, mut used) = (0usize, 0usize);
    let (mut abs_rel, mut abs, mut sq_rel, mut sq) = (0.0, 0.0, 0.0, 0.0);
    let mut deltas = [0usize; 3];
    for (&d, &g) in pred.iter().zip(gt) {
        if !(g.is_finite() && g > 0.0) {
            continue;
        }
        n += 1;
        if !(d.is_finite() && d > 0.0) {
            continue;
        }
        used += 1;
        let (d, g) = (d as f64, g as f64);
        let e = d - g;
        abs_rel += e.abs() / g;
        abs += e.abs();
        sq_rel += e * e / g;
        sq += e * e;
        let ratio = (d / g).max(g / d);
        for (k, c) in deltas.iter_mut().enumerate() {
            if ratio < 1.25f64.powi(k as i32 + 1) {
                *c += 1;
            }
        }
    }
    if n == 0 {
        return None;
    }
    // Without a single usable prediction the error means are undefined (NaN), not 0.
    let u = if used == 0 { f64::NAN } else { used as f64 };
    Some(Metrics {
        abs_rel: abs_rel / u,
        abs: abs / u,
        sq_rel: sq_rel / u,
        rmse: (sq / u).sqrt(),
        delta1: deltas[0] as f64 / n as f64,
        delta2: deltas[1] as f64 / n as f64,
        delta3: deltas[2] as f64 / n as f64,
        valid: n,
        coverage: used as f64 / n as f64,
    })
}

impl Metrics {
    /// The per-image average (each image weighs the same; an image whose error means
    /// are undefined, having no usable prediction, counts in the δ and coverage
    /// averages only); `valid` is summed.
    pub fn mean(all: &[Metrics]) -> Option<Metrics> {
        if all.is_empty() {
            return None;
        }
        let avg = |f: fn(&Metrics) -> f64| {
            let v: Vec<f64> = all.iter().map(f).filter(|x| x.is_finite()).collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        Some(Metrics {
            abs_rel: avg(|m| m.abs_rel),
            abs: avg(|m| m.abs),
            sq_rel: avg(|m| m.sq_rel),
            rmse: avg(|m| m.rmse),
            delta1: avg(|m| m.delta1),
            delta2: avg(|m| m.delta2),
            delta3: avg(|m| m.delta3),
            valid: all.iter().map(|m| m.valid).sum(),
            coverage: avg(|m| m.coverage),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn hand_computed_case() {
        // gt 1, 2, 4, (invalid 0), (invalid NaN); pred 1.1, 1.5, 4.0, 9, 9
        let gt = [1.0, 2.0, 4.0, 0.0, f32::NAN];
        let pred = [1.1, 1.5, 4.0, 9.0, 9.0];
        let m = compute(&pred, &gt).unwrap();
        let e0 = 1.1f32 as f64 - 1.0;
        assert!(close(m.abs_rel, (e0 / 1.0 + 0.5 / 2.0 + 0.0) / 3.0));
        assert!(close(m.abs, (e0 + 0.5 + 0.0) / 3.0));
        assert!(close(m.sq_rel, (e0 * e0 / 1.0 + 0.25 / 2.0) / 3.0));
        assert!(close(m.rmse, ((e0 * e0 + 0.25) / 3.0).sqrt()));
        // Ratios 1.1, 1.333, 1.0: δ1 = 2/3, δ2 = δ3 = 1.
        assert!(close(m.delta1, 2.0 / 3.0) && close(m.delta2, 1.0) && close(m.delta3, 1.0));
        assert_eq!(m.valid, 3);
        assert!(close(m.coverage, 1.0));
    }

    #[test]
    fn missing_predictions_count_against_delta_only() {
        let gt = [2.0, 2.0, 2.0, 2.0];
        let pred = [2.0, f32::NAN, 0.0, 4.0];
        let m = compute(&pred, &gt).unwrap();
        assert!(close(m.abs_rel, 0.5)); // (0 + 1) / 2 predicted pixels
        assert!(close(m.delta1, 0.25)); // 1 of 4 valid
        assert!(close(m.delta2, 0.25)); // ratio 2 > 1.5625
        assert!(close(m.delta3, 0.25)); // 2 > 1.953
        assert!(close(m.coverage, 0.5));
        assert!(compute(&[1.0], &[0.0]).is_none());
        // No usable prediction: undefined error means, not a perfect score.
        let none = compute(&[f32::NAN, 0.0], &[1.0, 2.0]).unwrap();
        assert!(none.abs_rel.is_nan() && none.delta1 == 0.0);
        let good = compute(&[1.0], &[1.0]).unwrap();
        let m = Metrics::mean(&[none, good]).unwrap();
        assert!(close(m.abs_rel, 0.0) && close(m.delta1, 0.5));
        assert!(compute(&[1.0, 2.0], &[1.0]).is_none());
    }

    #[test]
    fn mean_is_per_image() {
        let a = compute(&[1.0], &[1.0]).unwrap();
        let b = compute(&[2.0, 2.0, 2.0], &[1.0, 1.0, 1.0]).unwrap();
        let m = Metrics::mean(&[a, b]).unwrap();
        assert!(close(m.abs_rel, 0.5));
        assert_eq!(m.valid, 4);
    }
}
