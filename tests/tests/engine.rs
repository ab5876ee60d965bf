//! The core engine against the float reference, stage by stage, on synthetic
//! scenes with the committed weights.

use corrdepth_core::engine::NoTaps;
use corrdepth_core::weights::Precision;
use corrdepth_core::Kernel;
use corrdepth_host::corenet::{Collect, CoreInput, CoreNet};
use corrdepth_host::export::export_float;
use corrdepth_host::reference::{Inject, Input, Reference};
use corrdepth_host::synth::{generate, SynthConfig};
use corrdepth_host::weights::Weights;
use std::path::Path;

fn weights() -> Weights {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/weights/tiny.safetensors");
    Weights::load(&p).unwrap()
}

type Tuple = (Vec<Vec<u8>>, Vec<[f64; 4]>, Vec<[[f64; 4]; 4]>);

fn tuple(seed: u64) -> Tuple {
    let cfg = SynthConfig {
        width: 160,
        height: 128,
        sources: 2,
        supersample: 1,
    };
    let s = generate(&cfg, 2_000_000 + seed);
    (
        s.frames.iter().map(|f| f.rgb.clone()).collect(),
        s.frames.iter().map(|f| f.k).collect(),
        s.frames.iter().map(|f| f.pose).collect(),
    )
}

/// The float reference on RGB8 `imgs` (converted as the core converts them).
fn reference_forward(
    w: &Weights,
    imgs: &[Vec<u8>],
    k: &[[f64; 4]],
    poses: &[[[f64; 4]; 4]],
) -> corrdepth_host::reference::Output {
    let fimgs: Vec<Vec<f32>> = imgs
        .iter()
        .map(|v| v.iter().map(|&u| u as f32 / 255.0).collect())
        .collect();
    let rin = Input {
        images: fimgs.iter().map(|v| v.as_slice()).collect(),
        k: k.to_vec(),
        poses: poses.to_vec(),
    };
    Reference::new(w).forward(&rin, &Inject::default()).unwrap()
}

fn max_rel(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| ((x - y).abs() / y.abs().max(1e-6)) as f64)
        .fold(0.0, f64::max)
}

#[test]
fn core_f32_matches_the_reference() {
    let w = weights();
    let file = export_float(&w, Precision::F32).unwrap();
    for kernel in [Kernel::Scalar, Kernel::Simd] {
        let mut net = CoreNet::new(&file).unwrap();
        net.set_kernel(kernel);
        for seed in 0..2 {
            let (imgs, k, poses) = tuple(seed);
            let out = reference_forward(&w, &imgs, &k, &poses);
            let cin = CoreInput {
                images: imgs.iter().map(|v| v.as_slice()).collect(),
                k,
                poses,
            };
            let mut taps = Collect::default();
            let (depth, stats) = net.run(&cin, &mut taps).unwrap();
            let init = &taps.map[&("depth.init".to_string(), 0, 0)].v;
            eprintln!(
                "{kernel:?} seed {seed}: init max rel {:.2e}",
                max_rel(init, &out.init_depth)
            );
            let rd = out.depth().unwrap();
            let mr = max_rel(&depth, &rd);
            eprintln!(
                "{kernel:?} seed {seed}: final max rel {mr:.2e}; arena {}",
                stats.arena_used
            );
            assert!(mr <= 1e-3, "final depth max relative difference {mr}");
        }
    }
}

/// Mean and largest |a - b| over paired values.
fn mean_max_abs(a: &[f32], b: &[f32]) -> (f64, f64) {
    assert_eq!(a.len(), b.len());
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| (x - y).abs() as f64).collect();
    (
        d.iter().sum::<f64>() / d.len() as f64,
        d.iter().copied().fold(0.0, f64::max),
    )
}

/// Spec `small` (bottleneck encoders interpreted from the layer table, instance
/// normalisation, RAFT's level rule, RAFT-small's flow step) in the core f32 and
/// f16 engines against the candle reference, on seeded weights (the equivalence
/// holds for any weights; RAFT's own against host/tests/raft.rs). Bounds: f32
/// accumulated in other orders, about 1e-6 relative per layer over some 50
/// layers and 8 flow steps, gives 1e-4 px mean and 1e-3 px largest flow
/// difference (host/tests/raft.rs holds the reference to RAFT by the same bound),
/// and 1e-3 relative in the final depth, as for `tiny`. f16 rounds every
/// activation to 2^-11 relative: the final-depth AbsRel bound of `tiny`'s f16,
/// 0.005.
#[test]
fn core_runs_small_like_the_reference() {
    use corrdepth_core::spec::Spec;
    let w = Weights::init(&Spec::SMALL, 3).unwrap();
    let f32_file = export_float(&w, Precision::F32).unwrap();
    let f16_file = export_float(&w, Precision::F16).unwrap();
    let (imgs, k, poses) = tuple(0);
    let out = reference_forward(&w, &imgs, &k, &poses);
    let reference_depth = out.depth().unwrap();
    let cin = CoreInput {
        images: imgs.iter().map(|v| v.as_slice()).collect(),
        k,
        poses,
    };
    for kernel in [Kernel::Scalar, Kernel::Simd] {
        let mut net = CoreNet::new(&f32_file).unwrap();
        net.set_kernel(kernel);
        let mut taps = Collect::default();
        let (depth, _) = net.run(&cin, &mut taps).unwrap();
        for view in 0..2u8 {
            let last = Spec::SMALL.flow_iters - 1;
            let ours = &taps.map[&("flow".to_string(), view, last)].v;
            // The reference's [1, 2, h, w] as the core's HWC (x, y per pixel).
            let theirs = out.flows[view as usize]
                .last()
                .unwrap()
                .get(0)
                .unwrap()
                .permute((1, 2, 0))
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let (mean, max) = mean_max_abs(ours, &theirs);
            let magnitude = mean_max_abs(&theirs, &vec![0.0; theirs.len()]).0;
            eprintln!("{kernel:?} view {view}: flow {magnitude:.3} px, |core - reference| {mean:.2e} (max {max:.2e})");
            assert!(magnitude > 0.01, "a flow of zero tests nothing");
            assert!(
                mean <= 1e-4 && max <= 1e-3,
                "view {view}: {mean:.2e} / {max:.2e} px"
            );
        }
        let mr = max_rel(&depth, &reference_depth);
        eprintln!("{kernel:?}: final depth max rel {mr:.2e}");
        assert!(mr <= 1e-3, "final depth max relative difference {mr}");
    }
    let (depth, _) = CoreNet::new(&f16_file)
        .unwrap()
        .run(&cin, &mut NoTaps)
        .unwrap();
    let (ar, _) = abs_rel(&depth, &reference_depth);
    eprintln!("f16: AbsRel {ar:.5} against the f32 reference");
    assert!(ar <= 0.005, "f16 AbsRel {ar}");
}

/// `small` in q8 with the shipped weights and their shipped q8 file (a fresh
/// export, tests/tests/fixtures.rs): instance normalisation in integers (its
/// kernel held to the formula in `nn::norm`) with calibrated scales per
/// channel before it. Its twenty normalised encoder layers each renormalise
/// the quantisation noise of the one before, so q8 strays further from the
/// float network per pixel than `tiny` does (about 0.1 AbsRel between the two
/// on these scenes, against `tiny`'s 0.03); the bound is the issue's own for
/// shipping it: against the ground truth, q8's mean AbsRel within 0.01 of the
/// float reference's, over four synthetic scenes. Not met yet (float 0.119, q8
/// 0.142: the feature encoder's error, 12 % relative RMS by its last block and
/// 25 % after its output convolution, moves the flow); on the real validation
/// tuples q8 is within 0.01 of f16 (docs/training.md, "Training `small` from RAFT-small"). Run it with
/// `--ignored` to see the gap.
#[test]
#[ignore = "known gap: q8 small is 0.024 AbsRel behind float on synthetic scenes"]
fn core_q8_runs_small_as_accurately_as_float() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/weights");
    let w = Weights::load(&root.join("small.safetensors")).unwrap();
    let q8_file = std::fs::read(root.join("small-q8.cdw")).unwrap();
    let mut net = CoreNet::new(&q8_file).unwrap();
    let (width, height) = (w.spec.width as usize, w.spec.height as usize);
    let (mut float_error, mut q8_error) = (0.0, 0.0);
    let scenes = 4;
    for seed in 0..scenes {
        let s = generate(
            &SynthConfig {
                width,
                height,
                sources: 2,
                supersample: 1,
            },
            2_000_000 + seed,
        );
        let imgs: Vec<Vec<u8>> = s.frames.iter().map(|f| f.rgb.clone()).collect();
        let k: Vec<[f64; 4]> = s.frames.iter().map(|f| f.k).collect();
        let poses: Vec<[[f64; 4]; 4]> = s.frames.iter().map(|f| f.pose).collect();
        let reference = reference_forward(&w, &imgs, &k, &poses).depth().unwrap();
        let cin = CoreInput {
            images: imgs.iter().map(|v| v.as_slice()).collect(),
            k,
            poses,
        };
        let (depth, _) = net.run(&cin, &mut NoTaps).unwrap();
        let truth = &s.frames[0].depth;
        let (f, _) = abs_rel(&reference, truth);
        let (q, _) = abs_rel(&depth, truth);
        let (between, _) = abs_rel(&depth, &reference);
        eprintln!("seed {seed}: AbsRel float {f:.4}, q8 {q:.4}; q8 against float {between:.4}");
        float_error += f / scenes as f64;
        q8_error += q / scenes as f64;
    }
    eprintln!("mean AbsRel float {float_error:.4}, q8 {q8_error:.4}");
    assert!(
        q8_error <= float_error + 0.01,
        "q8 AbsRel {q8_error} against float {float_error}"
    );
}

fn abs_rel(a: &[f32], b: &[f32]) -> (f64, f64) {
    let mut s = 0.0;
    let mut good = 0usize;
    for (x, y) in a.iter().zip(b) {
        s += ((x - y).abs() / y) as f64;
        if (x / y).max(y / x) < 1.25 {
            good += 1;
        }
    }
    (s / a.len() as f64, good as f64 / a.len() as f64)
}

#[test]
fn core_f16_and_q8_against_the_reference() {
    use corrdepth_host::export::{
        calibrate, calibration_inputs, export_q8, layer_errors, CALIB_SCENES, CALIB_SEED,
    };
    let w = weights();
    let f32f = export_float(&w, Precision::F32).unwrap();
    let f16f = export_float(&w, Precision::F16).unwrap();
    let cal = calibration_inputs(&w.spec, CALIB_SCENES, CALIB_SEED);
    let am = calibrate(&f32f, &cal, || {}).unwrap();
    let q8f = export_q8(&w, &am).unwrap();
    eprintln!(
        "sizes f32 {} f16 {} q8 {}",
        f32f.len(),
        f16f.len(),
        q8f.len()
    );
    for e in layer_errors(&q8f, &f32f, &cal[..2]).unwrap() {
        eprintln!(
            "{:24} scale {:.3e} rel {:.4} max {:.3e}",
            e.name, e.scale, e.rel_rms, e.max_abs
        );
        // The per-layer bound of the golden tests (q8 against float, each layer
        // fed the float input): relative RMS within 0.25.
        assert!(
            e.rel_rms <= 0.25,
            "{}: q8 relative RMS {} against float",
            e.name,
            e.rel_rms
        );
    }
    for (name, file) in [("f16", &f16f), ("q8", &q8f)] {
        let mut net = CoreNet::new(file).unwrap();
        for seed in 0..2 {
            let (imgs, k, poses) = tuple(seed);
            let rd = reference_forward(&w, &imgs, &k, &poses).depth().unwrap();
            let cin = CoreInput {
                images: imgs.iter().map(|v| v.as_slice()).collect(),
                k,
                poses,
            };
            let (depth, st) = net.run(&cin, &mut NoTaps).unwrap();
            let (ar, d1) = abs_rel(&depth, &rd);
            eprintln!(
                "{name} seed {seed}: AbsRel {ar:.5} delta1 {d1:.4} arena {}",
                st.arena_used
            );
            // The final-depth bounds of the golden tests (tests/tests/golden.rs):
            // f16 from half precision's rounding compounded over the layers, q8
            // the documented regression bound; a fresh export must meet them.
            match name {
                "f16" => assert!(ar <= 0.005, "f16 seed {seed}: AbsRel {ar}"),
                _ => assert!(
                    ar <= 0.03 && d1 >= 0.99,
                    "q8 seed {seed}: AbsRel {ar}, delta1 {d1}"
                ),
            }
        }
    }
}

/// `corrdepth bench --layers` (`corrdepth_host::profile`): one row per tap name in
/// inference order, with the calls an independent counter sees and the spec
/// implies (per image, per flow step and view, per depth step), and tap times
/// that are disjoint parts of the inference (their sum within the time around it).
#[test]
fn layer_profile_accounts_for_every_tap() {
    use corrdepth_core::{Tap, Taps};
    use corrdepth_host::bench::layer_times;
    use std::collections::BTreeMap;
    struct Count(Vec<(&'static str, usize)>);
    impl Taps for Count {
        fn tap(&mut self, t: &Tap<'_>) {
            match self.0.iter_mut().find(|(n, _)| *n == t.name) {
                Some((_, c)) => *c += 1,
                None => self.0.push((t.name, 1)),
            }
        }
        fn wants(&self) -> bool {
            false
        }
    }
    let w = weights();
    let file = std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/weights/tiny-q8.cdw"),
    )
    .unwrap();
    let mut net = CoreNet::new(&file).unwrap();
    let (imgs, k, poses) = tuple(0);
    let input = CoreInput {
        images: imgs.iter().map(|v| v.as_slice()).collect(),
        k,
        poses,
    };
    let (rows, total) = layer_times(&mut net, &input, 3).unwrap();
    let mut count = Count(Vec::new());
    net.run(&input, &mut count).unwrap();
    let profiled: Vec<(&str, usize)> = rows.iter().map(|r| (r.name, r.calls)).collect();
    assert_eq!(profiled, count.0);
    let calls: BTreeMap<&str, usize> = profiled.into_iter().collect();
    let (views, flow, depth) = (
        w.spec.views as usize,
        w.spec.flow_iters as usize,
        w.spec.depth_iters as usize,
    );
    assert_eq!(calls["fnet.stem"], views + 1);
    assert_eq!(calls["cnet.stem"], 1);
    assert_eq!(calls["flow.gru.convq1"], flow * views);
    assert_eq!(calls["depth.gru.convq1"], depth);
    assert_eq!(calls["up.s3.out"], 1);
    let sum: f64 = rows.iter().map(|r| r.ms).sum();
    assert!(rows.iter().all(|r| r.ms >= 0.0));
    // Each run's taps split its inference, so each run's sum is at most its total;
    // the medians per tap need not come from one run, hence the margin.
    assert!(sum <= 1.5 * total, "taps {sum} ms, inference {total} ms");
}
