//! Keyframes for streaming depth on a moving camera (`corrdepth video`).
//!
//! As keyframe-based multi-view stereo systems do, a frame becomes a keyframe when
//! the camera has moved far enough from the last keyframe: its centre by at least
//! a baseline, or its orientation by at least an angle. Each frame's depth is
//! estimated against the most recent keyframes that are far enough from it to
//! triangulate (at least a minimum baseline); when too few are, the farthest
//! cached ones stand in, so every frame after the first few gets a depth.
//!
//! Poses are camera-to-world 4x4 matrices (row-major, metres), as in the manifest.

/// Pose (camera-to-world, row-major).
pub type Pose = [[f64; 4]; 4];

/// Distance between two camera centres, metres.
pub fn baseline(a: &Pose, b: &Pose) -> f64 {
    (0..3)
        .map(|i| (a[i][3] - b[i][3]).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Angle between two camera orientations, degrees (from the trace of `Ra^T Rb`).
pub fn rotation_degrees(a: &Pose, b: &Pose) -> f64 {
    let trace: f64 = (0..3)
        .map(|j| (0..3).map(|i| a[i][j] * b[i][j]).sum::<f64>())
        .sum();
    ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

/// When a frame becomes a keyframe, and which keyframes serve as sources.
#[derive(Clone, Copy, Debug)]
pub struct KeyframePolicy {
    /// A frame whose centre is at least this far from the last keyframe's is a
    /// new keyframe, metres.
    pub baseline: f64,
    /// ... or whose orientation differs from it by at least this, degrees.
    pub rotation: f64,
    /// A usable source is at least this far from the frame, metres (parallax)...
    pub min_source_baseline: f64,
    /// ... at most this far, metres (overlap: a camera that jumped elsewhere
    /// sees another scene) ...
    pub max_source_baseline: f64,
    /// ... and turned at most this far from it, degrees (overlap).
    pub max_source_rotation: f64,
}

impl Default for KeyframePolicy {
    /// Keyframes every 10 cm or 15 degrees; usable sources 5 cm to 1 m away and
    /// within 30 degrees (the range of the evaluation's tuples and a little more).
    fn default() -> Self {
        KeyframePolicy {
            baseline: 0.1,
            rotation: 15.0,
            min_source_baseline: 0.05,
            max_source_baseline: 1.0,
            max_source_rotation: 30.0,
        }
    }
}

impl KeyframePolicy {
    /// Whether a frame at `pose` becomes a keyframe after `last` (the newest
    /// keyframe; `None`: there is none yet, so it does).
    pub fn is_keyframe(&self, pose: &Pose, last: Option<&Pose>) -> bool {
        match last {
            None => true,
            Some(last) => {
                baseline(pose, last) >= self.baseline
                    || rotation_degrees(pose, last) >= self.rotation
            }
        }
    }

    /// Whether a keyframe at `source` can serve a frame at `pose`: baseline in
    /// `min_source_baseline..=max_source_baseline` and rotation at most
    /// `max_source_rotation`.
    pub fn usable(&self, pose: &Pose, source: &Pose) -> bool {
        let b = baseline(pose, source);
        b >= self.min_source_baseline
            && b <= self.max_source_baseline
            && rotation_degrees(pose, source) <= self.max_source_rotation
    }

    /// The `views` sources for a frame at `pose` among the cached keyframes
    /// (`(id, pose)`, oldest first): the most recent usable ones
    /// ([`KeyframePolicy::usable`]), topped up with the rest nearest to the
    /// usable baselines (in ratio to their geometric middle; a zero baseline
    /// last); `None` when fewer than `views` are cached. The caller warns for a
    /// chosen source that is not usable.
    pub fn sources(&self, pose: &Pose, cached: &[(u32, Pose)], views: usize) -> Option<Vec<u32>> {
        if cached.len() < views {
            return None;
        }
        let mut chosen: Vec<u32> = cached
            .iter()
            .rev()
            .filter(|(_, p)| self.usable(pose, p))
            .map(|(id, _)| *id)
            .take(views)
            .collect();
        let middle =
            (self.min_source_baseline.max(1e-3) * self.max_source_baseline.max(1e-3)).sqrt();
        let miss = |p: &Pose| (baseline(pose, p) / middle).ln().abs();
        let mut rest: Vec<&(u32, Pose)> = cached
            .iter()
            .filter(|(id, _)| !chosen.contains(id))
            .collect();
        rest.sort_by(|a, b| miss(&a.1).total_cmp(&miss(&b.1)));
        chosen.extend(rest.iter().map(|(id, _)| *id).take(views - chosen.len()));
        Some(chosen)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f64, yaw_degrees: f64) -> Pose {
        let (s, c) = yaw_degrees.to_radians().sin_cos();
        [
            [c, 0.0, s, x],
            [0.0, 1.0, 0.0, 0.0],
            [-s, 0.0, c, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    #[test]
    fn baseline_and_rotation_are_the_distances_they_name() {
        assert!((baseline(&at(0.0, 0.0), &at(0.3, 0.0)) - 0.3).abs() < 1e-12);
        assert!((rotation_degrees(&at(0.0, 10.0), &at(0.0, 35.0)) - 25.0).abs() < 1e-9);
        assert_eq!(rotation_degrees(&at(0.0, 5.0), &at(1.0, 5.0)), 0.0);
    }

    #[test]
    fn keyframes_follow_the_thresholds_and_sources_prefer_recent_far_ones() {
        let policy = KeyframePolicy::default();
        assert!(policy.is_keyframe(&at(0.0, 0.0), None));
        assert!(!policy.is_keyframe(&at(0.05, 0.0), Some(&at(0.0, 0.0))));
        assert!(policy.is_keyframe(&at(0.1, 0.0), Some(&at(0.0, 0.0))));
        assert!(policy.is_keyframe(&at(0.0, 20.0), Some(&at(0.0, 0.0))));
        let cached = [(1, at(0.0, 0.0)), (2, at(0.1, 0.0)), (3, at(0.2, 0.0))];
        // At 0.22 m: keyframe 3 is 2 cm away (too close); 2 and 1 are far enough.
        assert_eq!(policy.sources(&at(0.22, 0.0), &cached, 2), Some(vec![2, 1]));
        // At 0.3 m all are far enough: the two most recent.
        assert_eq!(policy.sources(&at(0.3, 0.0), &cached, 2), Some(vec![3, 2]));
        // At 0.1 m only 1 and 3 qualify (2 is where the frame is).
        assert_eq!(policy.sources(&at(0.1, 0.0), &cached, 2), Some(vec![3, 1]));
        // Too close to all but one: the rest nearest to the usable range tops up.
        assert_eq!(
            policy.sources(&at(0.01, 0.0), &cached[..2], 2),
            Some(vec![2, 1])
        );
        assert_eq!(policy.sources(&at(0.0, 0.0), &cached[..1], 2), None);
    }

    /// A camera that jumped 100 m: the keyframes left behind are not usable,
    /// and among unusable ones the nearest to the usable range come first; a
    /// keyframe turned 90 degrees is not usable either.
    #[test]
    fn far_or_turned_keyframes_are_not_usable() {
        let policy = KeyframePolicy::default();
        let cached = [(1, at(0.0, 0.0)), (2, at(100.0, 0.0)), (3, at(100.3, 0.0))];
        assert!(!policy.usable(&at(0.0, 0.0), &at(100.0, 0.0)));
        assert!(!policy.usable(&at(0.0, 0.0), &at(0.3, 90.0)));
        assert!(policy.usable(&at(0.0, 0.0), &at(0.3, 10.0)));
        // At 100.5 m: 3 (0.2 m) is usable, then 2 (0.5 m) is; 1 (100.5 m) is not.
        assert_eq!(
            policy.sources(&at(100.5, 0.0), &cached, 2),
            Some(vec![3, 2])
        );
        // At 0.2 m: only 1 is usable; of 2 and 3 (about 100 m), the nearer tops up.
        let chosen = policy.sources(&at(0.2, 0.0), &cached, 2).unwrap();
        assert_eq!(chosen, vec![1, 2]);
        assert!(!policy.usable(&at(0.2, 0.0), &cached[1].1));
    }
}
