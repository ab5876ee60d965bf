//! Pyramid and lookup against a naive double-loop implementation (tests/common).
#![allow(clippy::needless_range_loop)] // the naive references index on purpose

mod common;
use common::*;
use corrdepth_core::corr::{
    build_scratch_len, lookup_fused, CorrElem, CorrPyramid, Fusion, Scales, Shape, ViewLookup,
    CHANNELS, LEVELS,
};
use corrdepth_core::Kernel;
use half::f16;
use proptest::prelude::{prop_assert, proptest, ProptestConfig};

fn build<T: CorrElem>(
    shape: Shape,
    e: &[f32],
    f: &[f32],
    scales: Scales,
    kernel: Kernel,
    rows: usize,
) -> (Vec<T>, [f32; LEVELS]) {
    let mut data = vec![unsafe_zero::<T>(); CorrPyramid::<T>::storage_len(shape)];
    let mut scratch = vec![0.0; build_scratch_len(shape, rows)];
    let mut p = CorrPyramid::new(shape, &mut data).unwrap();
    p.build(e, f, scales, kernel, &mut scratch).unwrap();
    let sc = p.scales();
    (data, sc)
}

/// All element types accept the zero bit pattern; build one through f32.
fn unsafe_zero<T: CorrElem>() -> T {
    T::quantize(0.0, 1.0)
}

/// Interesting lookup positions: interior non-integer, integer, borders, corners,
/// just outside, far outside, non-finite.
fn positions(rng: &mut Rng, h: usize, w: usize) -> Vec<(f32, f32)> {
    let (hf, wf) = (h as f32, w as f32);
    let mut v = vec![
        (0.0, 0.0),
        (wf - 1.0, hf - 1.0),
        (-0.5, -0.5),
        (wf - 0.5, 0.3),
        (-3.7, 2.2),
        (wf + 2.9, hf + 3.1),
        (-6.0, -6.0),
        (wf + 6.5, 1.0),
        (1e9, 1.0),
        (-1e9, -1e9),
        (f32::NAN, 1.0),
        (f32::INFINITY, 0.0),
        (3.0, f32::NEG_INFINITY),
    ];
    for _ in 0..24 {
        v.push((
            rng.range(-5.0, w as f64 + 5.0) as f32,
            rng.range(-5.0, h as f64 + 5.0) as f32,
        ));
    }
    v
}

/// Checks stored values and lookups of one precision against the naive pyramid.
/// `bound(l, naive_value)` is the allowed absolute error at level `l`.
fn check_against_naive<T: CorrElem>(
    shape: Shape,
    seed: u64,
    scales: Scales,
    bound: impl Fn(usize, &NaivePyramid, [f32; LEVELS]) -> f64,
) {
    let mut rng = Rng(seed);
    let n = shape.pixels() * shape.d;
    let (e, f) = (rng.features(n), rng.features(n));
    let naive = NaivePyramid::new(shape.h, shape.w, shape.d, &e, &f);
    for kernel in [Kernel::Scalar, Kernel::Simd] {
        for rows in [1, 3, 64] {
            let (mut data, sc) = build::<T>(shape, &e, &f, scales, kernel, rows);
            let pyr = CorrPyramid::from_parts(shape, &mut data, sc).unwrap();
            let bounds: Vec<f64> = (0..LEVELS).map(|l| bound(l, &naive, sc)).collect();
            // Stored values, every level.
            for l in 0..LEVELS {
                let (hl, wl) = naive.dims(l);
                for p in 0..shape.pixels() {
                    for y in 0..hl as isize {
                        for x in 0..wl as isize {
                            let got = pyr.value(p, l, x, y) as f64;
                            let want = naive.get(l, p, x as i64, y as i64);
                            assert!((got - want).abs() <= bounds[l], "{kernel:?} rows {rows} level {l} p {p} ({x},{y}): {got} vs {want} (bound {})", bounds[l]);
                        }
                    }
                }
            }
            // Lookups at many positions, one view, front.
            let pos = positions(&mut rng, shape.h, shape.w);
            for chunk in pos.chunks(shape.pixels().max(1)) {
                let mut coords = vec![0.0f32; 2 * shape.pixels()];
                let mut front = vec![0u8; shape.pixels()];
                for (i, &(x, y)) in chunk.iter().enumerate() {
                    coords[2 * i] = x;
                    coords[2 * i + 1] = y;
                    front[i] = 1;
                }
                let mut out = vec![0.0f32; shape.pixels() * CHANNELS];
                let view = ViewLookup {
                    pyramid: &pyr,
                    coords: &coords,
                    front: &front,
                };
                lookup_fused(kernel, &[view], Fusion::Mean, &mut out).unwrap();
                for (i, &(x, y)) in chunk.iter().enumerate() {
                    let want = naive.lookup(i, x as f64, y as f64);
                    for c in 0..CHANNELS {
                        let got = out[i * CHANNELS + c] as f64;
                        let l = c / 49;
                        assert!(
                            (got - want[c]).abs() <= bounds[l] + 1e-6,
                            "{kernel:?} lookup p {i} at ({x},{y}) ch {c}: {got} vs {}",
                            want[c]
                        );
                    }
                }
            }
        }
    }
}

const TINY: Shape = Shape {
    h: 16,
    w: 20,
    d: 64,
};

#[test]
fn f32_pyramid_and_lookup_match_naive_to_1e5() {
    check_against_naive::<f32>(TINY, 10, Scales::Measure, |_, _, _| 1e-5);
    check_against_naive::<f32>(
        Shape {
            h: 7,
            w: 11,
            d: 256,
        },
        11,
        Scales::Measure,
        |_, _, _| 1e-5,
    );
}

/// f16 keeps 11 significant bits, rounding to nearest: a stored value is within
/// 2^-11 |v| of the exact one (plus 2^-25 for subnormals), and bilinear sampling is
/// a convex combination, so a lookup is within 2^-11 max|C_l| + 2^-25 (+ f32 error).
#[test]
fn f16_within_half_precision_bound() {
    let b = |l: usize, n: &NaivePyramid, _| 2f64.powi(-11) * n.max_abs(l) + 2f64.powi(-25) + 1e-5;
    check_against_naive::<f16>(TINY, 12, Scales::Measure, b);
    check_against_naive::<f16>(Shape { h: 5, w: 9, d: 3 }, 13, Scales::Measure, b);
}

/// Int8 with scale s_l = max|C_l| / 127 rounds to the nearest step: error at most
/// s_l / 2 per stored value (and per lookup, being a convex combination), plus the
/// f32 error of computing v / s_l (relative 1e-6 of s_l is ample).
#[test]
fn i8_within_half_step_bound() {
    let b =
        |l: usize, _: &NaivePyramid, sc: [f32; LEVELS]| 0.5 * sc[l] as f64 * (1.0 + 1e-5) + 1e-5;
    check_against_naive::<i8>(TINY, 14, Scales::Measure, b);
    check_against_naive::<i8>(Shape { h: 9, w: 6, d: 17 }, 15, Scales::Measure, b);
}

#[test]
fn i8_measured_scales_are_max_over_127_and_fixed_scales_saturate() {
    let mut rng = Rng(16);
    let s = Shape { h: 8, w: 8, d: 8 };
    let n = s.pixels() * s.d;
    let (e, f) = (rng.features(n), rng.features(n));
    let naive = NaivePyramid::new(s.h, s.w, s.d, &e, &f);
    let (_, sc) = build::<i8>(s, &e, &f, Scales::Measure, Kernel::Simd, 4);
    for l in 0..LEVELS {
        let want = naive.max_abs(l) / 127.0;
        assert!(
            (sc[l] as f64 - want).abs() <= 1e-6 * want,
            "level {l}: {} vs {want}",
            sc[l]
        );
    }
    // A fixed scale far too small: every value saturates to +-127 (never -128).
    let tiny = [1e-6; LEVELS];
    let (data, sc) = build::<i8>(s, &e, &f, Scales::Fixed(tiny), Kernel::Scalar, 4);
    assert_eq!(sc, tiny);
    for p in 0..s.pixels() {
        for q in 0..s.pixels() {
            let v = naive.levels[0][p][q] / 1e-6;
            let want = v.round().clamp(-127.0, 127.0) as i8;
            assert_eq!(data[p * s.row_len() + q], want, "value {v}");
        }
    }
    assert!(!data.contains(&-128));
}

#[test]
fn simd_matches_scalar() {
    let mut rng = Rng(17);
    for &(h, w, d) in &[(16, 20, 64), (3, 5, 7), (1, 1, 1), (2, 33, 5)] {
        let s = Shape { h, w, d };
        let n = s.pixels() * d;
        let (e, f) = (rng.features(n), rng.features(n));
        let (a, _) = build::<f32>(s, &e, &f, Scales::Measure, Kernel::Scalar, 5);
        let (b, _) = build::<f32>(s, &e, &f, Scales::Measure, Kernel::Simd, 5);
        // Different summation order (and FMA): a few ulps of sum |e_c f_c| / sqrt(d) <= sqrt(d).
        let tol = 4.0 * f32::EPSILON * (d as f32).sqrt() * d as f32 / 8.0 + 1e-7;
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() <= tol, "{x} vs {y} (tol {tol})");
        }
    }
}

/// Fusion: mean and max over the views in front; a pixel in front of no view
/// reads zeros; the lookup kernels agree.
#[test]
fn fusion_over_views_counts_only_front_views() {
    let mut rng = Rng(18);
    let s = Shape { h: 6, w: 7, d: 5 };
    let n = s.pixels();
    let e = rng.features(n * s.d);
    let srcs: Vec<Vec<f32>> = (0..3).map(|_| rng.features(n * s.d)).collect();
    let naive: Vec<_> = srcs
        .iter()
        .map(|f| NaivePyramid::new(s.h, s.w, s.d, &e, f))
        .collect();
    let mut datas: Vec<Vec<f32>> = srcs
        .iter()
        .map(|f| build::<f32>(s, &e, f, Scales::Measure, Kernel::Simd, 8).0)
        .collect();
    let coords: Vec<Vec<f32>> = (0..3)
        .map(|_| (0..2 * n).map(|_| rng.range(-4.0, 10.0) as f32).collect())
        .collect();
    // View v is in front for pixels with (p + v) % 3 != 0, so each pixel sees two
    // views; pixel 1 sees none.
    let fronts: Vec<Vec<u8>> = (0..3)
        .map(|v| {
            (0..n)
                .map(|p| u8::from(p != 1 && (p + v) % 3 != 0))
                .collect()
        })
        .collect();
    let pyrs: Vec<CorrPyramid<f32>> = datas
        .iter_mut()
        .map(|d| CorrPyramid::new(s, d).unwrap())
        .collect();
    for fusion in [Fusion::Mean, Fusion::Max] {
        let mut outs = vec![];
        for kernel in [Kernel::Scalar, Kernel::Simd] {
            let views: Vec<ViewLookup<f32>> = (0..3)
                .map(|v| ViewLookup {
                    pyramid: &pyrs[v],
                    coords: &coords[v],
                    front: &fronts[v],
                })
                .collect();
            let mut out = vec![0.0f32; n * CHANNELS];
            lookup_fused(kernel, &views, fusion, &mut out).unwrap();
            for p in 0..n {
                let vals: Vec<Vec<f64>> = (0..3)
                    .filter(|&v| fronts[v][p] != 0)
                    .map(|v| {
                        naive[v].lookup(p, coords[v][2 * p] as f64, coords[v][2 * p + 1] as f64)
                    })
                    .collect();
                for c in 0..CHANNELS {
                    let want = if vals.is_empty() {
                        0.0
                    } else if fusion == Fusion::Mean {
                        vals.iter().map(|v| v[c]).sum::<f64>() / vals.len() as f64
                    } else {
                        vals.iter().map(|v| v[c]).fold(f64::MIN, f64::max)
                    };
                    let got = out[p * CHANNELS + c] as f64;
                    assert!(
                        (got - want).abs() <= 1e-5,
                        "{fusion:?} {kernel:?} p {p} c {c}: {got} vs {want}"
                    );
                }
            }
            outs.push(out);
        }
        for (a, b) in outs[0].iter().zip(&outs[1]) {
            assert!((a - b).abs() <= 1e-6, "scalar {a} vs simd {b}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    /// Random shapes, features and positions: both kernels against the naive code.
    #[test]
    fn random_shapes_match_naive(h in 1usize..11, w in 1usize..11, d in 1usize..24, seed in 0u64..1000,
                                 x in -6.0f32..16.0, y in -6.0f32..16.0) {
        let s = Shape { h, w, d };
        let mut rng = Rng(seed);
        let n = s.pixels() * d;
        let (e, f) = (rng.features(n), rng.features(n));
        let naive = NaivePyramid::new(h, w, d, &e, &f);
        for kernel in [Kernel::Scalar, Kernel::Simd] {
            let (mut data, _) = build::<f32>(s, &e, &f, Scales::Measure, kernel, 2);
            let pyr = CorrPyramid::new(s, &mut data).unwrap();
            let p = (seed as usize) % s.pixels();
            let mut coords = vec![0.0f32; 2 * s.pixels()];
            let mut front = vec![0u8; s.pixels()];
            coords[2 * p] = x;
            coords[2 * p + 1] = y;
            front[p] = 1;
            let mut out = vec![0.0f32; s.pixels() * CHANNELS];
            lookup_fused(kernel, &[ViewLookup { pyramid: &pyr, coords: &coords, front: &front }], Fusion::Mean, &mut out).unwrap();
            let want = naive.lookup(p, x as f64, y as f64);
            for c in 0..CHANNELS {
                prop_assert!((out[p * CHANNELS + c] as f64 - want[c]).abs() <= 1e-5);
            }
        }
    }
}

/// The vectorised int8 store equals the element-wise rule, halves and
/// saturation included.
#[test]
fn i8_store_equals_elementwise_quantize() {
    let mut rng = Rng(19);
    let mut src: Vec<f32> = (0..1001).map(|_| rng.range(-300.0, 300.0) as f32).collect();
    for (i, v) in [
        0.5f32,
        -0.5,
        1.5,
        -1.5,
        126.5,
        -126.5,
        127.49,
        0.49999997,
        -0.49999997,
        1e30,
        -1e30,
        f32::INFINITY,
        f32::NAN,
        0.0,
        -0.0,
    ]
    .into_iter()
    .enumerate()
    {
        src[i * 3] = v;
    }
    for inv in [1.0f32, 0.37, 3.0] {
        let mut got = vec![0i8; src.len()];
        i8::store(&src, &mut got, inv);
        for (s, g) in src.iter().zip(&got) {
            assert_eq!(*g, i8::quantize(*s, inv), "value {s} * {inv}");
        }
    }
    assert_eq!(i8::quantize(0.5, 1.0), 1);
    assert_eq!(i8::quantize(-0.5, 1.0), -1);
    assert_eq!(i8::quantize(0.49999997, 1.0), 0);
    assert_eq!(i8::quantize(200.0, 1.0), 127);
    assert_eq!(i8::quantize(-200.0, 1.0), -127);
}

/// Far from the origin (paper-size coordinates) the two lookup kernels still agree:
/// both take the fractional part of the level centre once.
#[test]
fn lookup_kernels_agree_at_large_coordinates() {
    let mut rng = Rng(20);
    let s = Shape { h: 60, w: 80, d: 4 };
    let n = s.pixels();
    let (e, f) = (rng.features(n * s.d), rng.features(n * s.d));
    let (mut data, _) = build::<f32>(s, &e, &f, Scales::Measure, Kernel::Simd, 32);
    let pyr = CorrPyramid::new(s, &mut data).unwrap();
    let coords: Vec<f32> = (0..2 * n)
        .map(|i| {
            if i % 2 == 0 {
                rng.range(-4.0, 84.0) as f32
            } else {
                rng.range(-4.0, 64.0) as f32
            }
        })
        .collect();
    let front = vec![1u8; n];
    let mut outs = vec![];
    for kernel in [Kernel::Scalar, Kernel::Simd] {
        let mut out = vec![0.0f32; n * CHANNELS];
        lookup_fused(
            kernel,
            &[ViewLookup {
                pyramid: &pyr,
                coords: &coords,
                front: &front,
            }],
            Fusion::Mean,
            &mut out,
        )
        .unwrap();
        outs.push(out);
    }
    let worst = outs[0]
        .iter()
        .zip(&outs[1])
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-6, "scalar and SIMD lookups differ by {worst}");
}

/// The patch sampler (the q8 engine's fast lookup) is bit-identical to the scalar
/// reference, for int8 and f32 pyramids, at random and border positions.
#[test]
fn patch_sampler_is_bit_identical_to_scalar() {
    use corrdepth_core::corr::{sample_patch, sample_scalar, Scales, CHANNELS};
    let shape = Shape { h: 6, w: 9, d: 8 };
    let n = shape.pixels();
    let mut seed = 7u64;
    let mut r = move || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    };
    let e: Vec<f32> = (0..n * shape.d).map(|_| r()).collect();
    let f: Vec<f32> = (0..n * shape.d).map(|_| r()).collect();
    let mut scratch = vec![0.0f32; corrdepth_core::corr::build_scratch_len(shape, 4)];
    let mut d8 = vec![0i8; CorrPyramid::<i8>::storage_len(shape)];
    let mut p8 = CorrPyramid::new(shape, &mut d8).unwrap();
    p8.build(&e, &f, Scales::Measure, Kernel::Scalar, &mut scratch)
        .unwrap();
    let mut d32 = vec![0.0f32; CorrPyramid::<f32>::storage_len(shape)];
    let mut p32 = CorrPyramid::new(shape, &mut d32).unwrap();
    p32.build(&e, &f, Scales::Measure, Kernel::Scalar, &mut scratch)
        .unwrap();
    let (mut a, mut b) = ([0.0f32; CHANNELS], [0.0f32; CHANNELS]);
    for i in 0..2000 {
        let p = i % n;
        let (x, y) = (r() * 14.0 + 4.0, r() * 10.0 + 3.0);
        sample_scalar(&p8, p, x, y, &mut a);
        sample_patch(&p8, p, x, y, &mut b);
        assert_eq!(a.map(f32::to_bits), b.map(f32::to_bits), "int8 at {x}, {y}");
        sample_scalar(&p32, p, x, y, &mut a);
        sample_patch(&p32, p, x, y, &mut b);
        assert_eq!(a.map(f32::to_bits), b.map(f32::to_bits), "f32 at {x}, {y}");
    }
}

/// A reference pixel past the pyramid samples zeros with every sampler (the
/// SIMD and patch samplers used to panic on the slice index; the scalar one
/// returned zeros), and the fused lookup of such a pixel is zero too.
#[test]
fn pixels_past_the_pyramid_sample_zeros_with_every_kernel() {
    use corrdepth_core::corr::{lookup_pixel, sample_patch, sample_scalar, sample_simd};
    let mut rng = Rng(21);
    let s = Shape { h: 4, w: 6, d: 4 };
    let n = s.pixels();
    let (e, f) = (rng.features(n * s.d), rng.features(n * s.d));
    let (mut data, _) = build::<f32>(s, &e, &f, Scales::Measure, Kernel::Scalar, 4);
    let pyr = CorrPyramid::new(s, &mut data).unwrap();
    for p in [n, n + 1, usize::MAX / 2] {
        for sampler in [
            sample_scalar::<f32>,
            sample_patch::<f32>,
            sample_simd::<f32>,
        ] {
            let mut out = [1.0f32; CHANNELS];
            sampler(&pyr, p, 2.0, 1.0, &mut out);
            assert!(out.iter().all(|v| *v == 0.0), "pixel {p}");
        }
    }
    let coords = vec![2.0f32; 2 * (n + 1)];
    let front = vec![1u8; n + 1];
    let views = [ViewLookup {
        pyramid: &pyr,
        coords: &coords,
        front: &front,
    }];
    for kernel in [Kernel::Scalar, Kernel::Simd] {
        let mut out = [1.0f32; CHANNELS];
        lookup_pixel(kernel, &views, Fusion::Mean, n, &mut out);
        assert!(out.iter().all(|v| *v == 0.0));
    }
}

/// An int8 pyramid (measured scales) of random features, and its scales.
fn int8_pyramid(rng: &mut Rng, s: Shape) -> (Vec<i8>, [f32; LEVELS]) {
    let n = s.pixels();
    let (e, f) = (rng.features(n * s.d), rng.features(n * s.d));
    build::<i8>(s, &e, &f, Scales::Measure, Kernel::Scalar, 4)
}

/// The integer lookup's two kernels give the same sums at every kind of position
/// (interior, borders, outside, far outside, non-finite) and for pixels past the
/// pyramid (nothing added).
#[test]
fn integer_lookup_kernels_are_bit_identical() {
    use corrdepth_core::corr::{accumulate_patch, accumulate_scalar};
    let mut rng = Rng(41);
    for s in [
        Shape { h: 6, w: 9, d: 8 },
        Shape { h: 16, w: 20, d: 4 },
        Shape { h: 1, w: 3, d: 2 },
    ] {
        let (mut data, scales) = int8_pyramid(&mut rng, s);
        let pyr = CorrPyramid::from_parts(s, &mut data, scales).unwrap();
        for p in 0..s.pixels() + 2 {
            for (x, y) in positions(&mut rng, s.h, s.w) {
                let (mut a, mut b) = ([3i32; CHANNELS], [3i32; CHANNELS]);
                accumulate_scalar(&pyr, p, x, y, &mut a);
                accumulate_patch(&pyr, p, x, y, &mut b);
                assert_eq!(a, b, "pixel {p} at ({x}, {y}) in {s:?}");
                if p >= s.pixels() {
                    assert!(
                        a.iter().all(|&v| v == 3),
                        "a pixel past the pyramid adds nothing"
                    );
                }
            }
        }
    }
}

/// The integer samples against the float lookup of the same int8 pyramid: each Q14
/// weight is within 2^-15 of the exact one, so `|S s_l / 2^14 - v| <= 4 * 127 *
/// 2^-15 s_l` (0.0155 steps), plus the float lookup's own rounding (four products
/// and three sums of terms <= 127 s_l: under 8 * 127 * 2^-24 s_l). And the weights
/// themselves: within half a Q14 step of the exact products (f64).
#[test]
fn integer_lookup_is_the_float_lookup_within_its_weight_rounding() {
    use corrdepth_core::corr::{accumulate_scalar, sample_scalar, weights_q14, WINDOW_LEN};
    let mut rng = Rng(43);
    for _ in 0..2000 {
        let (fx, fy) = (rng.f64() as f32, rng.f64() as f32);
        let w = weights_q14(fx, fy);
        let (fx, fy) = (fx as f64, fy as f64);
        let exact = [
            (1.0 - fx) * (1.0 - fy),
            fx * (1.0 - fy),
            (1.0 - fx) * fy,
            fx * fy,
        ];
        for (q, e) in w.iter().zip(exact) {
            assert!((*q as f64 - e * 16384.0).abs() <= 0.5 + 1e-3, "{q} vs {e}");
        }
    }
    let s = Shape { h: 16, w: 20, d: 8 };
    let (mut data, scales) = int8_pyramid(&mut rng, s);
    let pyr = CorrPyramid::from_parts(s, &mut data, scales).unwrap();
    let mut worst = 0.0f64;
    for p in 0..s.pixels() {
        for (x, y) in positions(&mut rng, s.h, s.w) {
            let mut sums = [0i32; CHANNELS];
            let mut float = [0.0f32; CHANNELS];
            accumulate_scalar(&pyr, p, x, y, &mut sums);
            sample_scalar(&pyr, p, x, y, &mut float);
            for (c, (&sum, &v)) in sums.iter().zip(&float).enumerate() {
                let step = scales[c / WINDOW_LEN] as f64;
                let got = sum as f64 * step / 16384.0;
                let bound = (4.0 * 127.0 / 32768.0 + 8.0 * 127.0 / 16777216.0) * step;
                let err = (got - v as f64).abs();
                assert!(
                    err <= bound,
                    "pixel {p} ({x}, {y}) channel {c}: {got} vs {v}"
                );
                worst = worst.max(err / step);
            }
        }
    }
    assert!(worst > 0.0, "the weights' rounding should show somewhere");
}

/// The rescale to int8 against the same quantity in f64: `round(sum * s_l / (k s_out
/// 2^14))`, saturated to +-127. The 31-bit multiplier is within 2^-31 relative of
/// the factor, so the two agree wherever the exact value is more than 1e-6 from a
/// rounding tie (and within one step there).
#[test]
fn integer_lookup_rescale_matches_f64() {
    use corrdepth_core::corr::{LookupRescale, WINDOW_LEN};
    let mut rng = Rng(47);
    let levels = [0.021f32, 0.013, 0.0072, 0.0051];
    let out_scale = 0.017f32;
    let table = LookupRescale::new(levels, out_scale, "test").unwrap();
    for k in 1..=4usize {
        let mut sums = [0i32; CHANNELS];
        for s in sums.iter_mut() {
            *s = rng.range(-(k as f64) * 127.0 * 16384.0, k as f64 * 127.0 * 16384.0) as i32;
        }
        sums[0] = 0;
        let mut out = [0i8; CHANNELS];
        table.apply(&sums, k, &mut out);
        for (c, (&sum, &o)) in sums.iter().zip(&out).enumerate() {
            let factor = levels[c / WINDOW_LEN] as f64 / (k as f64 * out_scale as f64 * 16384.0);
            let exact = sum as f64 * factor;
            let want = exact.round().clamp(-127.0, 127.0);
            let tie = (exact - exact.floor() - 0.5).abs() < 1e-6;
            if tie {
                assert!((o as f64 - want).abs() <= 1.0);
            } else {
                assert_eq!(o as f64, want, "k {k} channel {c}: sum {sum}");
            }
        }
    }
    let mut out = [5i8; CHANNELS];
    table.apply(&[1000; CHANNELS], 0, &mut out);
    assert!(out.iter().all(|&o| o == 0), "no view in front: zeros");
    assert!(LookupRescale::new(levels, 0.0, "test").is_err());
}
