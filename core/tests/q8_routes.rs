//! Every route of the q8 convolution, each run by name (`conv_q8_route`), equals
//! the scalar reference bit for bit, for int8, int16 and f32 outputs: one
//! proptest per route from one macro, with shapes, inputs and scratch drawn so
//! that the route takes them. A route this build lacks (x86-64's on Arm, ...)
//! must say so (`Ok(false)`) instead of running; a route it has must run on
//! every int8 case drawn for it, so no test passes by never reaching its route.

mod common;

use corrdepth_core::nn::conv::{
    conv_q8_band_len, conv_q8_route, conv_q8_scratch_len, conv_q8_strip_len, conv_q8_wide_len,
    Q8Route,
};
use corrdepth_core::nn::quant::Requant;
use corrdepth_core::nn::{ConvShape, Part, QOut};
use corrdepth_core::Kernel;
use proptest::prelude::*;

/// Whether this build has `route` (see `Q8Route`).
fn built(route: Q8Route) -> bool {
    let avx2 = cfg!(all(target_arch = "x86_64", target_feature = "avx2"));
    match route {
        Q8Route::Scalar | Q8Route::Direct | Q8Route::PortableBlocks | Q8Route::Blocks => true,
        Q8Route::UnsignedBlocks | Q8Route::Lanes | Q8Route::Strip => avx2,
    }
}

/// What a route's cases are drawn to fit.
#[derive(Clone, Copy)]
enum Fit {
    /// Any shape and input (the block routes).
    Any,
    /// One or two output channels, one input part.
    Direct,
    /// Inputs all `>= 0`.
    Unsigned,
    /// 4-24 output channels, 32-bit rescales.
    Lanes,
    /// Maps of 64 output pixels or more at 3x3, 32-bit rescales, the strip's
    /// scratch.
    Strip,
}

/// One drawn convolution.
#[derive(Debug, Clone)]
struct Case {
    s: ConvShape,
    sizes: Vec<usize>,
    seed: u64,
    unsigned: bool,
    high: bool,
    /// Scratch beyond the columns and the band.
    room: usize,
}

fn case(fit: Fit) -> impl Strategy<Value = Case> {
    let kernels = [(1, 1), (3, 3), (5, 5), (1, 5), (5, 1)];
    (
        0usize..5,
        1usize..3,
        (1usize..13, 1usize..24),
        (1usize..90, 1usize..50),
        1usize..4,
        any::<u64>(),
        (any::<bool>(), any::<bool>(), 0usize..3),
    )
        .prop_map(
            move |(k, stride, (h, w), (cin, cout), np, seed, (unsigned, high, room))| {
                let (mut kh, mut kw) = kernels[k];
                let (mut h, mut w, mut stride, mut cout, mut np) = (h, w, stride, cout, np);
                let (mut unsigned, mut high) = (unsigned, high);
                match fit {
                    Fit::Any => {}
                    Fit::Direct => (cout, np) = (1 + cout % 2, 1),
                    Fit::Unsigned => unsigned = true,
                    Fit::Lanes => (cout, high) = (4 + cout % 21, true),
                    Fit::Strip => {
                        (kh, kw, stride, high) = (3, 3, 1, true);
                        (h, w) = (8 + h % 5, 8 + w % 16);
                    }
                }
                let s = ConvShape {
                    h,
                    w,
                    cin,
                    cout,
                    kh,
                    kw,
                    stride,
                };
                let parts = np.clamp(1, cin.min(3));
                let mut sizes = vec![cin / parts; parts];
                sizes[0] += cin % parts;
                Case {
                    s,
                    sizes,
                    seed,
                    unsigned,
                    high,
                    room: match fit {
                        Fit::Strip => conv_q8_strip_len(&s) + 8192 * room,
                        Fit::Lanes => 65536,
                        _ => [0, conv_q8_wide_len(&s), 65536][room],
                    },
                }
            },
        )
}

/// The drawn case's data, run on `route` and on the scalar reference for each
/// output form: the route's outputs equal the scalar ones, and it ran on the
/// int8 outputs exactly when this build has it and the fit says it must take it.
fn check(route: Q8Route, fit: Fit, c: &Case) -> Result<(), TestCaseError> {
    let s = &c.s;
    let mut rng = common::Rng(c.seed);
    let mut q = move || (rng.range(-1.0, 1.0) * 127.0).round() as i8;
    let x = |v: i8| if c.unsigned { v.saturating_abs() } else { v };
    let data: Vec<Vec<i8>> = c
        .sizes
        .iter()
        .map(|&n| (0..s.h * s.w * n).map(|_| x(q())).collect())
        .collect();
    let parts: Vec<Part<i8>> = data
        .iter()
        .zip(&c.sizes)
        .map(|(d, &n)| Part { data: d, c: n })
        .collect();
    let wt: Vec<i8> = (0..s.weight_len())
        .map(|i| if c.unsigned && i % 5 == 0 { -128 } else { q() })
        .collect();
    let b: Vec<i32> = (0..s.cout).map(|i| (i as i32 - 3) * 1000).collect();
    let factor = |i: usize| {
        if i == 1 && !c.high {
            0.3
        } else {
            1.0 / (50.0 + 37.0 * i as f64)
        }
    };
    let rq: Vec<Requant> = (0..s.cout)
        .map(|i| Requant::from_scale(factor(i)).unwrap())
        .collect();
    let sc: Vec<f32> = (0..s.cout).map(|i| 0.01 * (i + 1) as f32).collect();
    let band = if parts.len() > 1 {
        conv_q8_band_len(s).next_multiple_of(2)
    } else {
        0
    };
    let mut scratch = vec![0i16; conv_q8_scratch_len(s) + band + c.room];
    let n = s.out_h() * s.out_w() * s.cout;
    let dot = common::simd_kernels().into_iter().find_map(|k| match k {
        Kernel::SimdDot(d) => Some(d),
        _ => None,
    });
    let mut run = |route, out: QOut<'_>| {
        conv_q8_route(route, dot, s, &parts, &wt, &b, &rq, out, &mut scratch)
    };
    let (mut want, mut got) = (vec![0i8; n], vec![0i8; n]);
    let scalar = run(
        Q8Route::Scalar,
        QOut::I8 {
            out: &mut want,
            relu: true,
        },
    );
    prop_assert!(scalar.unwrap());
    let ran = run(
        route,
        QOut::I8 {
            out: &mut got,
            relu: true,
        },
    )
    .unwrap();
    let must = built(route) && takes(fit, s, parts.len());
    prop_assert_eq!(ran, must, "{:?} ran {} on {:?}", route, ran, s);
    if ran {
        prop_assert_eq!(&want, &got, "{:?} int8", route);
    }
    let (mut want, mut got) = (vec![0i16; n], vec![0i16; n]);
    run(Q8Route::Scalar, QOut::I16 { out: &mut want }).unwrap();
    if run(route, QOut::I16 { out: &mut got }).unwrap() {
        prop_assert_eq!(&want, &got, "{:?} int16", route);
    }
    let (mut want, mut got) = (vec![0.5f32; n], vec![0.5f32; n]);
    run(
        Q8Route::Scalar,
        QOut::F32 {
            out: &mut want,
            scale: &sc,
            add: true,
        },
    )
    .unwrap();
    if run(
        route,
        QOut::F32 {
            out: &mut got,
            scale: &sc,
            add: true,
        },
    )
    .unwrap()
    {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        prop_assert_eq!(bits(&want), bits(&got), "{:?} f32", route);
    }
    Ok(())
}

/// Whether a route drawn for `fit` must take the int8 case of shape `s` with
/// `parts` input parts (on a build that has the route): the strip only where
/// its scratch size says the shape goes through it, the lanes where a
/// multi-part input has a band.
fn takes(fit: Fit, s: &ConvShape, parts: usize) -> bool {
    match fit {
        Fit::Strip => conv_q8_strip_len(s) > 0,
        Fit::Lanes => parts == 1 || conv_q8_band_len(s) > 0,
        Fit::Any | Fit::Direct | Fit::Unsigned => true,
    }
}

/// One proptest per route: `name: route, fit;`.
macro_rules! q8_route_tests {
    ($($name:ident: $route:expr, $fit:expr;)*) => {
        proptest! {
            #![proptest_config(ProptestConfig::with_cases(64))]
            $(
                #[test]
                fn $name(c in case($fit)) {
                    check($route, $fit, &c)?;
                }
            )*
        }
    };
}

q8_route_tests! {
    direct: Q8Route::Direct, Fit::Direct;
    portable_blocks: Q8Route::PortableBlocks, Fit::Any;
    blocks: Q8Route::Blocks, Fit::Any;
    unsigned_blocks: Q8Route::UnsignedBlocks, Fit::Unsigned;
    lanes: Q8Route::Lanes, Fit::Lanes;
    strip: Q8Route::Strip, Fit::Strip;
}
