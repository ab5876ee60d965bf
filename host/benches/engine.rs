//! The core engine against the candle float reference on the same scene:
//! reference (candle, RAYON_NUM_THREADS threads) vs core f32 / f16 / q8 (one
//! thread), for `tiny` (the bundled scene) and, with CORRDEPTH_BENCH_PAPER=1,
//! `paper` (a synthetic 640x480 scene, random weights).
//!
//! `RAYON_NUM_THREADS=1 cargo bench -p corrdepth-host --bench engine`

use corrdepth_core::engine::NoTaps;
use corrdepth_core::spec::Spec;
use corrdepth_core::Precision;
use corrdepth_host::corenet::{CoreInput, CoreNet};
use corrdepth_host::export::{calibrate, calibration_inputs, export_float, export_q8};
use corrdepth_host::golden::{reference_run, scene_input};
use corrdepth_host::weights::Weights;
use criterion::{criterion_group, criterion_main, Criterion};
use std::path::Path;
use std::time::Duration;

type Tuple = (Vec<Vec<u8>>, Vec<[f64; 4]>, Vec<[[f64; 4]; 4]>);

fn bench_spec(c: &mut Criterion, name: &str, w: &Weights, t: &Tuple, samples: usize) {
    let (imgs, k, poses) = t;
    let mut g = c.benchmark_group(format!("engine_{name}"));
    g.sample_size(samples.max(10));
    g.measurement_time(Duration::from_secs(if name == "tiny" { 8 } else { 60 }));
    g.bench_function("reference", |b| {
        b.iter(|| reference_run(w, imgs, k, poses).unwrap())
    });
    let f32b = export_float(w, Precision::F32).unwrap();
    let cal = calibration_inputs(&w.spec, 2, corrdepth_host::export::CALIB_SEED);
    let am = calibrate(&f32b, &cal, || {}).unwrap();
    let files = [
        ("core_f32", f32b.clone()),
        ("core_f16", export_float(w, Precision::F16).unwrap()),
        ("core_q8", export_q8(w, &am).unwrap()),
    ];
    for (label, bytes) in files {
        let mut net = CoreNet::new(&bytes).unwrap();
        let input = CoreInput {
            images: imgs.iter().map(|v| v.as_slice()).collect(),
            k: k.clone(),
            poses: poses.clone(),
        };
        g.bench_function(label, |b| b.iter(|| net.run(&input, &mut NoTaps).unwrap()));
    }
    g.finish();
}

fn engine(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let w = Weights::load(&root.join("fixtures/weights/tiny.safetensors")).unwrap();
    let t = scene_input(&w, &root.join("fixtures/scenes/scene_000042")).unwrap();
    bench_spec(c, "tiny", &w, &t, 20);
    if std::env::var("CORRDEPTH_BENCH_PAPER").is_ok_and(|v| v == "1") {
        let w = Weights::init(&Spec::PAPER, 0).unwrap();
        let cal = calibration_inputs(&Spec::PAPER, 1, 7);
        bench_spec(c, "paper", &w, &cal[0], 10);
    }
}

criterion_group!(benches, engine);
criterion_main!(benches);
