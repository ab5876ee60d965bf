//! The libtorch backend against the candle reference (`--features torch`): the same
//! weights and input give the same stage tensors and the same gradients, in f32.
//!
//! # Bounds
//! Both libraries compute each convolution output as a K-term f32 dot product but
//! sum in different orders (and libtorch through oneDNN's blocked kernels), so each
//! output may differ by about `sqrt(K) u` relative to its magnitude (u = 2^-24, the
//! f32 unit roundoff; random rounding errors add like a random walk). Through a chain
//! of L layers with gains near 1 these relative differences add: a stage reached
//! through L layers, the widest with K terms, is held to `L sqrt(K) u`
//! ([`bound`]). The layer counts and widths come from the `tiny` layer table:
//! - fnet / cnet: 10 convolutions, widest K = 32 x 9 = 288 (~1.0e-5);
//! - correlation pyramid: fnet twice plus one K = 64 product (L = 21);
//! - flow after 3 iterations: fnet + 3 x (lookup, menc.corr, menc.out, gru, 2 head) -> L = 28, K = 64 x 9 = 576;
//! - 1/8 depth after 4 iterations: the flow chain + 4 x 9 layers -> L = 64, K = 80 x 9 = 720;
//! - upsampled depth: + 3 x 4 layers -> L = 76, K = 720;
//! - gradients: the backward pass retraces the forward chain, L = 2 x 76, K = 720.
//!
//!
//! Spec `small` (RAFT-small's weights, [`small_forward_matches_the_candle_reference`]):
//! - fnet / cnet: 20 convolutions and instance norms on the longest path, widest
//!   K = 24 x 9 = 216;
//! - flow after 8 iterations: fnet + 8 x 7 layers (lookup, convc1, convf1, convf2,
//!   conv, gru, 2 head) -> L = 76, K = 242 x 9 = 2178 (the GRU);
//! - depth: the flow chain + 4 x 9 layers -> L = 112; upsampled: + 12 -> L = 124.
//!
//! The triangulated initial depth divides by the parallax, which amplifies match
//! differences where the parallax is small; it is compared on pixels whose
//! triangulation is well conditioned (flag `VALID` with a positive depth on both sides).

#![cfg(feature = "torch")]

use corrdepth_host::reference::{Inject, Input, Reference};
use corrdepth_host::synth::{generate, SynthConfig};
use corrdepth_host::training::step::{eval_example, example_gradients};
use corrdepth_host::training::torch::{net::values, trainer, Precision, TorchNet};
use corrdepth_host::weights::Weights;
use std::path::Path;
use tch::Device;

/// `L sqrt(K) u` (module docs).
fn bound(layers: usize, k: usize) -> f64 {
    layers as f64 * (k as f64).sqrt() * f64::from(f32::EPSILON) / 2.0
}

fn rel(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum();
    let den: f64 = b.iter().map(|y| f64::from(*y).powi(2)).sum();
    (num / den.max(1e-30)).sqrt()
}

fn shipped() -> Weights {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/weights/tiny.safetensors");
    Weights::load(&p).expect("shipped weights")
}

fn example() -> corrdepth_host::training::step::Example {
    let cfg = SynthConfig {
        width: 160,
        height: 128,
        sources: 2,
        supersample: 1,
    };
    eval_example(&generate(&cfg, 20_000_003), 2)
}

fn candle_values(t: &candle_core::Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

/// The candle reference's and the torch backend's forward passes of `w` on the
/// test example.
fn both_forwards(
    w: &Weights,
) -> (
    corrdepth_host::reference::Output,
    corrdepth_host::training::torch::net::TorchOutput,
) {
    tch::set_num_threads(1);
    let ex = example();
    let input = Input {
        images: ex.images.iter().map(Vec::as_slice).collect(),
        k: ex.k.clone(),
        poses: ex.poses.clone(),
    };
    let c = Reference::new(w)
        .forward(&input, &Inject::default())
        .unwrap();
    let t = TorchNet::from_weights(w, Device::Cpu, Precision::F32, false)
        .unwrap()
        .forward(&input)
        .unwrap();
    (c, t)
}

/// Prints every (stage, relative difference, bound) and fails on any past its bound.
fn assert_within(checks: &[(String, f64, f64)]) {
    let mut failed = Vec::new();
    for (name, r, b) in checks {
        println!("{name:<32} rel {r:.2e}  bound {b:.2e}");
        if r.is_nan() || *r > *b {
            failed.push(name.clone());
        }
    }
    assert!(failed.is_empty(), "beyond their bounds: {failed:?}");
}

#[test]
fn forward_matches_the_candle_reference_stage_by_stage() {
    let w = shipped();
    let (c, t) = both_forwards(&w);
    let mut checks: Vec<(String, f64, f64)> = vec![(
        "features".into(),
        rel(&values(&t.features).unwrap(), &candle_values(&c.features)),
        bound(10, 288),
    )];
    for i in 0..3 {
        checks.push((
            format!("context F{}", i + 1),
            rel(
                &values(&t.context[i]).unwrap(),
                &candle_values(&c.context[i]),
            ),
            bound(10, 288),
        ));
    }
    for (v, (tp, cp)) in t.pyramids.iter().zip(&c.pyramids).enumerate() {
        for (l, (a, b)) in tp.iter().zip(&cp.levels).enumerate() {
            checks.push((
                format!("pyramid view {v} level {l}"),
                rel(&values(a).unwrap(), &candle_values(b)),
                bound(21, 64),
            ));
        }
    }
    for (v, (tf, cf)) in t.flows.iter().zip(&c.flows).enumerate() {
        for (i, (a, b)) in tf.iter().zip(cf).enumerate() {
            checks.push((
                format!("flow view {v} iteration {}", i + 1),
                rel(&values(a).unwrap(), &candle_values(b)),
                bound(10 + 6 * (i + 1), 576),
            ));
        }
    }
    for (i, (a, b)) in t.depths.iter().zip(&c.depths).enumerate() {
        checks.push((
            format!("1/8 depth iteration {}", i + 1),
            rel(&values(a).unwrap(), &candle_values(b)),
            bound(28 + 9 * (i + 1), 720),
        ));
    }
    for (i, (a, b)) in t.up_depths.iter().zip(&c.up_depths).enumerate() {
        checks.push((
            format!("upsampled depth stage {}", i + 1),
            rel(&values(a).unwrap(), &candle_values(b)),
            bound(64 + 4 * (i + 1), 720),
        ));
    }
    // The initial depth on well-conditioned pixels (module docs).
    let valid = corrdepth_core::geometry::flags::VALID;
    let keep: Vec<usize> = (0..c.init_depth.len())
        .filter(|&p| c.init_flags[p] == valid && c.init_depth[p] > 0.0)
        .collect();
    assert!(
        keep.len() > c.init_depth.len() / 2,
        "too few well-conditioned pixels"
    );
    let pick = |d: &[f32]| keep.iter().map(|&p| d[p]).collect::<Vec<f32>>();
    checks.push((
        "initial depth (valid pixels)".into(),
        rel(&pick(&t.init_depth), &pick(&c.init_depth)),
        bound(28, 576),
    ));
    assert_within(&checks);
}

/// Spec `small` with RAFT-small's pretrained encoders and flow stage (bounds in
/// the module docs): the table-driven interpreters of both backends agree.
#[test]
#[ignore = "needs ./scripts/pretrained; ./scripts/test runs it"]
fn small_forward_matches_the_candle_reference() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/pretrained/raft-small.safetensors");
    let w = corrdepth_host::raft::small_weights(&path, 3).expect("./scripts/pretrained first");
    let (c, t) = both_forwards(&w);
    let mut checks: Vec<(String, f64, f64)> = vec![(
        "features".into(),
        rel(&values(&t.features).unwrap(), &candle_values(&c.features)),
        bound(20, 216),
    )];
    for i in 0..3 {
        checks.push((
            format!("context F{}", i + 1),
            rel(
                &values(&t.context[i]).unwrap(),
                &candle_values(&c.context[i]),
            ),
            bound(21, 216),
        ));
    }
    for (v, (tf, cf)) in t.flows.iter().zip(&c.flows).enumerate() {
        let (a, b) = (tf.last().unwrap(), cf.last().unwrap());
        checks.push((
            format!("flow view {v} after 8 iterations"),
            rel(&values(a).unwrap(), &candle_values(b)),
            bound(76, 2178),
        ));
    }
    let (a, b) = (t.depths.last().unwrap(), c.depths.last().unwrap());
    checks.push((
        "1/8 depth after 4 iterations".into(),
        rel(&values(a).unwrap(), &candle_values(b)),
        bound(112, 2178),
    ));
    let (a, b) = (t.up_depths.last().unwrap(), c.up_depths.last().unwrap());
    checks.push((
        "full-resolution depth".into(),
        rel(&values(a).unwrap(), &candle_values(b)),
        bound(124, 2178),
    ));
    assert_within(&checks);
}

#[test]
fn one_step_gradients_match_the_candle_reference() {
    tch::set_num_threads(1);
    let w = shipped();
    let ex = example();
    let (cf, cd, cg) = example_gradients(&w, &ex, 160, 128).unwrap();
    let cg = cg.expect("finite loss");
    let net = TorchNet::from_weights(&w, Device::Cpu, Precision::F32, true).unwrap();
    let (tf, td, tg) = trainer::example_gradients(&net, &ex).unwrap();
    let tg = tg.expect("finite loss");
    assert!(
        ((tf - cf) / cf).abs() < 1e-4 && ((td - cd) / cd).abs() < 1e-4,
        "loss {tf} {td} vs {cf} {cd}"
    );
    let b = bound(2 * 76, 720);
    let mut worst = (String::new(), 0.0f64);
    for (name, var) in &w.vars {
        let c = cg.get(var.as_tensor()).map(candle_values);
        let t = tg.get(name).map(|g| values(g).unwrap());
        match (c, t) {
            (Some(c), Some(t)) => {
                let r = rel(&t, &c);
                if std::env::var("CORRDEPTH_PRINT_GRADIENTS").is_ok() {
                    println!(
                        "{name:<24} rel {r:.2e} |candle| {:.3e}",
                        c.iter().map(|v| v * v).sum::<f32>().sqrt()
                    );
                }
                if r > worst.1 {
                    worst = (name.clone(), r);
                }
            }
            (None, None) => {}
            (c, _) => panic!(
                "{name}: gradient only in {}",
                if c.is_some() { "candle" } else { "torch" }
            ),
        }
    }
    println!(
        "largest gradient difference: {} rel {:.2e} (bound {b:.2e})",
        worst.0, worst.1
    );
    assert!(
        worst.1 <= b,
        "{} gradient differs by {:.2e} > {b:.2e}",
        worst.0,
        worst.1
    );
}

/// `corrdepth train --backend torch` for `until` steps (checkpoint every step).
fn train_torch(out: &Path, until: u64, resume: bool, kill_at: Option<&str>) -> bool {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_corrdepth"));
    c.args([
        "train",
        "--backend",
        "torch",
        "--out",
        out.to_str().unwrap(),
    ])
    .args([
        "--steps",
        "10",
        "--warmup",
        "2",
        "--val-every",
        "1",
        "--val-scenes",
        "1",
    ])
    .args(["--until", &until.to_string()]);
    if resume {
        c.arg("--resume");
    }
    match kill_at {
        Some(k) => c.env("CORRDEPTH_KILL_AT", k),
        None => c.env_remove("CORRDEPTH_KILL_AT"),
    };
    c.output().expect("run corrdepth").status.success()
}

fn logged_losses(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("log.csv"))
        .unwrap()
        .lines()
        .map(|l| l.split(',').take(4).collect::<Vec<_>>().join(","))
        .collect()
}

/// libtorch on the CPU with one thread per worker is deterministic here: a run killed
/// while checkpointing and resumed logs the same losses (to the logged 6 decimals)
/// as an uninterrupted run.
#[test]
fn a_killed_torch_run_resumes_with_the_same_losses() {
    let tmp = tempfile::tempdir().unwrap();
    let (whole, cut) = (tmp.path().join("whole"), tmp.path().join("cut"));
    assert!(train_torch(&whole, 3, false, None));
    assert!(train_torch(&cut, 1, false, None));
    assert!(!train_torch(&cut, 2, true, Some("committed")), "not killed");
    assert!(train_torch(&cut, 3, true, None));
    assert_eq!(logged_losses(&cut), logged_losses(&whole));
}
