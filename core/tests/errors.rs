//! Bad input gives a typed error, never a panic.
#![allow(clippy::needless_range_loop)] // the naive references index on purpose

use corrdepth_core::corr::{
    build_scratch_len, lookup_fused, stage_bytes, CorrPyramid, Fusion, Scales, Shape, ViewLookup,
    CHANNELS,
};
use corrdepth_core::geometry::{
    reproject, triangulate_map, triangulate_point, Cameras, Intrinsics, Pose, RelativePose,
    SourceView, TriangulationConfig,
};
use corrdepth_core::{Arena, Error, Kernel};

fn k() -> Intrinsics {
    Intrinsics::new(50.0, 50.0, 10.0, 8.0).unwrap()
}

fn view() -> SourceView {
    SourceView {
        k: k(),
        rel: RelativePose {
            r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            t: [0.1, 0.0, 0.0],
        },
    }
}

#[test]
fn intrinsics_zero_negative_nan() {
    for (fx, fy, cx, cy) in [
        (0.0, 1.0, 0.0, 0.0),
        (-1.0, 1.0, 0.0, 0.0),
        (f32::NAN, 1.0, 0.0, 0.0),
        (1.0, f32::INFINITY, 0.0, 0.0),
        (1.0, 1.0, f32::NAN, 0.0),
    ] {
        assert_eq!(
            Intrinsics::new(fx, fy, cx, cy),
            Err(Error::BadIntrinsics { view: 0 })
        );
    }
    let bad = Intrinsics {
        fx: 0.0,
        fy: 1.0,
        cx: 0.0,
        cy: 0.0,
    };
    assert_eq!(
        Cameras::new(k(), &Pose::IDENTITY, &[(bad, Pose::IDENTITY)]),
        Err(Error::BadIntrinsics { view: 1 })
    );
    let d = vec![1.0; 4];
    let (mut xy, mut f) = (vec![0.0; 8], vec![0; 4]);
    let nan_k = Intrinsics {
        fx: f32::NAN,
        ..k()
    };
    assert_eq!(
        reproject(Kernel::Simd, &d, 2, 2, &nan_k, &view(), &mut xy, &mut f),
        Err(Error::BadIntrinsics { view: 0 })
    );
    assert!(matches!(
        triangulate_point(
            1.0,
            1.0,
            &nan_k,
            &[view()],
            &[[1.0, 1.0]],
            &TriangulationConfig::default()
        ),
        Err(Error::BadIntrinsics { view: 0 })
    ));
}

#[test]
fn poses_non_finite_or_not_rigid() {
    let mut m = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    assert!(Pose::from_matrix(&m, 3).is_ok());
    m[1][3] = f32::NAN;
    assert_eq!(
        Pose::from_matrix(&m, 3),
        Err(Error::BadPose {
            view: 3,
            what: "non-finite entry"
        })
    );
    m[1][3] = f32::NEG_INFINITY; // ScanNet marks lost tracking with -inf
    assert!(matches!(
        Pose::from_matrix(&m, 3),
        Err(Error::BadPose { view: 3, .. })
    ));
    m[1][3] = 0.0;
    m[0][0] = 2.0;
    assert!(matches!(
        Pose::from_matrix(&m, 1),
        Err(Error::BadPose {
            what: "rotation is not orthonormal",
            ..
        })
    ));
    m[0][0] = -1.0; // a reflection
    assert!(matches!(
        Pose::from_matrix(&m, 1),
        Err(Error::BadPose {
            what: "rotation has determinant != +1",
            ..
        })
    ));
    m[0][0] = 1.0;
    m[3][0] = 1.0;
    assert!(matches!(
        Pose::from_matrix(&m, 1),
        Err(Error::BadPose { .. })
    ));
    let nan_pose = Pose {
        t: [0.0, f32::NAN, 0.0],
        ..Pose::IDENTITY
    };
    assert_eq!(
        Cameras::new(k(), &nan_pose, &[(k(), Pose::IDENTITY)]).unwrap_err(),
        Error::BadPose {
            view: 0,
            what: "non-finite entry"
        }
    );
    let mut v = view();
    v.rel.t[2] = f32::INFINITY;
    let (mut xy, mut f) = (vec![0.0; 2], vec![0; 1]);
    assert!(matches!(
        reproject(Kernel::Scalar, &[1.0], 1, 1, &k(), &v, &mut xy, &mut f),
        Err(Error::BadPose { .. })
    ));
    let (mut d, mut fl) = (vec![0.0; 1], vec![0; 1]);
    assert!(matches!(
        triangulate_map(
            Kernel::Simd,
            1,
            1,
            &k(),
            &[v],
            &[&[0.0, 0.0]],
            &TriangulationConfig::default(),
            &mut d,
            &mut fl
        ),
        Err(Error::BadPose { view: 1, .. })
    ));
}

#[test]
fn view_counts() {
    assert_eq!(
        Cameras::new(k(), &Pose::IDENTITY, &[]),
        Err(Error::ViewCount {
            got: 0,
            min: 1,
            max: 4
        })
    );
    let five = [(k(), Pose::IDENTITY); 5];
    assert_eq!(
        Cameras::new(k(), &Pose::IDENTITY, &five),
        Err(Error::ViewCount {
            got: 5,
            min: 1,
            max: 4
        })
    );
    assert!(matches!(
        triangulate_point(0.0, 0.0, &k(), &[], &[], &TriangulationConfig::default()),
        Err(Error::ViewCount { .. })
    ));
    let mut out = vec![0.0; CHANNELS];
    assert!(matches!(
        lookup_fused::<f32>(Kernel::Simd, &[], Fusion::Mean, &mut out),
        Err(Error::ViewCount { .. })
    ));
}

#[test]
fn wrong_buffer_sizes() {
    let (w, h) = (4, 3);
    let d = vec![1.0; w * h];
    let (mut xy, mut f) = (vec![0.0; 2 * w * h], vec![0; w * h]);
    assert_eq!(
        reproject(Kernel::Simd, &d[1..], w, h, &k(), &view(), &mut xy, &mut f),
        Err(Error::BufferSize {
            buffer: "depth",
            expected: 12,
            got: 11
        })
    );
    assert!(matches!(
        reproject(Kernel::Simd, &d, w, h, &k(), &view(), &mut xy[1..], &mut f),
        Err(Error::BufferSize {
            buffer: "out_xy",
            ..
        })
    ));
    assert!(matches!(
        reproject(
            Kernel::Simd,
            &d,
            usize::MAX,
            2,
            &k(),
            &view(),
            &mut xy,
            &mut f
        ),
        Err(Error::BadDimensions { .. })
    ));
    let (mut dd, mut fl) = (vec![0.0; w * h], vec![0; w * h]);
    assert!(matches!(
        triangulate_map(
            Kernel::Simd,
            w,
            h,
            &k(),
            &[view()],
            &[&xy[2..]],
            &TriangulationConfig::default(),
            &mut dd,
            &mut fl
        ),
        Err(Error::BufferSize {
            buffer: "matches[k]",
            ..
        })
    ));
    assert!(matches!(
        triangulate_map(
            Kernel::Simd,
            w,
            h,
            &k(),
            &[view()],
            &[&xy, &xy],
            &TriangulationConfig::default(),
            &mut dd,
            &mut fl
        ),
        Err(Error::BufferSize {
            buffer: "matches",
            ..
        })
    ));

    let s = Shape { h: 3, w: 4, d: 5 };
    let mut data = vec![0.0f32; CorrPyramid::<f32>::storage_len(s)];
    assert!(matches!(
        CorrPyramid::new(s, &mut data[1..]),
        Err(Error::BufferSize { .. })
    ));
    assert!(matches!(
        CorrPyramid::<f32>::new(Shape { h: 0, w: 4, d: 5 }, &mut []),
        Err(Error::BadDimensions { .. })
    ));
    assert!(matches!(
        CorrPyramid::<f32>::new(
            Shape {
                h: 1 << 20,
                w: 1 << 20,
                d: 5
            },
            &mut []
        ),
        Err(Error::BadDimensions { .. })
    ));
    let mut pyr = CorrPyramid::new(s, &mut data).unwrap();
    let e = vec![0.5; 60];
    let mut scratch = vec![0.0; build_scratch_len(s, 1)];
    assert!(matches!(
        pyr.build(&e[1..], &e, Scales::Measure, Kernel::Simd, &mut scratch),
        Err(Error::BufferSize {
            buffer: "ref_feat",
            ..
        })
    ));
    assert!(matches!(
        pyr.build(&e, &e, Scales::Measure, Kernel::Simd, &mut scratch[1..]),
        Err(Error::BufferSize {
            buffer: "build scratch",
            ..
        })
    ));
    let mut nan = e.clone();
    nan[7] = f32::NAN;
    assert!(matches!(
        pyr.build(&e, &nan, Scales::Measure, Kernel::Simd, &mut scratch),
        Err(Error::BadParameter { .. })
    ));
    let mut qdata = vec![0i8; CorrPyramid::<i8>::storage_len(s)];
    let mut q = CorrPyramid::new(s, &mut qdata).unwrap();
    assert!(matches!(
        q.build(
            &e,
            &e,
            Scales::Fixed([1.0, 0.0, 1.0, 1.0]),
            Kernel::Scalar,
            &mut scratch
        ),
        Err(Error::BadParameter { .. })
    ));
    pyr.build(&e, &e, Scales::Measure, Kernel::Simd, &mut scratch)
        .unwrap();
    let coords = vec![0.0; 2 * 12];
    let front = vec![1u8; 12];
    let mut out = vec![0.0; 12 * CHANNELS];
    let v = ViewLookup {
        pyramid: &pyr,
        coords: &coords[1..],
        front: &front,
    };
    assert!(matches!(
        lookup_fused(Kernel::Simd, &[v], Fusion::Mean, &mut out),
        Err(Error::BufferSize {
            buffer: "coords",
            ..
        })
    ));
    let v = ViewLookup {
        pyramid: &pyr,
        coords: &coords,
        front: &front,
    };
    assert!(matches!(
        lookup_fused(Kernel::Simd, &[v], Fusion::Mean, &mut out[1..]),
        Err(Error::BufferSize {
            buffer: "lookup out",
            ..
        })
    ));
}

#[test]
fn bad_triangulation_config() {
    let bad = TriangulationConfig {
        max_depth: 0.0,
        ..Default::default()
    };
    assert!(matches!(
        triangulate_point(1.0, 1.0, &k(), &[view()], &[[1.0, 1.0]], &bad),
        Err(Error::BadParameter { .. })
    ));
    let nan = TriangulationConfig {
        min_parallax: f32::NAN,
        ..Default::default()
    };
    assert!(matches!(
        triangulate_point(1.0, 1.0, &k(), &[view()], &[[1.0, 1.0]], &nan),
        Err(Error::BadParameter { .. })
    ));
}

/// The const-fn plan is exact: the stage fits an arena of exactly the planned
/// size, uses all of it, and one byte less is refused with the byte count needed.
#[test]
fn arena_plan_is_exact_and_too_small_is_an_error() {
    let s = Shape { h: 4, w: 5, d: 3 };
    let views = 2;
    let rows = 3;
    let plan = stage_bytes(s, views, rows, 1);
    let run = |buf: &mut [u8]| -> Result<usize, Error> {
        let mut arena = Arena::new(buf);
        let n = s.pixels();
        let mut pyrs = vec![];
        for _ in 0..views {
            pyrs.push(CorrPyramid::<i8>::alloc(&mut arena, s)?);
        }
        let scratch = arena.alloc::<f32>("scratch", build_scratch_len(s, rows))?;
        let e = vec![0.25f32; n * s.d];
        for p in pyrs.iter_mut() {
            p.build(&e, &e, Scales::Measure, Kernel::Simd, scratch)?;
        }
        let mut coords = vec![];
        let mut fronts = vec![];
        for _ in 0..views {
            coords.push(arena.alloc::<f32>("coords", 2 * n)?);
            fronts.push(arena.alloc::<u8>("front", n)?);
        }
        let out = arena.alloc::<f32>("lookup out", n * CHANNELS)?;
        let vl: Vec<ViewLookup<i8>> = (0..views)
            .map(|v| ViewLookup {
                pyramid: &pyrs[v],
                coords: &coords[v][..],
                front: &fronts[v][..],
            })
            .collect();
        lookup_fused(Kernel::Simd, &vl, Fusion::Mean, out)?;
        Ok(arena.used())
    };
    // An aligned buffer of exactly `plan` bytes.
    // (A 16-byte aligned element type: u128 is only 8-aligned on 32-bit Arm.)
    #[derive(Clone, Copy)]
    #[repr(C, align(16))]
    struct Block([u8; 16]);
    let mut backing = vec![Block([0; 16]); plan / 16 + 1];
    let bytes: &mut [u8] =
        unsafe { std::slice::from_raw_parts_mut(backing.as_mut_ptr().cast(), plan) };
    assert_eq!(run(bytes), Ok(plan));
    // Any alignment works with Arena::required_len.
    let mut unaligned = vec![0u8; Arena::required_len(plan) + 1];
    assert_eq!(run(&mut unaligned[1..]), Ok(plan));
    let bytes: &mut [u8] =
        unsafe { std::slice::from_raw_parts_mut(backing.as_mut_ptr().cast(), plan - 1) };
    match run(bytes) {
        Err(Error::ArenaTooSmall {
            buffer,
            needed,
            available,
        }) => {
            assert_eq!(buffer, "lookup out");
            assert_eq!(available, plan - 1);
            assert_eq!(needed, plan);
        }
        other => panic!("expected ArenaTooSmall, got {other:?}"),
    }
}

#[test]
fn errors_display_what_is_wrong() {
    let e = Error::ArenaTooSmall {
        buffer: "pyramid storage",
        needed: 1000,
        available: 10,
    };
    assert_eq!(
        e.to_string(),
        "arena too small for `pyramid storage`: needs 1000 bytes, has 10"
    );
    let e = Error::BufferSize {
        buffer: "depth",
        expected: 4,
        got: 3,
    };
    assert_eq!(
        e.to_string(),
        "buffer `depth` has 3 elements, the call needs 4"
    );
}

mod no_panic {
    //! Arbitrary sizes and values thrown at the public API: every call returns
    //! (Ok or a typed error) and never panics.
    use super::*;
    use proptest::prelude::{any, prop_oneof, proptest, Just, ProptestConfig, Strategy};

    fn float() -> impl Strategy<Value = f32> {
        prop_oneof![
            -1e3f32..1e3,
            Just(0.0),
            Just(-0.0),
            Just(f32::NAN),
            Just(f32::INFINITY),
            Just(f32::NEG_INFINITY),
            Just(1e38),
            Just(-1e-40),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn public_api_never_panics(w in 0usize..9, h in 0usize..9, d in 0usize..5, dw in 0usize..3,
                                   fx in float(), cx in float(), t in float(), r in float(), val in float(),
                                   views in 0usize..6, seed in any::<u64>()) {
            let n = (w * h).saturating_sub(dw) + dw / 2; // sometimes right, often wrong
            let k_bad = Intrinsics { fx, fy: fx.abs(), cx, cy: cx };
            let rel = RelativePose { r: [[1.0, r, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], t: [t, 0.0, 0.1] };
            let v = SourceView { k: k_bad, rel };
            let depth = vec![val; n];
            let (mut xy, mut fr) = (vec![0.0; 2 * n], vec![0u8; n]);
            let _ = reproject(Kernel::Simd, &depth, w, h, &k_bad, &v, &mut xy, &mut fr);
            let _ = reproject(Kernel::Scalar, &depth, w, h, &k(), &v, &mut xy, &mut fr);
            let vs = vec![v; views];
            let ms: Vec<&[f32]> = (0..views).map(|_| &xy[..]).collect();
            let (mut od, mut of) = (vec![0.0; n], vec![0u8; n]);
            let _ = triangulate_map(Kernel::Simd, w, h, &k(), &vs, &ms, &TriangulationConfig::default(), &mut od, &mut of);
            let _ = triangulate_map(Kernel::Scalar, w, h, &k_bad, &vs, &ms, &TriangulationConfig::default(), &mut od, &mut of);
            let pts = vec![[val, val]; views];
            let _ = triangulate_point(val, 1.0, &k(), &vs, &pts, &TriangulationConfig::default());
            let pose = Pose { r: [[1.0, 0.0, 0.0], [0.0, 1.0, r], [0.0, 0.0, 1.0]], t: [t, val, 0.0] };
            let srcs = vec![(k_bad, pose); views];
            let _ = Cameras::new(k(), &pose, &srcs);

            let s = Shape { h, w, d };
            let mut data = vec![0.0f32; CorrPyramid::<f32>::storage_len(s).saturating_sub(dw)];
            let feats = vec![val; (w * h * d).saturating_sub(dw)];
            let mut scratch = vec![0.0f32; build_scratch_len(s, 1 + (seed % 4) as usize).saturating_sub(dw * 3)];
            if let Ok(mut p) = CorrPyramid::new(s, &mut data) {
                let _ = p.build(&feats, &feats, Scales::Fixed([val; 4]), Kernel::Simd, &mut scratch);
                let coords = vec![val; (2 * w * h).saturating_sub(dw)];
                let front = vec![1u8; w * h];
                let mut out = vec![0.0; (w * h * CHANNELS).saturating_sub(dw)];
                let lv: Vec<ViewLookup<f32>> = (0..views).map(|_| ViewLookup { pyramid: &p, coords: &coords, front: &front }).collect();
                let _ = lookup_fused(Kernel::Simd, &lv, Fusion::Max, &mut out);
                let _ = lookup_fused(Kernel::Scalar, &lv, Fusion::Mean, &mut out);
            }
            let mut buf = vec![0u8; (seed % 512) as usize];
            let mut arena = Arena::new(&mut buf);
            let _ = CorrPyramid::<i8>::alloc(&mut arena, s);
            let _ = arena.alloc::<f32>("x", (seed % 1000) as usize);
        }
    }
}

#[test]
fn zero_sized_maps_and_overflowing_features_are_errors() {
    let (mut xy, mut f) = (vec![], vec![]);
    assert!(matches!(
        reproject(
            Kernel::Simd,
            &[],
            0,
            usize::MAX,
            &k(),
            &view(),
            &mut xy,
            &mut f
        ),
        Err(Error::BadDimensions { .. })
    ));
    let (mut d, mut fl) = (vec![], vec![]);
    assert!(matches!(
        triangulate_map(
            Kernel::Scalar,
            usize::MAX,
            0,
            &k(),
            &[view()],
            &[&[]],
            &TriangulationConfig::default(),
            &mut d,
            &mut fl
        ),
        Err(Error::BadDimensions { .. })
    ));
    // Finite features whose products overflow f32.
    let s = Shape { h: 2, w: 2, d: 1 };
    let mut data = vec![0i8; CorrPyramid::<i8>::storage_len(s)];
    let mut p = CorrPyramid::new(s, &mut data).unwrap();
    let big = vec![1e20f32; 4];
    let mut scratch = vec![0.0; build_scratch_len(s, 4)];
    assert!(matches!(
        p.build(&big, &big, Scales::Measure, Kernel::Simd, &mut scratch),
        Err(Error::BadParameter { .. })
    ));
    assert!(matches!(
        p.build(&big, &big, Scales::Measure, Kernel::Scalar, &mut scratch),
        Err(Error::BadParameter { .. })
    ));
    // Correlations that f32 holds but f16 rounds to infinity: d = 1, so c = e^2.
    // 255^2 = 65025 is stored (finite); 256^2 = 65536 >= 65520 is refused, with
    // both kernels, where the f16 pyramid used to store inf and return Ok.
    let mut hdata = vec![half::f16::ZERO; CorrPyramid::<half::f16>::storage_len(s)];
    let mut hp = CorrPyramid::new(s, &mut hdata).unwrap();
    for kernel in [Kernel::Scalar, Kernel::Simd] {
        let fits = vec![255.0f32; 4];
        hp.build(&fits, &fits, Scales::Measure, kernel, &mut scratch)
            .unwrap();
        let over = vec![256.0f32; 4];
        match hp.build(&over, &over, Scales::Measure, kernel, &mut scratch) {
            Err(Error::BadParameter { what }) => assert!(what.contains("f16"), "{what}"),
            other => panic!("{kernel:?}: {other:?}"),
        }
    }
    // An infinite max_depth is refused (it would let inf through as a depth).
    let cfg = TriangulationConfig {
        max_depth: f32::INFINITY,
        ..Default::default()
    };
    assert!(matches!(
        triangulate_point(1.0, 1.0, &k(), &[view()], &[[1.0, 1.0]], &cfg),
        Err(Error::BadParameter { .. })
    ));
}
