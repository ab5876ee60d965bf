//! Cameras, the scaling rule, relative poses and reprojection.
#![allow(clippy::needless_range_loop)] // the naive references index on purpose

mod common;
use common::*;
use corrdepth_core::geometry::{reproject, scale_coord, unscale_coord, Cameras, Intrinsics, Pose};
use corrdepth_core::Kernel;

#[test]
fn scaling_rule_and_scaled_intrinsics_agree() {
    let k = Intrinsics::new(525.0, 520.0, 319.5, 239.5).unwrap();
    for s in [2.0f32, 4.0, 8.0] {
        let ks = k.scaled(s);
        for p in [[0.3f32, -0.2, 2.0], [1.0, 0.5, 4.0], [-0.7, 0.9, 1.5]] {
            let full = k.project(p).unwrap();
            let low = ks.project(p).unwrap();
            assert!((scale_coord(full[0], s) - low[0]).abs() < 1e-3);
            assert!((scale_coord(full[1], s) - low[1]).abs() < 1e-3);
            assert!((unscale_coord(low[0], s) - full[0]).abs() < 1e-2);
        }
        // The top-left pixel's corner (-0.5) maps to the low-res corner (-0.5).
        assert_eq!(scale_coord(-0.5, s), -0.5);
        // Pixel centres 0..s-1 average to the low-res centre 0.
        let mean: f32 = (0..s as usize)
            .map(|i| scale_coord(i as f32, s))
            .sum::<f32>()
            / s;
        assert!(mean.abs() < 1e-6);
    }
}

fn random_pose(rng: &mut Rng) -> Pose {
    let r = rotation(rng.unit_vec(), rng.range(0.0, 3.0));
    Pose {
        r: r.map(|row| row.map(|v| v as f32)),
        t: [
            rng.range(-5.0, 5.0) as f32,
            rng.range(-5.0, 5.0) as f32,
            rng.range(-5.0, 5.0) as f32,
        ],
    }
}

#[test]
fn relative_pose_maps_reference_points_into_the_source_frame() {
    let mut rng = Rng(30);
    for _ in 0..200 {
        let (tr, tk) = (random_pose(&mut rng), random_pose(&mut rng));
        let rel = tk.relative_from(&tr);
        let x_ref = [
            rng.range(-2.0, 2.0),
            rng.range(-2.0, 2.0),
            rng.range(0.5, 5.0),
        ];
        // World point, then into source camera k: X_k = R_k^T (X_w - t_k), in f64.
        let rr = tr.r.map(|r| r.map(|v| v as f64));
        let rk = tk.r.map(|r| r.map(|v| v as f64));
        let w = mat_vec(&rr, x_ref);
        let w = [
            w[0] + tr.t[0] as f64,
            w[1] + tr.t[1] as f64,
            w[2] + tr.t[2] as f64,
        ];
        let dw = [
            w[0] - tk.t[0] as f64,
            w[1] - tk.t[1] as f64,
            w[2] - tk.t[2] as f64,
        ];
        let want: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|j| rk[j][i] * dw[j]).sum())
            .collect();
        let got = rel.apply(x_ref.map(|v| v as f32));
        for i in 0..3 {
            assert!(
                (got[i] as f64 - want[i]).abs() < 1e-5,
                "{got:?} vs {want:?}"
            );
        }
    }
}

#[test]
fn reprojection_kernels_agree_bit_for_bit_and_match_f64() {
    let mut rng = Rng(31);
    for &(w, h) in &[(20usize, 16usize), (80, 60), (13, 3), (1, 1)] {
        let k = Intrinsics::new(
            w as f32 * 0.8,
            w as f32 * 0.8,
            (w as f32 - 1.0) / 2.0,
            (h as f32 - 1.0) / 2.0,
        )
        .unwrap();
        let mut v = random_view(&mut rng, 10.0, 0.05, 0.3);
        v.k = k;
        let mut depth: Vec<f32> = (0..w * h).map(|_| rng.range(0.3, 20.0) as f32).collect();
        // Invalid depths are reported as not in front, by both kernels.
        for (i, bad) in [0.0f32, -1.0, f32::NAN, f32::INFINITY]
            .into_iter()
            .enumerate()
        {
            if i < depth.len() {
                depth[(i * 7) % (w * h)] = bad;
            }
        }
        let mut xy = [vec![0.0f32; 2 * w * h], vec![0.0f32; 2 * w * h]];
        let mut fr = [vec![0u8; w * h], vec![0u8; w * h]];
        let mut counts = vec![];
        for (i, kern) in [Kernel::Scalar, Kernel::Simd].into_iter().enumerate() {
            counts.push(reproject(kern, &depth, w, h, &k, &v, &mut xy[i], &mut fr[i]).unwrap());
        }
        assert_eq!(counts[0], counts[1]);
        assert_eq!(fr[0], fr[1]);
        assert!(xy[0]
            .iter()
            .zip(&xy[1])
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        for i in 0..w * h {
            let d = depth[i] as f64;
            let p = if d.is_finite() && d > 0.0 {
                project_f64(&k, &v, (i % w) as f64, (i / w) as f64, d)
            } else {
                None
            };
            match p {
                Some(p) => {
                    assert_eq!(fr[0][i], 1);
                    let err = ((xy[0][2 * i] as f64 - p[0]).powi(2)
                        + (xy[0][2 * i + 1] as f64 - p[1]).powi(2))
                    .sqrt();
                    // f32 relative precision times the coordinate's magnitude.
                    assert!(
                        err <= 1e-3 * (1.0 + p[0].abs().max(p[1].abs()) / 100.0),
                        "pixel {i}: err {err}"
                    );
                }
                None => assert_eq!(fr[0][i], 0),
            }
        }
    }
}

#[test]
fn cameras_validate_and_scale() {
    let k = Intrinsics::new(500.0, 500.0, 320.0, 240.0).unwrap();
    let c = Cameras::new(
        k,
        &Pose::IDENTITY,
        &[(k, Pose::IDENTITY), (k, Pose::IDENTITY)],
    )
    .unwrap();
    assert_eq!(c.sources.len(), 2);
    let s = c.scaled(8.0);
    assert_eq!(s.k_ref.fx, 62.5);
    assert_eq!(s.k_ref.cx, scale_coord(320.0, 8.0));
    assert_eq!(s.sources[1].k, s.k_ref);
}
