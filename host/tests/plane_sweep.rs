//! The plane-sweep baseline on a case with a known answer: a textured fronto-parallel
//! plane seen by two cameras translated along x.

use corrdepth_host::io::View;
use corrdepth_host::plane_sweep::{plane_sweep, relative, SweepConfig};

/// A view of the plane z = `depth` (reference frame) with texture `t(X, Y)` from a
/// camera at `x0` along x, looking down +z.
fn view(x0: f64, depth: f64) -> View {
    let (w, h, f) = (48usize, 32usize, 40.0);
    let (cx, cy) = ((w - 1) as f64 / 2.0, (h - 1) as f64 / 2.0);
    let texture = |x: f64, y: f64| {
        0.5 + 0.2 * (7.3 * x).sin() * (5.1 * y).cos()
            + 0.15 * (13.7 * x + 3.1 * y).sin()
            + 0.1 * (29.0 * y).sin()
    };
    let mut rgb = Vec::with_capacity(w * h * 3);
    for v in 0..h {
        for u in 0..w {
            let x = (u as f64 - cx) / f * depth + x0;
            let y = (v as f64 - cy) / f * depth;
            let g = texture(x, y) as f32;
            rgb.extend_from_slice(&[g, g, g]);
        }
    }
    View {
        width: w,
        height: h,
        rgb,
        depth: None,
        k: [f, f, cx, cy],
        pose: [
            [1.0, 0.0, 0.0, x0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ],
    }
}

#[test]
fn relative_pose_maps_reference_points_into_the_source() {
    let a = view(0.0, 2.0).pose;
    let b = view(0.3, 2.0).pose;
    let (r, t) = relative(&a, &b);
    // X_src = X_ref - (0.3, 0, 0).
    assert!(r.iter().enumerate().all(|(i, row)| row
        .iter()
        .enumerate()
        .all(|(j, v)| (*v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12)));
    assert!((t[0] + 0.3).abs() < 1e-12 && t[1].abs() < 1e-12 && t[2].abs() < 1e-12);
}

#[test]
fn recovers_a_fronto_parallel_plane() {
    let depth = 2.0;
    let views = vec![view(0.0, depth), view(0.25, depth), view(-0.2, depth)];
    let cfg = SweepConfig::default();
    let est = plane_sweep(&views, &cfg);
    // Inverse-depth step (1/0.5 - 1/8) / 63 = 0.0298 per plane; at 2 m (inverse 0.5)
    // the nearest plane is within half a step, 3 % of the depth; sub-plane refinement
    // should do better. Judge the interior (the border windows are partly outside).
    let (w, h) = (views[0].width, views[0].height);
    let mut errs: Vec<f64> = (4..h - 4)
        .flat_map(|y| (4..w - 4).map(move |x| y * w + x))
        .map(|i| ((est[i] as f64 - depth) / depth).abs())
        .collect();
    errs.sort_by(f64::total_cmp);
    let median = errs[errs.len() / 2];
    assert!(median < 0.03, "median relative error {median}");
    let p90 = errs[errs.len() * 9 / 10];
    assert!(
        p90 < 0.0745,
        "90th percentile {p90} beyond one plane step (7.5 %)"
    );
}
