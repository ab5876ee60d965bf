//! Accuracy / completeness / F-score between a reconstructed point set A and a reference B.
//!
//! Nearest neighbours come from an exact, balanced 3-d tree stored implicitly in one array
//! (node = median of its slice, split on the axis of largest extent), built in O(n log n) and
//! queried in about O(log n), so ~1e6 points take on the order of a second on one core.

use anyhow::{bail, Result};
use std::cmp::Ordering;

/// Comparison of reconstruction A against reference B; distances in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Comparison {
    /// Mean distance from each point of A to its nearest point of B.
    pub accuracy: f64,
    /// Mean distance from each point of B to its nearest point of A.
    pub completeness: f64,
    /// Fraction of A closer than the threshold to B.
    pub precision: f64,
    /// Fraction of B closer than the threshold to A.
    pub recall: f64,
    /// 2PR / (P + R), 0 when both are 0.
    pub f_score: f64,
    pub points_a: usize,
    pub points_b: usize,
}

/// Exact nearest-neighbour index over a fixed point set.
pub struct KdTree {
    points: Vec<[f64; 3]>,
    /// Split axis of the node stored at the same position.
    axes: Vec<u8>,
}

impl KdTree {
    /// Builds the tree; errors for an empty set or non-finite coordinates.
    pub fn new(points: &[[f32; 3]]) -> Result<Self> {
        if points.is_empty() {
            bail!("cannot build a nearest-neighbour index over zero points");
        }
        if let Some(bad) = points.iter().find(|p| p.iter().any(|c| !c.is_finite())) {
            bail!("point {bad:?} has non-finite coordinates");
        }
        let mut tree = Self {
            points: points.iter().map(|p| p.map(f64::from)).collect(),
            axes: vec![0; points.len()],
        };
        build(&mut tree.points, &mut tree.axes);
        Ok(tree)
    }

    /// Euclidean distance from `query` to the nearest stored point.
    pub fn nearest_distance(&self, query: [f64; 3]) -> f64 {
        self.nearest_within(query, f64::INFINITY)
    }

    /// [`KdTree::nearest_distance`], or `cap` when nothing is nearer: the search
    /// starts from `cap` as its best, so it skips every subtree farther than
    /// that (a query far from the whole set costs one root-to-leaf walk).
    pub fn nearest_within(&self, query: [f64; 3], cap: f64) -> f64 {
        let mut best = cap * cap;
        self.search(0, self.points.len(), query, [0.0; 3], &mut best);
        best.sqrt().min(cap)
    }

    /// Searches nodes `low..high`, keeping the best squared distance in `best`.
    /// `offsets` holds, per axis, how far `query` lies outside the cell of this
    /// subtree along that axis (as far as the splits above have bounded it), so
    /// their squared sum is a lower bound of the distance to any point inside:
    /// a subtree is skipped when that bound is no better than `best` (Arya and
    /// Mount's incremental distance; with the split plane alone a query far from
    /// the whole set would visit every node).
    fn search(&self, low: usize, high: usize, query: [f64; 3], offsets: [f64; 3], best: &mut f64) {
        if low >= high {
            return;
        }
        let middle = low + (high - low) / 2;
        let point = self.points[middle];
        let squared: f64 = (0..3).map(|a| (query[a] - point[a]).powi(2)).sum();
        *best = best.min(squared);
        let axis = usize::from(self.axes[middle]);
        let difference = query[axis] - point[axis];
        let (near, far) = if difference < 0.0 {
            ((low, middle), (middle + 1, high))
        } else {
            ((middle + 1, high), (low, middle))
        };
        self.search(near.0, near.1, query, offsets, best);
        let mut far_offsets = offsets;
        far_offsets[axis] = difference;
        let bound: f64 = far_offsets.iter().map(|o| o * o).sum();
        if bound < *best {
            self.search(far.0, far.1, query, far_offsets, best);
        }
    }
}

/// Arranges `points` so that each slice's median splits it on the axis of largest extent.
fn build(points: &mut [[f64; 3]], axes: &mut [u8]) {
    if points.len() <= 1 {
        return;
    }
    let mut extent = [(f64::INFINITY, f64::NEG_INFINITY); 3];
    for point in points.iter() {
        for (axis, range) in extent.iter_mut().enumerate() {
            *range = (range.0.min(point[axis]), range.1.max(point[axis]));
        }
    }
    let spans = extent.map(|(low, high)| high - low);
    let axis = (0..3).fold(0, |best, a| if spans[a] > spans[best] { a } else { best });
    let middle = points.len() / 2;
    points.select_nth_unstable_by(middle, |p, q| {
        p[axis].partial_cmp(&q[axis]).unwrap_or(Ordering::Equal)
    });
    axes[middle] = axis as u8;
    let (left_points, rest) = points.split_at_mut(middle);
    let (left_axes, rest_axes) = axes.split_at_mut(middle);
    build(left_points, left_axes);
    build(&mut rest[1..], &mut rest_axes[1..]);
}

/// Mean nearest distance from `from` to `to` (each capped at `cap`) and the
/// fraction closer than `threshold`; `progress` is called every 65,536 points.
fn one_way(
    from: &[[f32; 3]],
    to: &KdTree,
    threshold: f64,
    cap: f64,
    progress: &mut dyn FnMut(usize),
) -> (f64, f64) {
    let (mut total, mut within) = (0.0, 0usize);
    for (i, point) in from.iter().enumerate() {
        let distance = to.nearest_within(point.map(f64::from), cap);
        total += distance;
        within += usize::from(distance < threshold);
        if i % 65_536 == 65_535 {
            progress(65_536);
        }
    }
    progress(from.len() % 65_536);
    (total / from.len() as f64, within as f64 / from.len() as f64)
}

/// The default distance cap: five thresholds. Past it a point is unmatched
/// whatever its distance, and counts as the cap in the mean distances.
pub const CAP_THRESHOLDS: f64 = 5.0;

/// Compares reconstruction `a_points` with reference `b_points` at `threshold_m`
/// metres, nearest distances capped at `cap_m` (at least the threshold; see
/// [`CAP_THRESHOLDS`]), calling `progress` with the points done as it goes.
/// Errors for empty or non-finite inputs and a non-positive or non-finite
/// threshold or cap.
pub fn compare(
    a_points: &[[f32; 3]],
    b_points: &[[f32; 3]],
    threshold_m: f64,
    cap_m: f64,
    mut progress: impl FnMut(usize),
) -> Result<Comparison> {
    if !(threshold_m.is_finite() && threshold_m > 0.0) {
        bail!("comparison threshold must be positive and finite, got {threshold_m}");
    }
    if !(cap_m.is_finite() && cap_m >= threshold_m) {
        bail!("the distance cap must be finite and at least the threshold ({threshold_m} m), got {cap_m}");
    }
    if a_points.is_empty() || b_points.is_empty() {
        bail!(
            "cannot compare empty point sets ({} vs {} points)",
            a_points.len(),
            b_points.len()
        );
    }
    let (accuracy, precision) = one_way(
        a_points,
        &KdTree::new(b_points)?,
        threshold_m,
        cap_m,
        &mut progress,
    );
    let (completeness, recall) = one_way(
        b_points,
        &KdTree::new(a_points)?,
        threshold_m,
        cap_m,
        &mut progress,
    );
    let f_score = if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    };
    Ok(Comparison {
        accuracy,
        completeness,
        precision,
        recall,
        f_score,
        points_a: a_points.len(),
        points_b: b_points.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic xorshift points in the cube [0, 1)^3.
    fn random_points(count: usize, mut state: u64) -> Vec<[f32; 3]> {
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        (0..count).map(|_| [next(), next(), next()]).collect()
    }

    fn grid(z: f32) -> Vec<[f32; 3]> {
        (0..400)
            .map(|i| [(i % 20) as f32 * 0.05, (i / 20) as f32 * 0.05, z])
            .collect()
    }

    #[test]
    fn identical_sets_score_perfectly() {
        let points = random_points(1000, 7);
        let result = compare(&points, &points, 0.01, 0.05, |_| ()).unwrap();
        assert_eq!(
            (result.accuracy, result.completeness, result.f_score),
            (0.0, 0.0, 1.0)
        );
        assert_eq!((result.points_a, result.points_b), (1000, 1000));
    }

    #[test]
    fn shift_of_twice_the_threshold_scores_zero() {
        // A planar grid moved 2 cm along its normal: every nearest distance is exactly 0.02 m
        // (up to f32 rounding of z), twice the 1 cm threshold.
        let result = compare(&grid(0.02), &grid(0.0), 0.01, 0.05, |_| ()).unwrap();
        assert_eq!(
            (result.precision, result.recall, result.f_score),
            (0.0, 0.0, 0.0)
        );
        assert!((result.accuracy - 0.02).abs() < 1e-6 && (result.completeness - 0.02).abs() < 1e-6);
    }

    #[test]
    fn matches_brute_force_nearest_neighbours() {
        let (a, b) = (random_points(300, 11), random_points(200, 12345));
        let brute = |from: &[[f32; 3]], to: &[[f32; 3]]| -> Vec<f64> {
            let distance = |p: &[f32; 3], q: &[f32; 3]| {
                (0..3)
                    .map(|i| f64::from(p[i] - q[i]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            };
            from.iter()
                .map(|p| {
                    to.iter()
                        .map(|q| distance(p, q))
                        .fold(f64::INFINITY, f64::min)
                })
                .collect()
        };
        let (a_to_b, b_to_a) = (brute(&a, &b), brute(&b, &a));
        let threshold = 0.08;
        let fraction =
            |d: &[f64]| d.iter().filter(|&&x| x < threshold).count() as f64 / d.len() as f64;
        // A cap past every distance in the unit cube (sqrt 3) changes nothing.
        let mut done = 0;
        let result = compare(&a, &b, threshold, 10.0, |n| done += n).unwrap();
        assert_eq!(done, 500);
        // Both sides sum the same f64 distances in the same order, so 1e-6 is generous.
        assert!((result.accuracy - a_to_b.iter().sum::<f64>() / 300.0).abs() < 1e-6);
        assert!((result.completeness - b_to_a.iter().sum::<f64>() / 200.0).abs() < 1e-6);
        assert_eq!(
            (result.precision, result.recall),
            (fraction(&a_to_b), fraction(&b_to_a))
        );
        assert!(
            result.precision > 0.0 && result.precision < 1.0,
            "threshold should split the set"
        );
    }

    #[test]
    fn bad_inputs_are_errors() {
        let points = random_points(10, 3);
        let none = |_| ();
        assert!(compare(&[], &points, 0.01, 0.05, none).is_err());
        assert!(compare(&points, &[], 0.01, 0.05, none).is_err());
        assert!(compare(&points, &points, 0.0, 0.05, none).is_err());
        assert!(compare(&points, &points, 0.01, 0.005, none).is_err());
        assert!(compare(&points, &points, 0.01, f64::INFINITY, none).is_err());
        assert!(compare(&[[f32::NAN, 0.0, 0.0]], &points, 0.01, 0.05, none).is_err());
    }

    /// Distances past the cap count as the cap: against brute force with
    /// `min(d, cap)`, and a cloud 1 km away scores exactly the cap both ways.
    #[test]
    fn distances_are_capped() {
        let (a, b) = (random_points(300, 21), random_points(200, 22));
        let cap = 0.1;
        let result = compare(&a, &b, 0.05, cap, |_| ()).unwrap();
        let capped: f64 = a
            .iter()
            .map(|p| {
                b.iter()
                    .map(|q| {
                        (0..3)
                            .map(|i| f64::from(p[i] - q[i]).powi(2))
                            .sum::<f64>()
                            .sqrt()
                    })
                    .fold(f64::INFINITY, f64::min)
                    .min(cap)
            })
            .sum::<f64>()
            / 300.0;
        assert!((result.accuracy - capped).abs() < 1e-9);
        let far: Vec<[f32; 3]> = b.iter().map(|p| [p[0] + 1000.0, p[1], p[2]]).collect();
        let result = compare(&a, &far, 0.05, cap, |_| ()).unwrap();
        // (a mean of 300 and of 200 equal terms: f64 rounding only)
        assert!((result.accuracy - cap).abs() < 1e-12 && (result.completeness - cap).abs() < 1e-12);
        assert_eq!((result.precision, result.recall), (0.0, 0.0));
    }
}
