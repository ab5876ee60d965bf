//! The float reference's forward pass (candle, CPU) on a synthetic scene: the
//! baseline every later speed figure is compared with.
//!
//! Threads are rayon's (candle's matmul, convolution and element-wise kernels):
//!
//! ```text
//! RAYON_NUM_THREADS=1 cargo bench -p corrdepth-host --bench reference
//! RAYON_NUM_THREADS=2 cargo bench -p corrdepth-host --bench reference
//! CORRDEPTH_BENCH_PAPER=1 ...   # also the paper spec (about a minute per forward)
//! ```

use corrdepth_core::spec::Spec;
use corrdepth_host::reference::{Inject, Input, Reference};
use corrdepth_host::synth::{generate, SynthConfig};
use corrdepth_host::weights::Weights;
use criterion::{criterion_group, criterion_main, Criterion, SamplingMode};
use std::hint::black_box;
use std::time::Duration;

fn bench(c: &mut Criterion) {
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into());
    let mut specs = vec![("tiny", Spec::TINY)];
    if std::env::var_os("CORRDEPTH_BENCH_PAPER").is_some() {
        specs.push(("paper", Spec::PAPER));
    }
    for (name, spec) in specs {
        let cfg = SynthConfig {
            width: spec.width as usize,
            height: spec.height as usize,
            sources: spec.views as usize,
            supersample: 1,
        };
        let scene = generate(&cfg, 7);
        let imgs: Vec<Vec<f32>> = scene
            .frames
            .iter()
            .map(|f| f.rgb.iter().map(|&v| v as f32 / 255.0).collect())
            .collect();
        let w = Weights::init(&spec, 1).expect("weights");
        let net = Reference::new(&w);
        let input = Input {
            images: imgs.iter().map(|v| v.as_slice()).collect(),
            k: scene.frames.iter().map(|f| f.k).collect(),
            poses: scene.frames.iter().map(|f| f.pose).collect(),
        };
        let mut g = c.benchmark_group("reference");
        if name == "paper" {
            g.sampling_mode(SamplingMode::Flat)
                .sample_size(10)
                .warm_up_time(Duration::from_millis(1))
                .measurement_time(Duration::from_secs(60));
        } else {
            g.sample_size(20).measurement_time(Duration::from_secs(10));
        }
        g.bench_function(format!("{name}/threads={threads}"), |b| {
            b.iter(|| {
                black_box(
                    net.forward(&input, &Inject::default())
                        .expect("forward")
                        .depth()
                        .expect("depth"),
                )
            })
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
