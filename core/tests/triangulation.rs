//! Closed-form triangulation against ground truth and a brute-force minimiser.
#![allow(clippy::needless_range_loop)] // the naive references index on purpose

mod common;
use common::*;
use corrdepth_core::geometry::{
    flags, reproject, triangulate_map, triangulate_point, Intrinsics, RelativePose, SourceView,
    TriangulationConfig,
};
use corrdepth_core::Kernel;

fn k_ref() -> Intrinsics {
    Intrinsics::new(500.0, 505.0, 319.5, 239.5).unwrap()
}

/// True parallax: the largest angle, over the views, between the rays from the
/// reference and the source camera centre to the point.
fn parallax(x: f64, y: f64, d: f64, k: &Intrinsics, views: &[SourceView]) -> f64 {
    let p = [
        (x - k.cx as f64) / k.fx as f64 * d,
        (y - k.cy as f64) / k.fy as f64 * d,
        d,
    ];
    views
        .iter()
        .map(|v| {
            let (r, t) = rel_f64(v);
            // Source centre in the reference frame: -R^T t.
            let c = [
                -(r[0][0] * t[0] + r[1][0] * t[1] + r[2][0] * t[2]),
                -(r[0][1] * t[0] + r[1][1] * t[1] + r[2][1] * t[2]),
                -(r[0][2] * t[0] + r[1][2] * t[1] + r[2][2] * t[2]),
            ];
            let a = p;
            let b = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
            let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
            let na = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
            let nb = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
            (dot / (na * nb)).clamp(-1.0, 1.0).acos()
        })
        .fold(0.0, f64::max)
}

/// One random scene point and its views: reference pixel in the image, depth
/// log-uniform in [0.3, 20] m, 1-4 sources with 5-50 cm baselines and rotations up
/// to 15 degrees, every projection in front of its camera.
fn random_case(rng: &mut Rng) -> (f64, f64, f64, Vec<SourceView>, Vec<[f64; 2]>) {
    let k = k_ref();
    loop {
        let x = rng.range(0.0, 639.0);
        let y = rng.range(0.0, 479.0);
        let d = (rng.range(0.3f64.ln(), 20f64.ln())).exp();
        let nv = 1 + (rng.next_u64() % 4) as usize;
        let views: Vec<_> = (0..nv).map(|_| random_view(rng, 15.0, 0.05, 0.5)).collect();
        let m: Option<Vec<_>> = views.iter().map(|v| project_f64(&k, v, x, y, d)).collect();
        if let Some(m) = m {
            return (x, y, d, views, m);
        }
    }
}

#[test]
fn noise_free_relative_error_below_1e4() {
    let mut rng = Rng(1);
    let cfg = TriangulationConfig::default();
    let k = k_ref();
    let (mut valid, mut flagged, mut worst) = (0, 0, 0.0f64);
    for _ in 0..20_000 {
        let (x, y, d, views, m) = random_case(&mut rng);
        let mf: Vec<[f32; 2]> = m.iter().map(|p| [p[0] as f32, p[1] as f32]).collect();
        let e = triangulate_point(x as f32, y as f32, &k, &views, &mf, &cfg).unwrap();
        if e.flag == flags::VALID {
            // Ground truth for the f32 inputs actually passed.
            let rel = (e.depth as f64 - d).abs() / d;
            worst = worst.max(rel);
            assert!(
                rel <= 1e-4,
                "depth {d} got {} (rel {rel:e}), parallax {}",
                e.depth,
                e.parallax
            );
            valid += 1;
        } else {
            // Only low parallax may be refused on exact data.
            assert_eq!(e.flag, flags::NO_PARALLAX, "flag {} at depth {d}", e.flag);
            let par = parallax(x, y, d, &k, &views);
            assert!(
                par < 2.0 * cfg.min_parallax as f64,
                "refused with parallax {par}"
            );
            flagged += 1;
        }
    }
    assert!(flagged * 20 < valid, "{flagged} flagged vs {valid} valid");
    println!(
        "noise-free: {valid} valid, {flagged} low-parallax flagged, worst rel error {worst:e}"
    );
}

/// E(d) of the module docs of `geometry::triangulate`, in f64.
fn cost(d: f64, x: f64, y: f64, k: &Intrinsics, views: &[SourceView], m: &[[f32; 2]]) -> f64 {
    let v = [
        (x - k.cx as f64) / k.fx as f64,
        (y - k.cy as f64) / k.fy as f64,
        1.0,
    ];
    let mut e = 0.0;
    for (view, mk) in views.iter().zip(m) {
        let (r, t) = rel_f64(view);
        let u = [
            (mk[0] as f64 - view.k.cx as f64) / view.k.fx as f64,
            (mk[1] as f64 - view.k.cy as f64) / view.k.fy as f64,
            1.0,
        ];
        let rv = mat_vec(&r, v);
        let q = [rv[0] * d + t[0], rv[1] * d + t[1], rv[2] * d + t[2]];
        let c = [
            u[1] * q[2] - u[2] * q[1],
            u[2] * q[0] - u[0] * q[2],
            u[0] * q[1] - u[1] * q[0],
        ];
        e += c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
    }
    e
}

/// Grid search on a log grid over [1e-3, 1e4] m, then golden-section refinement.
fn brute_force(f: impl Fn(f64) -> f64) -> f64 {
    let n = 4000;
    let (lo, hi) = (1e-3f64.ln(), 1e4f64.ln());
    let at = |i: usize| (lo + (hi - lo) * i as f64 / n as f64).exp();
    let best = (0..=n)
        .min_by(|&a, &b| f(at(a)).total_cmp(&f(at(b))))
        .unwrap();
    let (mut a, mut b) = (at(best.saturating_sub(1)), at((best + 1).min(n)));
    let g = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..200 {
        let c = b - g * (b - a);
        let d = a + g * (b - a);
        if f(c) < f(d) {
            b = d;
        } else {
            a = c;
        }
    }
    (a + b) / 2.0
}

#[test]
fn noisy_matches_equal_brute_force_minimiser() {
    let mut rng = Rng(2);
    let cfg = TriangulationConfig::default();
    let k = k_ref();
    let mut checked = 0;
    for _ in 0..2000 {
        let (x, y, _d, views, m) = random_case(&mut rng);
        let mf: Vec<[f32; 2]> = m
            .iter()
            .map(|p| {
                [
                    (p[0] + 0.5 * rng.normal()) as f32,
                    (p[1] + 0.5 * rng.normal()) as f32,
                ]
            })
            .collect();
        let e = triangulate_point(x as f32, y as f32, &k, &views, &mf, &cfg).unwrap();
        if e.flag != flags::VALID {
            continue;
        }
        let bf = brute_force(|d| cost(d, x, y, &k, &views, &mf));
        let rel = (e.depth as f64 - bf).abs() / bf;
        assert!(
            rel <= 1e-3,
            "closed form {} vs brute force {bf} (rel {rel:e})",
            e.depth
        );
        checked += 1;
    }
    assert!(checked > 1500, "only {checked} valid");
}

#[test]
fn pure_rotation_is_flagged_never_a_depth() {
    let mut rng = Rng(3);
    let cfg = TriangulationConfig::default();
    let k = k_ref();
    for i in 0..2000 {
        let (x, y, d, mut views, _) = random_case(&mut rng);
        for v in views.iter_mut() {
            v.rel.t = [0.0; 3];
        }
        let noise = if i % 2 == 0 { 0.0 } else { 0.5 };
        let mf: Vec<[f32; 2]> = views
            .iter()
            .map(|v| {
                let p = project_f64(&k, v, x, y, d).unwrap_or([1e9, 1e9]);
                [
                    (p[0] + noise * rng.normal()) as f32,
                    (p[1] + noise * rng.normal()) as f32,
                ]
            })
            .collect();
        let e = triangulate_point(x as f32, y as f32, &k, &views, &mf, &cfg).unwrap();
        assert_ne!(
            e.flag,
            flags::VALID,
            "pure rotation returned depth {}",
            e.depth
        );
    }
}

#[test]
fn points_behind_a_camera_are_flagged() {
    let k = k_ref();
    let cfg = TriangulationConfig::default();
    // Source 1 m to the right looking the same way; the match is where a point at
    // depth -2 m (behind the reference) projects: the cost minimum is at d = -2.
    let v = SourceView {
        k,
        rel: RelativePose {
            r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            t: [-1.0, 0.0, 0.0],
        },
    };
    let (x, y) = (300.0f32, 200.0f32);
    let ray = k.unproject(x, y);
    let d = -2.0f32;
    let p = [ray[0] * d - 1.0, ray[1] * d, d];
    let m = [k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy];
    let e = triangulate_point(x, y, &k, &[v], &[m], &cfg).unwrap();
    assert_eq!(e.flag, flags::NOT_POSITIVE);

    // A point in front of the reference but behind the source camera: the source
    // sits 3 m ahead of the reference, and the point is at 1 m.
    let v2 = SourceView {
        k,
        rel: RelativePose {
            r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            t: [-0.3, 0.0, -3.0],
        },
    };
    let d = 1.0f32;
    let p = [ray[0] * d - 0.3, ray[1] * d, d - 3.0];
    let m = [k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy];
    let e = triangulate_point(x, y, &k, &[v2], &[m], &cfg).unwrap();
    assert_eq!(e.flag, flags::BEHIND_SOURCE);
}

/// A random smooth depth map, its exact matches (with a few corrupted pixels),
/// triangulated by both kernels.
#[test]
fn map_kernels_agree_bit_for_bit_and_fill_rule_holds() {
    let mut rng = Rng(4);
    let (w, h) = (37, 23);
    let k = Intrinsics::new(40.0, 41.0, 18.0, 11.0).unwrap();
    for nv in 1..=4 {
        let views: Vec<_> = (0..nv)
            .map(|_| random_view(&mut rng, 10.0, 0.1, 0.3))
            .map(|mut v| {
                v.k = k;
                v
            })
            .collect();
        let depth: Vec<f32> = (0..w * h)
            .map(|i| 2.0 + ((i % w) as f32 * 0.1).sin() + ((i / w) as f32 * 0.2).cos())
            .collect();
        let mut matches: Vec<Vec<f32>> = vec![vec![0.0; 2 * w * h]; nv];
        let mut front = vec![0u8; w * h];
        for (m, v) in matches.iter_mut().zip(&views) {
            reproject(Kernel::Scalar, &depth, w, h, &k, v, m, &mut front).unwrap();
        }
        // Corrupt pixel 5: a NaN match in every view makes it non-finite.
        for m in matches.iter_mut() {
            m[2 * 5] = f32::NAN;
        }
        let refs: Vec<&[f32]> = matches.iter().map(|m| m.as_slice()).collect();
        let cfg = TriangulationConfig::default();
        let mut out = [vec![0.0f32; w * h], vec![0.0f32; w * h]];
        let mut fl = [vec![0u8; w * h], vec![0u8; w * h]];
        let mut stats = vec![];
        for (i, kern) in [Kernel::Scalar, Kernel::Simd].into_iter().enumerate() {
            stats.push(
                triangulate_map(kern, w, h, &k, &views, &refs, &cfg, &mut out[i], &mut fl[i])
                    .unwrap(),
            );
        }
        assert_eq!(stats[0], stats[1]);
        assert_eq!(fl[0], fl[1]);
        assert!(
            out[0]
                .iter()
                .zip(&out[1])
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "kernels differ"
        );
        assert_eq!(fl[0][5], flags::NON_FINITE | flags::FILLED);
        // Fill rule: mean of the valid 3x3 neighbours of pixel 5 (row 0, x = 5).
        let nb: Vec<f32> = [4, 6, w + 4, w + 5, w + 6]
            .iter()
            .map(|&j| out[0][j])
            .collect();
        assert!(fl[0][4] == flags::VALID && fl[0][w + 5] == flags::VALID);
        let mean = nb.iter().sum::<f32>() / nb.len() as f32;
        assert!((out[0][5] - mean).abs() < 1e-6, "{} vs {mean}", out[0][5]);
        for i in 0..w * h {
            if fl[0][i] == flags::VALID {
                assert!(
                    (out[0][i] - depth[i]).abs() / depth[i] < 1e-4,
                    "pixel {i}: {} vs {}",
                    out[0][i],
                    depth[i]
                );
            }
        }
        assert!(stats[0].valid >= w * h - 3 * nv, "{:?}", stats[0]);
    }
}

#[test]
fn all_invalid_map_uses_fallback() {
    let k = Intrinsics::new(40.0, 40.0, 8.0, 6.0).unwrap();
    let v = SourceView {
        k,
        rel: RelativePose {
            r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            t: [0.0; 3],
        },
    };
    let (w, h) = (9, 7);
    // Pure rotation (identity): matches equal the pixels.
    let m: Vec<f32> = (0..w * h)
        .flat_map(|i| [(i % w) as f32, (i / w) as f32])
        .collect();
    let cfg = TriangulationConfig {
        fallback_depth: 2.5,
        ..Default::default()
    };
    let mut d = vec![0.0; w * h];
    let mut f = vec![0; w * h];
    let s = triangulate_map(Kernel::Simd, w, h, &k, &[v], &[&m], &cfg, &mut d, &mut f).unwrap();
    assert_eq!(s.valid, 0);
    assert_eq!(s.fill_depth, 2.5);
    assert!(d.iter().all(|&v| v == 2.5));
    assert!(f
        .iter()
        .all(|&v| v & flags::FILLED != 0 && v & !flags::FILLED != flags::VALID));
}
