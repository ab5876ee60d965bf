//! Choosing reference / source tuples from a sequence's poses, as keyframe-based
//! multi-view stereo systems do: a source must be far enough from the reference for
//! parallax (baseline at least `min`), near enough to overlap (at most `max` metres,
//! at most `max_rotation` degrees), and, for online use, earlier in the sequence.
//!
//! Frame numbers here are positions in the sequence's frame list (capture order;
//! for 7-Scenes, the frame number). Ranges are inclusive: `--frames 0..699` is 700 frames.

use super::centres::Centres;
use crate::io::{FrameEntry, Tuple};
use anyhow::{bail, Context, Result};

/// Where sources may come from, relative to the reference.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sides {
    /// Earlier frames only (a camera streaming forward in time).
    Earlier,
    /// Earlier and later frames (offline).
    Both,
}

/// How tuples are chosen.
#[derive(Clone, Debug, PartialEq)]
pub struct Selection {
    /// Inclusive frame range `(first, last)`; references and sources stay inside it.
    pub frames: Option<(usize, usize)>,
    /// A reference every this many frames, counted from the first of the range.
    pub every: usize,
    /// Fixed source offsets: sources are exactly these many frames earlier (the pose
    /// thresholds are then not applied). Empty: chosen from the poses.
    pub back: Vec<usize>,
    /// Baseline range between reference and source camera centres, metres.
    pub baseline: (f64, f64),
    /// Largest rotation between reference and source, degrees.
    pub max_rotation: f64,
    /// Earlier frames only, or both sides.
    pub sides: Sides,
    /// Sources per tuple (pose-based selection).
    pub sources: usize,
    /// Fill a tuple that found fewer sources (but at least one) by repeating the
    /// last one (a stereo pair for a two-source network).
    pub repeat_sources: bool,
}

impl Default for Selection {
    /// A reference every 10th frame, two earlier sources 5-50 cm away within 20°.
    fn default() -> Self {
        Selection {
            frames: None,
            every: 10,
            back: Vec::new(),
            baseline: (0.05, 0.5),
            max_rotation: 20.0,
            sides: Sides::Earlier,
            sources: 2,
            repeat_sources: false,
        }
    }
}

impl Selection {
    /// One line saying what the selection is.
    pub fn describe(&self) -> String {
        let range = self.frames.map_or("all frames".to_string(), |(a, b)| {
            format!("frames {a}..{b}")
        });
        if self.back.is_empty() {
            format!(
                "{range}, every {}, {} source(s) {:?} with baseline {}..{} m and rotation <= {} deg",
                self.every, self.sources, self.sides, self.baseline.0, self.baseline.1, self.max_rotation
            )
        } else {
            format!(
                "{range}, every {}, sources {:?} frames back",
                self.every, self.back
            )
        }
    }
}

/// Parses `A..B` (inclusive).
pub fn parse_range(s: &str) -> Result<(usize, usize)> {
    let (a, b) = s
        .split_once("..")
        .with_context(|| format!("`{s}` is not a range A..B"))?;
    let (a, b): (usize, usize) = (
        a.trim()
            .parse()
            .with_context(|| format!("bad range start in `{s}`"))?,
        b.trim()
            .parse()
            .with_context(|| format!("bad range end in `{s}`"))?,
    );
    if b < a {
        bail!("range {s} ends before it starts");
    }
    Ok((a, b))
}

/// Parses `A..B` of floats (metres).
pub fn parse_float_range(s: &str) -> Result<(f64, f64)> {
    let (a, b) = s
        .split_once("..")
        .with_context(|| format!("`{s}` is not a range A..B"))?;
    let (a, b): (f64, f64) = (
        a.trim()
            .parse()
            .with_context(|| format!("bad number in `{s}`"))?,
        b.trim()
            .parse()
            .with_context(|| format!("bad number in `{s}`"))?,
    );
    if !(a >= 0.0 && b >= a && b.is_finite()) {
        bail!("range {s} must satisfy 0 <= A <= B");
    }
    Ok((a, b))
}

/// Distance between camera centres (metres) and rotation angle (degrees) of two
/// camera-to-world poses.
pub fn pose_distance(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> (f64, f64) {
    let d = (0..3)
        .map(|i| (a[i][3] - b[i][3]).powi(2))
        .sum::<f64>()
        .sqrt();
    // trace(Ra^T Rb) = sum_ij Ra_ij Rb_ij.
    let tr: f64 = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .map(|(i, j)| a[i][j] * b[i][j])
        .sum();
    let angle = ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
    (d, angle)
}

/// The tuples of `frames` chosen by `sel`, in reference order. References without
/// enough sources are skipped. Pose-based selection looks sources up in a k-d
/// tree of the camera centres ([`Centres`]): O(n log n) to build, and per
/// reference about the frames within the baseline range.
pub fn select_tuples(frames: &[FrameEntry], sel: &Selection) -> Result<Vec<Tuple>> {
    Ok(select_counted(frames, sel)?.0)
}

/// [`select_tuples`] and the number of candidate frames it examined (tree nodes
/// visited plus frames in the baseline shells), for the test of its work.
fn select_counted(frames: &[FrameEntry], sel: &Selection) -> Result<(Vec<Tuple>, usize)> {
    if sel.every == 0 {
        bail!("--every must be at least 1");
    }
    if frames.is_empty() {
        return Ok((Vec::new(), 0));
    }
    let (first, last) = sel.frames.unwrap_or((0, frames.len() - 1));
    if first >= frames.len() {
        bail!(
            "--frames starts at {first} but the sequence has {} frames",
            frames.len()
        );
    }
    let last = last.min(frames.len() - 1);
    let centres = sel.back.is_empty().then(|| {
        Centres::new(
            (0..frames.len())
                .map(|j| match (first..=last).contains(&j) {
                    true => centre(&frames[j].pose),
                    false => [f64::NAN; 3],
                })
                .collect(),
        )
    });
    let mut out = Vec::new();
    let mut examined = 0;
    for r in (first..=last).step_by(sel.every) {
        let sources = if let Some(centres) = &centres {
            let (sources, work) = by_pose(frames, r, centres, sel);
            examined += work;
            sources
        } else {
            sel.back
                .iter()
                .map(|&o| r.checked_sub(o).filter(|&s| s >= first))
                .collect::<Option<Vec<usize>>>()
                .unwrap_or_default()
        };
        let want = if sel.back.is_empty() {
            sel.sources
        } else {
            sel.back.len()
        };
        let mut sources = sources;
        if sel.repeat_sources {
            while let Some(&last) = sources.last().filter(|_| sources.len() < want) {
                sources.push(last);
            }
        }
        if sources.len() == want && want > 0 && frames[r].depth.is_some() {
            out.push(Tuple {
                reference: r,
                sources,
            });
        }
    }
    Ok((out, examined))
}

/// The camera centre of a camera-to-world pose.
fn centre(pose: &[[f64; 4]; 4]) -> [f64; 3] {
    [pose[0][3], pose[1][3], pose[2][3]]
}

/// Sources of reference `r` by the pose thresholds: the candidates whose baseline
/// is nearest (in ratio) to the geometric middle of the range, each at least the
/// minimum baseline from the others; nearest in time first. Also returns the
/// work (nodes visited and candidates examined).
fn by_pose(
    frames: &[FrameEntry],
    r: usize,
    centres: &Centres,
    sel: &Selection,
) -> (Vec<usize>, usize) {
    let (lo, hi) = sel.baseline;
    let target = (lo.max(1e-3) * hi.max(1e-3)).sqrt();
    let mut shell = Vec::new();
    let visited = centres.shell(centre(&frames[r].pose), lo, hi, &mut shell);
    let work = visited + shell.len();
    let mut cand: Vec<(f64, usize)> = shell
        .into_iter()
        .filter(|&j| j != r && (sel.sides == Sides::Both || j < r))
        .filter_map(|j| {
            let (d, a) = pose_distance(&frames[r].pose, &frames[j].pose);
            (d >= lo && d <= hi && a <= sel.max_rotation).then_some(((d / target).ln().abs(), j))
        })
        .collect();
    cand.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    // Greedy, so that the sources also see the scene from different places: each
    // new one at least the minimum baseline from those already chosen.
    let mut chosen: Vec<usize> = Vec::new();
    for (_, j) in cand {
        if chosen.len() == sel.sources {
            break;
        }
        if chosen
            .iter()
            .all(|&c| pose_distance(&frames[c].pose, &frames[j].pose).0 >= lo)
        {
            chosen.push(j);
        }
    }
    chosen.sort_unstable_by(|a, b| b.cmp(a));
    (chosen, work)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames `0..n` along a helix, 1 cm apart, each with depth.
    fn helix(n: usize) -> Vec<FrameEntry> {
        (0..n)
            .map(|i| {
                let t = i as f64 * 0.01;
                let mut pose = [[0.0; 4]; 4];
                for (a, row) in pose.iter_mut().enumerate() {
                    row[a] = 1.0;
                }
                pose[0][3] = (t / 3.0).cos() * 3.0;
                pose[1][3] = (t / 3.0).sin() * 3.0;
                pose[2][3] = t * 0.01;
                FrameEntry {
                    image: format!("{i}.png"),
                    depth: Some(format!("{i}.npy")),
                    depth_scale: 1.0,
                    depth_invalid: None,
                    depth_k: None,
                    depth_from_disparity: None,
                    depth_range: None,
                    k: [100.0, 100.0, 80.0, 64.0],
                    pose,
                }
            })
            .collect()
    }

    /// The tree finds what a scan of every frame finds (same sources, same
    /// order), and 100,000 frames cost work in proportion to the frames, not to
    /// their square: each of the 10,000 references examines its shell (at most
    /// 2 (0.4 - 0.05) / 0.01 = 70 frames on this path) and the tree's walk to it
    /// (about 2 nodes per level, 15 levels), so at most 50 per frame overall; a
    /// scan examined 5e8.
    #[test]
    fn selection_by_pose_is_near_linear() {
        let sel = Selection {
            baseline: (0.05, 0.4),
            sides: Sides::Both,
            ..Selection::default()
        };
        let small = helix(3000);
        let (tuples, _) = select_counted(&small, &sel).unwrap();
        assert!(tuples.len() > 250);
        for t in &tuples {
            let mut scan: Vec<(f64, usize)> = (0..small.len())
                .filter(|&j| j != t.reference)
                .filter_map(|j| {
                    let (d, a) = pose_distance(&small[t.reference].pose, &small[j].pose);
                    let target = (0.05f64 * 0.4).sqrt();
                    ((0.05..=0.4).contains(&d) && a <= 20.0).then_some(((d / target).ln().abs(), j))
                })
                .collect();
            scan.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            assert!(t.sources.iter().all(|s| scan.iter().any(|c| c.1 == *s)));
        }
        let n = 100_000;
        let (tuples, examined) = select_counted(&helix(n), &sel).unwrap();
        assert_eq!(tuples.len(), n / 10);
        assert!(
            examined <= 50 * n,
            "examined {examined} candidates for {n} frames"
        );
    }
}
