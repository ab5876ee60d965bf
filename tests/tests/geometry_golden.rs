//! The geometry of the golden path against independent f64 formulas. The golden
//! stage files come from the float reference, which calls the core's own
//! reprojection and triangulation; here both are recomputed from the scene's
//! manifest (f64 intrinsics and camera-to-world poses) with nothing of the core:
//!
//! - camera at 1/8 resolution: `f / 8`, `c_low = (c + 0.5) / 8 - 0.5` (pixel
//!   centres at integers);
//! - relative pose of source `k`: `R_k = R_src^T R_ref`, `t_k = R_src^T (c_ref - c_src)`;
//! - reprojection: `K_src (R_k d K_ref^-1 p + t_k)`;
//! - triangulation (the paper's closed form): `a_k = u_k x (R_k v)`,
//!   `b_k = u_k x t_k`, `d = -sum a_k . b_k / sum a_k . a_k`.

use corrdepth_core::geometry::reproject;
use corrdepth_core::Kernel;
use corrdepth_host::golden::load_npy;
use corrdepth_host::io::Manifest;
use corrdepth_host::reference::cameras;
use std::path::{Path, PathBuf};

type M3 = [[f64; 3]; 3];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// An f64 pinhole camera at 1/8 resolution: `(fx, fy, cx, cy)`.
fn low_k(k: &[f64; 4]) -> [f64; 4] {
    [
        k[0] / 8.0,
        k[1] / 8.0,
        (k[2] + 0.5) / 8.0 - 0.5,
        (k[3] + 0.5) / 8.0 - 0.5,
    ]
}

fn rotation(p: &[[f64; 4]; 4]) -> M3 {
    [0, 1, 2].map(|i| [p[i][0], p[i][1], p[i][2]])
}

fn mul(a: &M3, v: &[f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

fn transpose(a: &M3) -> M3 {
    [0, 1, 2].map(|i| [a[0][i], a[1][i], a[2][i]])
}

fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `(R_k, t_k)` taking reference-camera points to source-camera points.
fn relative(reference: &[[f64; 4]; 4], source: &[[f64; 4]; 4]) -> (M3, [f64; 3]) {
    let rs_t = transpose(&rotation(source));
    let r: M3 = {
        let rr = rotation(reference);
        [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|m| rs_t[i][m] * rr[m][j]).sum()))
    };
    let dc = [0, 1, 2].map(|i| reference[i][3] - source[i][3]);
    (r, mul(&rs_t, &dc))
}

fn ray(k: &[f64; 4], x: f64, y: f64) -> [f64; 3] {
    [(x - k[2]) / k[0], (y - k[3]) / k[1], 1.0]
}

struct Scene {
    k: Vec<[f64; 4]>,
    poses: Vec<[[f64; 4]; 4]>,
    dir: PathBuf,
}

fn scene(name: &str) -> Scene {
    let (m, _) = Manifest::load(&root().join("fixtures/scenes").join(name)).unwrap();
    let t = &m.tuples[0];
    let ids: Vec<usize> = std::iter::once(t.reference)
        .chain(t.sources.iter().copied())
        .collect();
    Scene {
        k: ids.iter().map(|&i| m.frames[i].k).collect(),
        poses: ids.iter().map(|&i| m.frames[i].pose).collect(),
        dir: root().join("fixtures/golden").join(name),
    }
}

/// The core's reprojection of the golden depth maps equals the f64 formula.
///
/// Bound: the core works in f32 (intrinsics, poses and depth rounded to f32, then
/// about ten f32 operations per coordinate), each a relative error of at most
/// 2^-24 = 6e-8; over coordinates of at most ~40 px at 1/8 resolution, and
/// divided by a source depth of at least 0.1 m (checked) over scene depths of
/// ~1-10 m (an amplification of at most ~100), that is below 20 x 6e-8 x 40 x
/// 100 = 5e-3 px; the bound is 5e-3 px.
#[test]
fn reprojection_matches_the_f64_formula() {
    for name in ["scene_000042", "scene_000007"] {
        let s = scene(name);
        let cams = cameras(&s.k, &s.poses).unwrap().scaled(8.0);
        let kr = low_k(&s.k[0]);
        let mut checked = 0;
        for file in ["init_depth.npy", "depth_i0.npy", "depth_i3.npy"] {
            let (h, w, depth) = load_npy(&s.dir, file).unwrap();
            assert_eq!(depth.len(), h * w, "{name}/{file}");
            for (v, view) in cams.sources.iter().enumerate() {
                let (mut xy, mut front) = (vec![0.0f32; 2 * w * h], vec![0u8; w * h]);
                reproject(
                    Kernel::Scalar,
                    &depth,
                    w,
                    h,
                    &cams.k_ref,
                    view,
                    &mut xy,
                    &mut front,
                )
                .unwrap();
                let ks = low_k(&s.k[v + 1]);
                let (r, t) = relative(&s.poses[0], &s.poses[v + 1]);
                for p in 0..w * h {
                    let d = depth[p] as f64;
                    let ray = ray(&kr, (p % w) as f64, (p / w) as f64);
                    let q = mul(&r, &ray.map(|c| c * d));
                    let q = [q[0] + t[0], q[1] + t[1], q[2] + t[2]];
                    if q[2] < 0.1 {
                        continue;
                    }
                    let want = [ks[0] * q[0] / q[2] + ks[2], ks[1] * q[1] / q[2] + ks[3]];
                    for c in 0..2 {
                        let got = xy[2 * p + c] as f64;
                        assert!(
                            (got - want[c]).abs() <= 5e-3,
                            "{name}/{file} view {v} pixel {p}: core {got}, f64 {}",
                            want[c]
                        );
                    }
                    checked += 1;
                }
            }
        }
        assert!(checked > 1000, "{name}: {checked} points");
    }
}

/// The golden initial depth is the paper's closed-form triangulation of the
/// golden final flows, recomputed in f64 from the manifest.
///
/// Bound: the core forms the sums in f64 from f32 inputs (matches, intrinsics,
/// relative pose: relative rounding 6e-8 each) and stores the depth in f32
/// (6e-8). A relative input error e moves `d` by about `e / sin(parallax)`; only
/// pixels with an RMS parallax sine of at least 0.01 are compared (a few
/// pixels of the map have less), so the depth agrees to within
/// 10 x 6e-8 / 0.01 = 6e-5 relative; the bound is 1e-4. Pixels whose depth is
/// out of the core's range or behind a source are filled by the core (module docs
/// of `triangulate`) and skipped here.
#[test]
fn initial_depth_is_the_f64_triangulation_of_the_golden_flows() {
    for name in ["scene_000042", "scene_000007"] {
        let s = scene(name);
        let (h, w, init) = load_npy(&s.dir, "init_depth.npy").unwrap();
        let kr = low_k(&s.k[0]);
        let last = corrdepth_core::spec::Spec::TINY.flow_iters - 1;
        let views = s.k.len() - 1;
        let flows: Vec<Vec<f32>> = (0..views)
            .map(|v| {
                load_npy(&s.dir, &format!("flow_v{v}_i{last}.npy"))
                    .unwrap()
                    .2
            })
            .collect();
        let mut checked = 0;
        for p in 0..w * h {
            let (x, y) = ((p % w) as f64, (p / w) as f64);
            let vray = ray(&kr, x, y);
            let (mut ab, mut aa, mut uu_rv) = (0.0, 0.0, 0.0);
            let mut in_front = true;
            for (v, flow) in flows.iter().enumerate() {
                let ks = low_k(&s.k[v + 1]);
                let (r, t) = relative(&s.poses[0], &s.poses[v + 1]);
                // `h8 x w8 x 2`, (x, y) interleaved (host/src/golden.rs).
                let m = (x + flow[2 * p] as f64, y + flow[2 * p + 1] as f64);
                let u = ray(&ks, m.0, m.1);
                let rv = mul(&r, &vray);
                let a = cross(&u, &rv);
                let b = cross(&u, &t);
                ab += dot(&a, &b);
                aa += dot(&a, &a);
                uu_rv += dot(&u, &u) * dot(&rv, &rv);
                in_front &= rv[2] > 0.0 || t[2] > 0.0;
            }
            let d = -ab / aa;
            let parallax = (aa / uu_rv).sqrt();
            if parallax < 0.01 || !(1e-3..=1e3).contains(&d) || !in_front {
                continue;
            }
            // Behind a source camera: filled by the core.
            let behind = (0..views).any(|v| {
                let (r, t) = relative(&s.poses[0], &s.poses[v + 1]);
                mul(&r, &vray.map(|c| c * d))[2] + t[2] <= 0.0
            });
            if behind {
                continue;
            }
            let got = init[p] as f64;
            assert!(
                ((got - d) / d).abs() <= 1e-4,
                "{name} pixel {p}: core {got}, f64 {d} (parallax {parallax})"
            );
            checked += 1;
        }
        assert!(
            checked >= w * h / 2,
            "{name}: only {checked} of {} pixels",
            w * h
        );
    }
}
