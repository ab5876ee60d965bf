//! A k-d tree over camera centres, for choosing sources by baseline: all the
//! frames whose centre lies in the shell `lo <= |c - x| <= hi` around a point,
//! without looking at every frame ([`Centres::shell`]).
//!
//! Built in O(n log n) (median splits on the axis of largest spread, leaves of at
//! most [`LEAF`] centres). A query prunes every box that lies wholly outside the
//! outer sphere or wholly inside the inner one, so its work is about the shell's
//! size plus a logarithmic walk: a camera that stands still (every centre inside
//! the inner sphere) costs one box, not every frame.

/// Centres per leaf.
pub const LEAF: usize = 8;

/// One node: the bounding box of its centres, their range in the order array,
/// and its children (leaves have none).
struct Node {
    min: [f64; 3],
    max: [f64; 3],
    start: usize,
    end: usize,
    children: Option<(usize, usize)>,
}

/// The tree. Non-finite centres are left out.
pub struct Centres {
    points: Vec<[f64; 3]>,
    /// Frame indices, grouped by node.
    order: Vec<usize>,
    nodes: Vec<Node>,
}

impl Centres {
    /// The tree over `points` (frame `i` at `points[i]`).
    pub fn new(points: Vec<[f64; 3]>) -> Centres {
        let order: Vec<usize> = (0..points.len())
            .filter(|&i| points[i].iter().all(|v| v.is_finite()))
            .collect();
        let mut tree = Centres {
            points,
            order,
            nodes: Vec::new(),
        };
        if !tree.order.is_empty() {
            tree.build(0, tree.order.len());
        }
        tree
    }

    /// Builds the node over `order[start..end]` and returns its index.
    fn build(&mut self, start: usize, end: usize) -> usize {
        let (mut min, mut max) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for &i in &self.order[start..end] {
            for a in 0..3 {
                min[a] = min[a].min(self.points[i][a]);
                max[a] = max[a].max(self.points[i][a]);
            }
        }
        let index = self.nodes.len();
        self.nodes.push(Node {
            min,
            max,
            start,
            end,
            children: None,
        });
        if end - start > LEAF {
            let axis = (0..3)
                .max_by(|&a, &b| (max[a] - min[a]).total_cmp(&(max[b] - min[b])))
                .unwrap_or(0);
            let mid = start + (end - start) / 2;
            let points = &self.points;
            self.order[start..end].select_nth_unstable_by(mid - start, |&i, &j| {
                points[i][axis].total_cmp(&points[j][axis])
            });
            let left = self.build(start, mid);
            let right = self.build(mid, end);
            self.nodes[index].children = Some((left, right));
        }
        index
    }

    /// Appends to `out` every frame whose centre `c` has `lo <= |c - x| <= hi`
    /// (in no particular order); returns the nodes visited.
    pub fn shell(&self, x: [f64; 3], lo: f64, hi: f64, out: &mut Vec<usize>) -> usize {
        if self.nodes.is_empty() {
            return 0;
        }
        let mut visited = 0;
        let mut stack = vec![0usize];
        while let Some(n) = stack.pop() {
            visited += 1;
            let node = &self.nodes[n];
            let (near, far) = box_distances(node, x);
            if near > hi || far < lo {
                continue;
            }
            match node.children {
                Some((left, right)) => stack.extend([left, right]),
                None => out.extend(
                    self.order[node.start..node.end]
                        .iter()
                        .filter(|&&i| (lo..=hi).contains(&distance(self.points[i], x))),
                ),
            }
        }
        visited
    }
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

/// The nearest and farthest distances from `x` to the node's box.
fn box_distances(node: &Node, x: [f64; 3]) -> (f64, f64) {
    let (mut near, mut far) = (0.0f64, 0.0f64);
    for ((&lo, &hi), &v) in node.min.iter().zip(&node.max).zip(&x) {
        let gap = (lo - v).max(v - hi).max(0.0);
        near += gap * gap;
        let reach = (v - lo).abs().max((hi - v).abs());
        far += reach * reach;
    }
    (near.sqrt(), far.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn walk(n: usize) -> Vec<[f64; 3]> {
        let mut rng = crate::rng::Rng::new(5, 0);
        let mut p = [0.0f64; 3];
        (0..n)
            .map(|_| {
                for v in p.iter_mut() {
                    *v += rng.range(-0.01, 0.01);
                }
                p
            })
            .collect()
    }

    /// The shell holds exactly the centres a scan of every frame finds.
    #[test]
    fn shell_is_the_scan() {
        let mut points = walk(3000);
        points[7] = [f64::NAN, 0.0, 0.0];
        let tree = Centres::new(points.clone());
        for r in (0..3000).step_by(97) {
            let mut got = Vec::new();
            tree.shell(points[r], 0.05, 0.4, &mut got);
            got.sort_unstable();
            let want: Vec<usize> = (0..points.len())
                .filter(|&j| (0.05..=0.4).contains(&distance(points[j], points[r])))
                .collect();
            assert_eq!(got, want, "reference {r}");
        }
    }

    /// A camera standing still: one visit per query, not one per frame.
    #[test]
    fn a_still_camera_costs_one_box() {
        let tree = Centres::new(vec![[1.0, 2.0, 3.0]; 100_000]);
        let mut out = Vec::new();
        assert_eq!(tree.shell([1.0, 2.0, 3.0], 0.05, 0.4, &mut out), 1);
        assert!(out.is_empty());
    }
}
