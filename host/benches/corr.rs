//! Correlation stage benchmark: pyramid construction for every source view plus one
//! fused lookup pass, at the `tiny` size (20x16 features, D = 64, 2 views) and the
//! `paper` size (80x60, D = 256, 4 views), for f32 / f16 / int8 storage and the
//! scalar and SIMD kernels.
//!
//! `cargo bench -p corrdepth-host --bench corr` (add `-- tiny` or `-- paper` to filter).
//! The int8 runs use fixed (calibrated) scales, the mode the quantized network uses;
//! `Scales::Measure` adds a second pass.

use corrdepth_core::corr::{
    build_scratch_len, lookup_fused, CorrElem, CorrPyramid, Fusion, Scales, Shape, ViewLookup,
    CHANNELS,
};
use corrdepth_core::Kernel;
use criterion::{
    criterion_group, criterion_main, BenchmarkId, Criterion, SamplingMode, Throughput,
};
use half::f16;
use std::hint::black_box;
use std::time::Duration;

/// Rows per block for the host (the SIMD kernel's L1/L2 blocking).
const ROWS: usize = 32;

fn features(seed: u64, n: usize) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

struct Case {
    name: &'static str,
    shape: Shape,
    views: usize,
}

struct Inputs {
    e: Vec<f32>,
    srcs: Vec<Vec<f32>>,
    coords: Vec<Vec<f32>>,
    front: Vec<u8>,
}

fn inputs(c: &Case) -> Inputs {
    let s = c.shape;
    let n = s.pixels();
    let e = features(1, n * s.d);
    let srcs = (0..c.views)
        .map(|v| features(10 + v as u64, n * s.d))
        .collect();
    // Plausible matches: each pixel moved by a few pixels, some near the borders.
    let coords = (0..c.views)
        .map(|v| {
            (0..n)
                .flat_map(|p| {
                    let (x, y) = ((p % s.w) as f32, (p / s.w) as f32);
                    [x + 1.7 * (v as f32 + 1.0) - 2.0, y - 0.6 * v as f32 + 0.3]
                })
                .collect()
        })
        .collect();
    Inputs {
        e,
        srcs,
        coords,
        front: vec![1; n],
    }
}

fn run<T: CorrElem>(
    c: &Case,
    inp: &Inputs,
    kernel: Kernel,
    storage: &mut [Vec<T>],
    scratch: &mut [f32],
    out: &mut [f32],
) {
    let s = c.shape;
    let scales = Scales::Fixed([0.02; 4]);
    let mut pyrs = Vec::with_capacity(c.views);
    for (data, src) in storage.iter_mut().zip(&inp.srcs) {
        let mut p = CorrPyramid::new(s, data).expect("storage sized by storage_len");
        p.build(&inp.e, src, scales, kernel, scratch)
            .expect("valid inputs");
        pyrs.push(p);
    }
    let views: Vec<ViewLookup<T>> = pyrs
        .iter()
        .zip(&inp.coords)
        .map(|(p, co)| ViewLookup {
            pyramid: p,
            coords: co,
            front: &inp.front,
        })
        .collect();
    lookup_fused(kernel, &views, Fusion::Mean, out).expect("valid lookup");
    black_box(&out[..]);
}

fn bench_case<T: CorrElem>(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    c: &Case,
    dtype: &str,
) {
    let inp = inputs(c);
    let zero = T::quantize(0.0, 1.0);
    let mut storage: Vec<Vec<T>> = (0..c.views)
        .map(|_| vec![zero; CorrPyramid::<T>::storage_len(c.shape)])
        .collect();
    let mut scratch = vec![0.0f32; build_scratch_len(c.shape, ROWS)];
    let mut out = vec![0.0f32; c.shape.pixels() * CHANNELS];
    for kernel in [Kernel::Scalar, Kernel::Simd] {
        let id = BenchmarkId::new(
            format!("{}/{dtype}", c.name),
            format!("{kernel:?}").to_lowercase(),
        );
        g.bench_function(id, |b| {
            b.iter(|| run::<T>(c, &inp, kernel, &mut storage, &mut scratch, &mut out))
        });
    }
}

fn corr(cr: &mut Criterion) {
    let cases = [
        Case {
            name: "tiny",
            shape: Shape {
                h: 16,
                w: 20,
                d: 64,
            },
            views: 2,
        },
        Case {
            name: "paper",
            shape: Shape {
                h: 60,
                w: 80,
                d: 256,
            },
            views: 4,
        },
    ];
    for c in &cases {
        let mut g = cr.benchmark_group("corr");
        let macs = (c.shape.pixels() * c.shape.pixels() * c.shape.d * c.views) as u64;
        g.throughput(Throughput::Elements(macs));
        if c.name == "paper" {
            g.sampling_mode(SamplingMode::Flat)
                .sample_size(10)
                .warm_up_time(Duration::from_millis(500))
                .measurement_time(Duration::from_secs(5));
        } else {
            g.measurement_time(Duration::from_secs(3));
        }
        bench_case::<f32>(&mut g, c, "f32");
        bench_case::<f16>(&mut g, c, "f16");
        bench_case::<i8>(&mut g, c, "i8");
        g.finish();
    }
}

criterion_group!(benches, corr);
criterion_main!(benches);
