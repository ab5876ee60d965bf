//! The float reference against ground truth and against the core's kernels.

use candle_core::Tensor;
use corrdepth_core::corr::{
    build_scratch_len, lookup_fused, CorrPyramid, Fusion, Scales, Shape, ViewLookup, CHANNELS,
};
use corrdepth_core::geometry::reproject;
use corrdepth_core::spec::Spec;
use corrdepth_core::Kernel;
use corrdepth_host::reference::{cameras, Inject, Input, Reference};
use corrdepth_host::synth::{generate, Scene, SynthConfig};
use corrdepth_host::training::supervision::{low_res_depth, matches_from_depth};
use corrdepth_host::weights::Weights;

fn scene(seed: u64) -> Scene {
    let cfg = SynthConfig {
        width: 160,
        height: 128,
        sources: 2,
        supersample: 1,
    };
    generate(&cfg, 1_000_000 + seed)
}

/// Images (RGB in [0, 1]), intrinsics and poses of a scene, reference first.
type Views = (Vec<Vec<f32>>, Vec<[f64; 4]>, Vec<[[f64; 4]; 4]>);

fn input(s: &Scene) -> Views {
    let imgs = s
        .frames
        .iter()
        .map(|f| f.rgb.iter().map(|&v| v as f32 / 255.0).collect())
        .collect();
    (
        imgs,
        s.frames.iter().map(|f| f.k).collect(),
        s.frames.iter().map(|f| f.pose).collect(),
    )
}

/// With ground-truth matches injected in place of the flow network, the
/// triangulated 1/8-resolution depth matches the ground truth (AbsRel <= 0.01 on
/// 20 scenes); with ground-truth depth, the core's reprojection lands on the
/// ground-truth matches to 1e-3 px.
#[test]
fn ground_truth_flow_triangulates_to_ground_truth_depth() {
    let w = Weights::init(&Spec::TINY, 1).unwrap();
    let net = Reference::new(&w);
    let mut rels = vec![];
    for seed in 0..20 {
        let s = scene(seed);
        let (imgs, k, poses) = input(&s);
        let low = cameras(&k, &poses).unwrap().scaled(8.0);
        let (lw, lh, gt) = low_res_depth(&s.frames[0].depth, 160, 128, 8);
        let matches: Vec<Vec<f32>> = low
            .sources
            .iter()
            .map(|v| matches_from_depth(&gt, lw, lh, &low.k_ref, &v.k, &v.rel))
            .collect();
        // Reprojection of the ground-truth depth lands on the ground-truth matches.
        let mut xy = vec![0.0; 2 * lw * lh];
        let mut front = vec![0u8; lw * lh];
        for (v, m) in low.sources.iter().zip(&matches) {
            let in_front = reproject(
                Kernel::Simd,
                &gt,
                lw,
                lh,
                &low.k_ref,
                v,
                &mut xy,
                &mut front,
            )
            .unwrap();
            assert!(
                in_front * 2 > lw * lh,
                "scene {seed}: only {in_front} pixels in front"
            );
            for i in 0..lw * lh {
                if front[i] == 1 {
                    let e = ((xy[2 * i] - m[2 * i]).powi(2)
                        + (xy[2 * i + 1] - m[2 * i + 1]).powi(2))
                    .sqrt();
                    assert!(
                        e <= 1e-3,
                        "scene {seed} pixel {i}: reprojection off by {e} px"
                    );
                }
            }
        }
        let inp = Input {
            images: imgs.iter().map(|v| v.as_slice()).collect(),
            k,
            poses,
        };
        let out = net
            .forward(
                &inp,
                &Inject {
                    matches: Some(matches),
                },
            )
            .unwrap();
        let m = corrdepth_host::metrics::compute(&out.init_depth, &gt).unwrap();
        rels.push(m.abs_rel);
    }
    let mean = rels.iter().sum::<f64>() / rels.len() as f64;
    println!("triangulated GT flow: AbsRel per scene {rels:.5?}, mean {mean:.5}");
    assert!(mean <= 0.01, "mean AbsRel {mean}");
    // The matches are exact by construction, so the bound of the issue (0.01) is
    // loose: what remains is f32 rounding and the few filled no-parallax pixels.
    assert!(
        rels.iter().all(|&r| r <= 1e-3),
        "a scene above 1e-3: {rels:?}"
    );
}

/// The reference's pyramid (candle matmul + avg_pool2d) and lookup (gather) equal
/// the core's f32 kernels on the same features (max abs difference <= 1e-4).
#[test]
fn reference_pyramid_and_lookup_equal_the_core() {
    let w = Weights::init(&Spec::TINY, 2).unwrap();
    let net = Reference::new(&w);
    let s = scene(99);
    let (imgs, k, poses) = input(&s);
    let inp = Input {
        images: imgs.iter().map(|v| v.as_slice()).collect(),
        k,
        poses,
    };
    let out = net.forward(&inp, &Inject::default()).unwrap();
    let (h, wd, d) = (16, 20, 64);
    let shape = Shape { h, w: wd, d };
    // Features as HWC for the core.
    let hwc = |t: &Tensor| -> Vec<f32> {
        t.permute((1, 2, 0))
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    };
    let e = hwc(&out.features.get(0).unwrap());
    let mut worst: f32 = 0.0;
    for v in 0..2 {
        let f = hwc(&out.features.get(v + 1).unwrap());
        let mut data = vec![0.0f32; CorrPyramid::<f32>::storage_len(shape)];
        let mut scratch = vec![0.0f32; build_scratch_len(shape, 16)];
        let mut pyr = CorrPyramid::new(shape, &mut data).unwrap();
        pyr.build(&e, &f, Scales::Measure, Kernel::Simd, &mut scratch)
            .unwrap();
        // Stored levels.
        for (l, lv) in out.pyramids[v].levels.iter().enumerate() {
            let vals = lv.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let (hl, wl) = (h >> l, wd >> l);
            for p in 0..h * wd {
                for y in 0..hl {
                    for x in 0..wl {
                        let a = vals[(p * hl + y) * wl + x];
                        let b = pyr.value(p, l, x as isize, y as isize);
                        worst = worst.max((a - b).abs());
                    }
                }
            }
        }
        // Lookups at the flow's matches and at arbitrary positions, borders included.
        let mut coords = out.matches[v].clone();
        for (i, c) in coords.iter_mut().enumerate() {
            if i % 7 == 0 {
                *c = (i % 41) as f32 * 0.61 - 5.0;
            }
        }
        let a = net.lookup(&out.pyramids[v], &coords, h, wd).unwrap();
        let a = hwc(&a.get(0).unwrap());
        let front = vec![1u8; h * wd];
        let mut b = vec![0.0f32; h * wd * CHANNELS];
        lookup_fused(
            Kernel::Simd,
            &[ViewLookup {
                pyramid: &pyr,
                coords: &coords,
                front: &front,
            }],
            Fusion::Mean,
            &mut b,
        )
        .unwrap();
        for (x, y) in a.iter().zip(&b) {
            worst = worst.max((x - y).abs());
        }
    }
    println!("reference vs core: max abs difference {worst:e}");
    assert!(worst <= 1e-4, "max abs difference {worst}");
}

/// The output after N iterations, recomputed by `full_res_per_iteration` (one
/// upsampling pass per iteration count), is the forward pass's own output; the
/// earlier entries are full-resolution maps of positive depths.
#[test]
fn per_iteration_outputs_end_at_the_final_depth() {
    let w = Weights::init(&Spec::TINY, 2).unwrap();
    let net = Reference::new(&w);
    let s = scene(3);
    let (imgs, k, poses) = input(&s);
    let inp = Input {
        images: imgs.iter().map(|v| v.as_slice()).collect(),
        k,
        poses,
    };
    let out = net.forward(&inp, &Inject::default()).unwrap();
    let per = net.full_res_per_iteration(&out).unwrap();
    assert_eq!(per.len(), Spec::TINY.depth_iters as usize + 1);
    let last = out.depth().unwrap();
    for (i, p) in per.iter().enumerate() {
        assert_eq!(p.len(), 160 * 128, "iteration {i}");
        assert!(p.iter().all(|&d| d.is_finite() && d > 0.0), "iteration {i}");
    }
    let worst = per[per.len() - 1]
        .iter()
        .zip(&last)
        .map(|(a, b)| ((a - b) / b).abs())
        .fold(0.0f32, f32::max);
    // exp then ln of the last 1/8 log-depth: rounding only.
    assert!(worst < 1e-5, "relative difference {worst}");
    assert!(
        per[0] != last,
        "the initial depth's output equals the final one"
    );
}
