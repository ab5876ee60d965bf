//! The project's RAFT (`corrdepth_host::raft`) against RAFT's own code, on a
//! synthetic pair the test renders: RAFT-small and RAFT (Sintel weights).
//!
//! Needs `./scripts/pretrained` (weights and RAFT's code under data/pretrained/)
//! and a Python with torch, named by `CORRDEPTH_TORCH_PYTHON` (./scripts/test sets
//! both up and runs these with `--ignored`).
//!
//! The bound. Both implementations are f32 approximations of one function; they
//! differ by rounding in different summation orders, amplified through 12
//! recurrent updates. RAFT's code in double precision gives the near-exact flow
//! `F64`; RAFT's own f32 run `T32` shows how far f32 rounding moves this network on
//! this input (`e_T = mean |T32 - F64|`). Ours, `R32`, rounds with the same unit
//! roundoff in another (also blocked) summation order, so its error is of the same
//! size: the test asserts `mean |R32 - F64| <= 4 e_T + 1e-5 px` (a factor 4 for a
//! different order of the same sums; 1e-5 px, a few f32 spacings of a flow of
//! 16-64 px (2e-6-8e-6), which in practice dominates: measured `e_T` is 2e-6-4e-6)
//! and every pixel within 1e-3 px (measured: means 2e-6-5e-6, largest 4e-5). It
//! also asserts `e_T > 0`: the f64 run must really differ from f32. A wrong lookup
//! order, level rule or normalisation moves the flow by tenths of a pixel or more
//! (a transposed lookup window: 94 px). Two sizes: 160x128 (pyramid 20x16 to 2x2)
//! and 192x136 (24x17 to 3x2: odd levels, floored).

use corrdepth_host::raft::{Raft, Variant};
use corrdepth_host::synth::{generate, Scene, SynthConfig};
use std::path::{Path, PathBuf};
use std::process::Command;

fn repository() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn write_f32(path: &Path, v: &[f32]) {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path)
        .unwrap()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// RAFT's own code on the pair (f32, or f64 with `double`).
#[allow(clippy::too_many_arguments)]
fn reference(
    weights: &Path,
    dir: &Path,
    width: usize,
    height: usize,
    iterations: usize,
    double: bool,
) -> Vec<f32> {
    let python = std::env::var("CORRDEPTH_TORCH_PYTHON")
        .expect("CORRDEPTH_TORCH_PYTHON: a Python with torch (./scripts/test sets it)");
    let out = dir.join(if double { "f64.f32" } else { "t32.f32" });
    let mut cmd = Command::new(python);
    cmd.arg(repository().join("scripts/pretrained.d/raft_reference.py"))
        .arg(repository().join("data/pretrained/raft-code"))
        .arg(weights)
        .args([
            width.to_string(),
            height.to_string(),
            iterations.to_string(),
        ])
        .arg(dir.join("1.f32"))
        .arg(dir.join("2.f32"))
        .arg(&out);
    if double {
        cmd.arg("--f64");
    }
    let status = cmd.status().expect("cannot run the torch Python");
    assert!(status.success(), "RAFT's code failed: {status}");
    read_f32(&out)
}

fn mean_epe(a: &[f32], b: &[f32]) -> (f64, f64) {
    let n = a.len() / 2;
    let mut sum = 0.0f64;
    let mut max = 0.0f64;
    for p in 0..n {
        let dx = (a[p] - b[p]) as f64;
        let dy = (a[n + p] - b[n + p]) as f64;
        let e = (dx * dx + dy * dy).sqrt();
        sum += e;
        max = max.max(e);
    }
    (sum / n as f64, max)
}

fn check(name: &str, variant: Variant) {
    for (width, height) in [(160, 128), (192, 136)] {
        check_at(name, variant, width, height);
    }
}

fn check_at(name: &str, variant: Variant, width: usize, height: usize) {
    let weights = repository().join(format!("data/pretrained/{name}.safetensors"));
    let raft = Raft::load(&weights).expect("./scripts/pretrained first");
    assert_eq!(raft.variant, variant);
    let iterations = 12;
    let scene = generate(
        &SynthConfig {
            width,
            height,
            sources: 1,
            supersample: 1,
        },
        30_000_007,
    );
    let images: Vec<Vec<f32>> = scene
        .frames
        .iter()
        .map(|f| f.rgb.iter().map(|&v| v as f32 / 255.0).collect())
        .collect();
    let tmp = tempfile::tempdir().unwrap();
    write_f32(&tmp.path().join("1.f32"), &images[0]);
    write_f32(&tmp.path().join("2.f32"), &images[1]);
    let ours = raft
        .flow(&images[0], &images[1], width, height, iterations)
        .unwrap();
    let t32 = reference(&weights, tmp.path(), width, height, iterations, false);
    let f64_flow = reference(&weights, tmp.path(), width, height, iterations, true);
    assert_eq!(ours.len(), 2 * width * height);
    assert_eq!(t32.len(), ours.len());
    assert_eq!(f64_flow.len(), ours.len());
    let (e_t, _) = mean_epe(&t32, &f64_flow);
    let (e_r, max_r) = mean_epe(&ours, &f64_flow);
    let (e_rt, max_rt) = mean_epe(&ours, &t32);
    let magnitude = mean_epe(&f64_flow, &vec![0.0; f64_flow.len()]).0;
    eprintln!(
        "{name} {width}x{height}: mean flow {magnitude:.3} px; |T32 - F64| {e_t:.2e}, |ours - F64| {e_r:.2e} \
         (max {max_r:.2e}), |ours - T32| {e_rt:.2e} (max {max_rt:.2e})"
    );
    assert!(magnitude > 0.5, "a pair without motion tests nothing");
    assert!(
        e_t > 0.0,
        "the f64 run of RAFT's code gave the f32 flow exactly"
    );
    assert!(
        e_r <= 4.0 * e_t + 1e-5,
        "{name}: ours is {e_r:.2e} px from the f64 flow, RAFT's f32 {e_t:.2e}"
    );
    assert!(max_r < 1e-3, "{name}: a pixel {max_r} px from the f64 flow");
}

#[test]
#[ignore = "needs ./scripts/pretrained and CORRDEPTH_TORCH_PYTHON; ./scripts/test runs it"]
fn raft_small_matches_rafts_own_code() {
    check("raft-small", Variant::Small);
}

#[test]
#[ignore = "needs ./scripts/pretrained and CORRDEPTH_TORCH_PYTHON; ./scripts/test runs it"]
fn raft_sintel_matches_rafts_own_code() {
    check("raft-sintel", Variant::Large);
}

/// Spec `small`'s flow stage, loaded by `corrdepth_host::raft::small_weights`
/// and run by the table-driven float reference, is RAFT-small: its 1/8 flow after
/// the spec's 8 updates matches the project's RAFT (itself held to RAFT's code
/// above) on both views of a rendered triple. Same bound as above (every pixel
/// within 1e-3 px, the mean within 1e-4 px: f32 rounding in two summation
/// orders); a wrong level rule, name mapping or GRU input order moves the flow by
/// tenths of a pixel.
#[test]
#[ignore = "needs ./scripts/pretrained; ./scripts/test runs it"]
fn small_flow_stage_is_raft_small() {
    use corrdepth_core::spec::Spec;
    use corrdepth_host::reference::{Inject, Input, Reference};
    let path = repository().join("data/pretrained/raft-small.safetensors");
    let raft = Raft::load(&path).expect("./scripts/pretrained first");
    let weights = corrdepth_host::raft::small_weights(&path, 0).unwrap();
    let s = Spec::SMALL;
    let (width, height) = (s.width as usize, s.height as usize);
    let scene = generate(
        &SynthConfig {
            width,
            height,
            sources: 2,
            supersample: 1,
        },
        30_000_011,
    );
    let ex = corrdepth_host::training::step::eval_example(&scene, 2);
    let input = Input {
        images: ex.images.iter().map(Vec::as_slice).collect(),
        k: ex.k.clone(),
        poses: ex.poses.clone(),
    };
    let out = Reference::new(&weights)
        .forward(&input, &Inject::default())
        .unwrap();
    let core_flows = core_f32_flows(&weights, &scene);
    for (view, core_flow) in core_flows.iter().enumerate() {
        let ours = out.flows[view]
            .last()
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let theirs = raft
            .low_flow(&ex.images[0], &ex.images[view + 1], width, height, 8)
            .unwrap();
        let (mean, max) = mean_epe(&ours, &theirs);
        let magnitude = mean_epe(&theirs, &vec![0.0; theirs.len()]).0;
        eprintln!(
            "small view {view}: mean flow {magnitude:.3}, |ours - RAFT| {mean:.2e} (max {max:.2e})"
        );
        assert!(magnitude > 0.1, "a view without motion tests nothing");
        assert!(
            mean <= 1e-4 && max <= 1e-3,
            "view {view}: {mean:.2e} / {max:.2e} px"
        );
        let (mean, max) = mean_epe(core_flow, &theirs);
        eprintln!("small view {view}: |core f32 - RAFT| {mean:.2e} (max {max:.2e})");
        assert!(
            mean <= 1e-4 && max <= 1e-3,
            "core f32, view {view}: {mean:.2e} / {max:.2e} px"
        );
    }
}

/// The core f32 engine's last 1/8 flow of each source view on `scene`'s first
/// three frames, planar (all x, then all y) like [`Raft::low_flow`].
fn core_f32_flows(weights: &corrdepth_host::weights::Weights, scene: &Scene) -> Vec<Vec<f32>> {
    use corrdepth_host::corenet::{Collect, CoreInput, CoreNet};
    let file =
        corrdepth_host::export::export_float(weights, corrdepth_core::weights::Precision::F32)
            .unwrap();
    let frames = &scene.frames[..3];
    let input = CoreInput {
        images: frames.iter().map(|f| f.rgb.as_slice()).collect(),
        k: frames.iter().map(|f| f.k).collect(),
        poses: frames.iter().map(|f| f.pose).collect(),
    };
    let mut taps = Collect {
        only: vec!["flow"],
        ..Collect::default()
    };
    CoreNet::new(&file).unwrap().run(&input, &mut taps).unwrap();
    let last = weights.spec.flow_iters - 1;
    (0..2u8)
        .map(|view| {
            let hwc = &taps.map[&("flow".to_string(), view, last)].v;
            let x = hwc.iter().step_by(2);
            x.chain(hwc.iter().skip(1).step_by(2)).copied().collect()
        })
        .collect()
}
