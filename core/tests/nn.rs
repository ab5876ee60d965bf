//! The network kernels: every SIMD kernel against its scalar reference (q8
//! bit-exactly, float to a stated bound), and the scalar references against naive
//! formulas.

mod common;

use corrdepth_core::corr::{build_q8_scratch_len, CorrPyramid, Shape, LEVELS};
use corrdepth_core::nn::conv::{
    conv_q8_band_len, conv_q8_scratch_len, conv_q8_strip_len, conv_q8_wide_len, conv_scratch_len,
};
use corrdepth_core::nn::quant::Requant;
use corrdepth_core::nn::{conv_float, conv_q8, ConvShape, Part, QOut};
use corrdepth_core::{Error, Kernel};
use half::f16;
use proptest::prelude::*;

const KERNELS: [(usize, usize); 5] = [(1, 1), (3, 3), (7, 7), (1, 5), (5, 1)];

fn lcg(seed: u64) -> impl FnMut() -> f32 {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

fn shape(k: usize, stride: usize, h: usize, w: usize, cin: usize, cout: usize) -> ConvShape {
    let (kh, kw) = KERNELS[k];
    ConvShape {
        h,
        w,
        cin,
        cout,
        kh,
        kw,
        stride,
    }
}

/// Splits `cin` channels into 1..=3 parts.
fn split(cin: usize, parts: usize) -> Vec<usize> {
    let parts = parts.clamp(1, cin.min(3));
    let mut v = vec![cin / parts; parts];
    v[0] += cin % parts;
    v
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Float: SIMD within 1e-5 x (sum of |w x|) + 1e-6 of the scalar kernel (the
    /// summation order differs), for f32 and f16 storage; the scalar kernel equals
    /// a naive zero-padded convolution to the same bound.
    #[test]
    fn float_conv_simd_matches_scalar(k in 0usize..5, stride in 1usize..3, h in 1usize..9, w in 1usize..9,
                                      cin in 1usize..40, cout in 1usize..11, np in 1usize..4, seed: u64, relu: bool) {
        let s = shape(k, stride, h, w, cin, cout);
        prop_assume!(h + 2 * (s.kh / 2) >= s.kh && w + 2 * (s.kw / 2) >= s.kw);
        let mut r = lcg(seed);
        let sizes = split(cin, np);
        let data: Vec<Vec<f32>> = sizes.iter().map(|&c| (0..h * w * c).map(|_| r()).collect()).collect();
        let wt: Vec<f32> = (0..s.weight_len()).map(|_| r()).collect();
        let b: Vec<f32> = (0..cout).map(|_| r()).collect();
        let parts: Vec<Part<f32>> = data.iter().zip(&sizes).map(|(d, &c)| Part { data: d, c }).collect();
        let n = s.out_h() * s.out_w() * cout;
        let mut scratch = vec![0.0f32; conv_scratch_len(&s)];
        let mut a = vec![0.0f32; n];
        let mut bb = vec![0.0f32; n];
        conv_float(Kernel::Scalar, &s, &parts, &wt, &b, relu, &mut a, &mut scratch).unwrap();
        conv_float(Kernel::Simd, &s, &parts, &wt, &b, relu, &mut bb, &mut scratch).unwrap();
        // Naive reference over the concatenated input.
        let cat = |y: isize, x: isize, c: usize| -> f32 {
            if y < 0 || x < 0 || y >= h as isize || x >= w as isize { return 0.0; }
            let mut c = c;
            for (d, &pc) in data.iter().zip(&sizes) {
                if c < pc { return d[(y as usize * w + x as usize) * pc + c]; }
                c -= pc;
            }
            0.0
        };
        for oy in 0..s.out_h() {
            for ox in 0..s.out_w() {
                for co in 0..cout {
                    let mut acc = b[co] as f64;
                    let mut mag = b[co].abs() as f64;
                    for ky in 0..s.kh {
                        for kx in 0..s.kw {
                            for c in 0..cin {
                                let v = cat((oy * stride + ky) as isize - (s.kh / 2) as isize, (ox * stride + kx) as isize - (s.kw / 2) as isize, c);
                                let wv = wt[((co * s.kh + ky) * s.kw + kx) * cin + c];
                                acc += (v * wv) as f64;
                                mag += (v * wv).abs() as f64;
                            }
                        }
                    }
                    let want = if relu { acc.max(0.0) } else { acc };
                    let i = (oy * s.out_w() + ox) * cout + co;
                    let tol = 1e-5 * mag + 1e-6;
                    prop_assert!((a[i] as f64 - want).abs() <= tol, "scalar {} vs naive {want}", a[i]);
                    prop_assert!((bb[i] as f64 - a[i] as f64).abs() <= tol, "simd {} vs scalar {}", bb[i], a[i]);
                }
            }
        }
        // f16 storage: the same comparison between its two kernels.
        let d16: Vec<Vec<f16>> = data.iter().map(|v| v.iter().map(|&x| f16::from_f32(x)).collect()).collect();
        let w16: Vec<f16> = wt.iter().map(|&x| f16::from_f32(x)).collect();
        let b16: Vec<f16> = b.iter().map(|&x| f16::from_f32(x)).collect();
        let p16: Vec<Part<f16>> = d16.iter().zip(&sizes).map(|(d, &c)| Part { data: d, c }).collect();
        let mut a16 = vec![f16::ZERO; n];
        let mut b16o = vec![f16::ZERO; n];
        conv_float(Kernel::Scalar, &s, &p16, &w16, &b16, relu, &mut a16, &mut scratch).unwrap();
        conv_float(Kernel::Simd, &s, &p16, &w16, &b16, relu, &mut b16o, &mut scratch).unwrap();
        for (x, y) in a16.iter().zip(&b16o) {
            // One f16 rounding step of the result apart at most (plus the f32 order).
            let tol = (x.to_f32().abs() * 2e-3).max(1e-3);
            prop_assert!((x.to_f32() - y.to_f32()).abs() <= tol, "f16 simd {y} vs scalar {x}");
        }
    }

    /// q8: the SIMD kernel (pmaddwd / NEON here, SMLAD on Cortex-M) equals the
    /// scalar kernel bit for bit, for int8, int16 and f32 outputs. Widths up to
    /// 23 cover inputs of several parts gathered through the row band over one,
    /// two and three tiles of 8 columns (and a partial last tile), and past 64
    /// channels (96 on x86-64) the part-by-part gather. `room` 1 gives the scratch
    /// room for the weights widened once (`conv_q8_wide_len`; the 32-bit Arm
    /// kernel's other dot product) and, for 4-24 output channels, for the x86-64
    /// channel-lane kernel's rearranged weights (which also needs `high`). `room`
    /// 2 and 3 add the x86-64 strip's scratch (`conv_q8_strip_len`, maps of 64
    /// output pixels or more): at 2 exactly (where it is more than the columns'),
    /// so strips of 8 output pixels (several strips per row past 8 columns, a
    /// partial last one), at 3 with 8,192 more, so one strip of 16 or 32 for the
    /// whole row. Past 24 output channels the strip runs in passes.
    #[test]
    fn q8_conv_simd_is_bit_exact(k in 0usize..5, stride in 1usize..3, h in 1usize..13, w in 1usize..24,
                                 cin in 1usize..90, cout in 1usize..50, np in 1usize..4, seed: u64, relu: bool,
                                 room in 0usize..4, unsigned: bool, high: bool) {
        let s = shape(k, stride, h, w, cin, cout);
        prop_assume!(h + 2 * (s.kh / 2) >= s.kh && w + 2 * (s.kw / 2) >= s.kw);
        let mut r = lcg(seed);
        let mut q = move || (r() * 127.0).round() as i8;
        let sizes = split(cin, np);
        // `unsigned`: every input >= 0 (the x86-64 unsigned-by-signed block), with
        // weights of -128 among them (its int16 pair sums at their widest).
        let x = |v: i8| if unsigned { v.saturating_abs() } else { v };
        let data: Vec<Vec<i8>> = sizes.iter().map(|&c| (0..h * w * c).map(|_| x(q())).collect()).collect();
        let wt: Vec<i8> = (0..s.weight_len()).map(|i| if unsigned && i % 5 == 0 { -128 } else { q() }).collect();
        let b: Vec<i32> = (0..cout).map(|i| (i as i32 - 3) * 1000).collect();
        // Unless `high`, channel 1's factor needs a shift below 33: the rescale's
        // 64-bit branch (the others take the 32-bit `HighWord` form, and with
        // `high` all do: the x86-64 channel-lane kernel takes only those).
        let factor = |i: usize| if i == 1 && !high { 0.3 } else { 1.0 / (50.0 + 37.0 * i as f64) };
        let rq: Vec<Requant> = (0..cout).map(|i| Requant::from_scale(factor(i)).unwrap()).collect();
        prop_assert_eq!(rq.iter().filter(|r| r.high_word().is_none()).count(), usize::from(cout > 1 && !high));
        let sc: Vec<f32> = (0..cout).map(|i| 0.01 * (i + 1) as f32).collect();
        let parts: Vec<Part<i8>> = data.iter().zip(&sizes).map(|(d, &c)| Part { data: d, c }).collect();
        let n = s.out_h() * s.out_w() * cout;
        let band = if parts.len() > 1 { conv_q8_band_len(&s) } else { 0 };
        let extra = match room {
            1 => band.next_multiple_of(2) + conv_q8_wide_len(&s),
            2 => band.max(conv_q8_strip_len(&s).saturating_sub(conv_q8_scratch_len(&s))),
            3 => band.max(conv_q8_strip_len(&s)) + 8192,
            _ => band,
        };
        let mut scratch = vec![0i16; conv_q8_scratch_len(&s) + extra];
        // The x86-64 strip needs no band: it may fit where the band does not.
        let strip = conv_q8_strip_len(&s);
        let strip_fits = strip > 0 && strip <= conv_q8_scratch_len(&s) && rq.iter().all(|r| r.high_word().is_some());
        if band > 0 && !strip_fits {
            // Without room for the band, several parts are a typed error.
            let short = &mut scratch[..conv_q8_scratch_len(&s)];
            let e = conv_q8(Kernel::Simd, &s, &parts, &wt, &b, &rq, QOut::I16 { out: &mut vec![0i16; n] }, short);
            prop_assert!(matches!(e, Err(Error::BufferSize { buffer: "conv scratch", .. })), "{e:?}");
        }
        for k in common::simd_kernels() {
            let (mut a, mut bb) = (vec![0i8; n], vec![0i8; n]);
            conv_q8(Kernel::Scalar, &s, &parts, &wt, &b, &rq, QOut::I8 { out: &mut a, relu }, &mut scratch).unwrap();
            conv_q8(k, &s, &parts, &wt, &b, &rq, QOut::I8 { out: &mut bb, relu }, &mut scratch).unwrap();
            prop_assert_eq!(&a, &bb, "{:?}", k);
            let (mut a, mut bb) = (vec![0i16; n], vec![0i16; n]);
            conv_q8(Kernel::Scalar, &s, &parts, &wt, &b, &rq, QOut::I16 { out: &mut a }, &mut scratch).unwrap();
            conv_q8(k, &s, &parts, &wt, &b, &rq, QOut::I16 { out: &mut bb }, &mut scratch).unwrap();
            prop_assert_eq!(&a, &bb, "{:?}", k);
            let (mut a, mut bb) = (vec![0.5f32; n], vec![0.5f32; n]);
            conv_q8(Kernel::Scalar, &s, &parts, &wt, &b, &[], QOut::F32 { out: &mut a, scale: &sc, add: true }, &mut scratch).unwrap();
            conv_q8(k, &s, &parts, &wt, &b, &[], QOut::F32 { out: &mut bb, scale: &sc, add: true }, &mut scratch).unwrap();
            prop_assert_eq!(a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), bb.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), "{:?}", k);
        }
    }

    /// The int8 pyramid: both kernels bit-identical; level 0 is the requantized
    /// exact dot product.
    #[test]
    fn q8_pyramid_kernels_agree(h in 1usize..7, w in 1usize..9, d in 1usize..70, seed: u64) {
        let shape = Shape { h, w, d };
        let n = h * w;
        let mut r = lcg(seed);
        let mut q = move || (r() * 127.0).round() as i8;
        let e: Vec<i8> = (0..n * d).map(|_| q()).collect();
        let f: Vec<i8> = (0..n * d).map(|_| q()).collect();
        let rq: [Requant; LEVELS] = core::array::from_fn(|l| Requant::from_scale(1.0 / (500.0 * (l + 1) as f64)).unwrap());
        let scales = [0.1f32, 0.2, 0.3, 0.4];
        let mut row = vec![0i32; build_q8_scratch_len(shape)];
        let len = CorrPyramid::<i8>::storage_len(shape);
        let (mut da, mut db) = (vec![0i8; len], vec![0i8; len]);
        let mut pa = CorrPyramid::new(shape, &mut da).unwrap();
        pa.build_q8(Kernel::Scalar, &e, &f, &rq, scales, &mut row).unwrap();
        for k in common::simd_kernels() {
            let mut pb = CorrPyramid::new(shape, &mut db).unwrap();
            pb.build_q8(k, &e, &f, &rq, scales, &mut row).unwrap();
            prop_assert_eq!(pa.data(), pb.data(), "{:?}", k);
        }
        for p in 0..n {
            for qq in 0..n {
                let acc: i32 = (0..d).map(|c| e[p * d + c] as i32 * f[qq * d + c] as i32).sum();
                let want = rq[0].to_i8(acc, -127) as f32 * scales[0];
                prop_assert_eq!(pa.value(p, 0, (qq % w) as isize, (qq / w) as isize), want);
            }
        }
    }
}

/// The strip's scratch size is a size, never a panic: 0 for a stride of 0 and for
/// empty maps (its output size divides by the stride), and for even kernels.
#[test]
fn q8_strip_len_of_degenerate_shapes_is_zero() {
    let base = shape(1, 1, 16, 16, 8, 8);
    for s in [
        ConvShape { stride: 0, ..base },
        ConvShape { h: 0, ..base },
        ConvShape { w: 0, ..base },
        ConvShape { cin: 0, ..base },
        ConvShape {
            kh: 2,
            kw: 2,
            ..base
        },
    ] {
        assert_eq!(conv_q8_strip_len(&s), 0, "{s:?}");
    }
    // The same shape with a stride of 1 goes through the strip on x86-64.
    let expected = cfg!(all(target_arch = "x86_64", target_feature = "avx2"));
    assert_eq!(conv_q8_strip_len(&base) > 0, expected);
}

/// One-part inputs gathered by kernel rows on Cortex-M: rows of whole quads
/// (`kw * cin` a multiple of 4: the encoders' 12- and 20-channel layers; at
/// stride 1, blocks of four pixels inside the columns are gathered together) and the
/// 3x3 three-channel stems (their fields assembled word by word), at strides 1 and
/// 2, with rows and columns at every border: the SIMD kernel equals the scalar one
/// bit for bit.
#[test]
fn q8_conv_one_part_rows_are_bit_exact() {
    for (cin, cout, stride, h, w) in [
        (4, 3, 1, 5, 9),
        (12, 12, 1, 6, 7),
        (8, 6, 1, 4, 13),
        (12, 5, 1, 3, 14),
        (8, 5, 2, 7, 10),
        (20, 6, 2, 4, 4),
        (3, 12, 2, 9, 12),
        (3, 5, 1, 6, 7),
    ] {
        for unsigned in [false, true] {
            one_part_rows(cin, cout, stride, h, w, unsigned);
        }
    }
}

/// One shape of [`q8_conv_one_part_rows_are_bit_exact`]; `unsigned`: inputs
/// `>= 0` (the x86-64 unsigned-by-signed block).
fn one_part_rows(cin: usize, cout: usize, stride: usize, h: usize, w: usize, unsigned: bool) {
    {
        let s = shape(1, stride, h, w, cin, cout);
        let mut r = lcg((cin * 31 + h) as u64);
        let mut q = move || (r() * 127.0).round() as i8;
        let x: Vec<i8> = (0..h * w * cin)
            .map(|_| if unsigned { q().saturating_abs() } else { q() })
            .collect();
        let wt: Vec<i8> = (0..s.weight_len()).map(|_| q()).collect();
        let b: Vec<i32> = (0..cout).map(|i| i as i32 * 300 - 700).collect();
        let rq: Vec<Requant> = (0..cout)
            .map(|i| Requant::from_scale(1.0 / (40.0 + 9.0 * i as f64)).unwrap())
            .collect();
        let parts = [Part {
            data: &x[..],
            c: cin,
        }];
        let n = s.out_h() * s.out_w() * cout;
        let run = |k: Kernel, wide: bool| {
            let extra = if wide { conv_q8_wide_len(&s) } else { 0 };
            let mut scratch = vec![0i16; conv_q8_scratch_len(&s) + extra];
            let mut out = vec![0i8; n];
            let relu = false;
            let o = QOut::I8 {
                out: &mut out,
                relu,
            };
            conv_q8(k, &s, &parts, &wt, &b, &rq, o, &mut scratch).unwrap();
            out
        };
        let a = run(Kernel::Scalar, false);
        for (k, wide) in common::simd_kernels()
            .into_iter()
            .flat_map(|k| [(k, false), (k, true)])
        {
            let bb = run(k, wide);
            assert_eq!(
                a, bb,
                "cin {cin} cout {cout} stride {stride} {h}x{w} {k:?} wide {wide} unsigned {unsigned}"
            );
        }
    }
}

#[test]
fn conv_rejects_bad_shapes() {
    let s = ConvShape {
        h: 4,
        w: 4,
        cin: 3,
        cout: 2,
        kh: 3,
        kw: 3,
        stride: 1,
    };
    let x = [0.0f32; 48];
    let wt = vec![0.0f32; s.weight_len()];
    let b = vec![0.0f32; 2];
    let mut out = vec![0.0f32; 32];
    let mut sc = vec![0.0f32; conv_scratch_len(&s)];
    let p = [Part { data: &x[..], c: 3 }];
    assert!(conv_float(Kernel::Simd, &s, &p, &wt, &b, false, &mut out, &mut sc).is_ok());
    assert!(conv_float(Kernel::Simd, &s, &p, &wt[1..], &b, false, &mut out, &mut sc).is_err());
    assert!(conv_float(Kernel::Simd, &s, &p, &wt, &b, false, &mut out[1..], &mut sc).is_err());
    assert!(conv_float(Kernel::Simd, &s, &p, &wt, &b, false, &mut out, &mut sc[1..]).is_err());
    let p2 = [Part {
        data: &x[..32],
        c: 2,
    }];
    assert!(conv_float(Kernel::Simd, &s, &p2, &wt, &b, false, &mut out, &mut sc).is_err());
    let even = ConvShape { kh: 2, ..s };
    assert!(conv_float(Kernel::Scalar, &even, &p, &wt, &b, false, &mut out, &mut sc).is_err());
}
