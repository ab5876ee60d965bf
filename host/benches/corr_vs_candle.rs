//! The core's f32 correlation-volume build against `candle-core`'s CPU matmul on
//! the same features, one thread each (RAYON_NUM_THREADS=1 is set before candle
//! runs; candle's gemm picks AVX-512/AVX2/FMA at run time).
//!
//! `cargo bench -p corrdepth-host --bench corr_vs_candle`
//!
//! - `candle_matmul`: `E (hw x d) . E_k^T (d x hw)` then `* 1/sqrt(d)`: level 0 only.
//! - `core_build`: `CorrPyramid::<f32>::build` with the SIMD kernel: level 0 plus
//!   the three pooled levels, written to the pyramid storage. Strictly more work.

use candle_core::{Device, Tensor};
use corrdepth_core::corr::{build_scratch_len, CorrPyramid, Scales, Shape};
use corrdepth_core::Kernel;
use corrdepth_host::random_features;
use criterion::{
    criterion_group, criterion_main, BenchmarkId, Criterion, SamplingMode, Throughput,
};
use std::hint::black_box;
use std::time::Duration;

fn bench(c: &mut Criterion) {
    // SAFETY: set before any other thread exists (criterion runs benches on this one).
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    for (name, s) in [
        (
            "tiny",
            Shape {
                h: 16,
                w: 20,
                d: 64,
            },
        ),
        (
            "paper",
            Shape {
                h: 60,
                w: 80,
                d: 256,
            },
        ),
    ] {
        let n = s.pixels();
        let e = random_features(1, n * s.d);
        let f = random_features(2, n * s.d);
        let mut g = c.benchmark_group("volume");
        g.throughput(Throughput::Elements((n * n * s.d) as u64));
        if name == "paper" {
            g.sampling_mode(SamplingMode::Flat)
                .sample_size(20)
                .measurement_time(Duration::from_secs(8));
        }
        let dev = Device::Cpu;
        let te = Tensor::from_slice(&e, (n, s.d), &dev).expect("tensor");
        let tf = Tensor::from_slice(&f, (n, s.d), &dev).expect("tensor");
        let tft = tf.t().expect("t").contiguous().expect("contiguous");
        let inv = 1.0 / (s.d as f64).sqrt();
        g.bench_function(BenchmarkId::new(name, "candle_matmul"), |b| {
            b.iter(|| {
                black_box(
                    te.matmul(&tft)
                        .and_then(|m| m.affine(inv, 0.0))
                        .expect("matmul"),
                )
            })
        });
        let mut data = vec![0.0f32; CorrPyramid::<f32>::storage_len(s)];
        let mut scratch = vec![0.0f32; build_scratch_len(s, 32)];
        g.bench_function(BenchmarkId::new(name, "core_build"), |b| {
            b.iter(|| {
                let mut p = CorrPyramid::new(s, &mut data).expect("storage");
                p.build(&e, &f, Scales::Measure, Kernel::Simd, &mut scratch)
                    .expect("build");
                black_box(p.data()[0]);
            })
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
