//! The reference is differentiable where training needs it: with the training loss
//! itself (`corrdepth_host::training::step::loss`: flow sequence loss against ground-truth
//! flow, depth sequence loss and the full-resolution term), every parameter tensor
//! gets a finite gradient, and none is all zero.

use corrdepth_core::spec::Spec;
use corrdepth_host::reference::{cameras, Inject, Input, Reference};
use corrdepth_host::synth::{generate, SynthConfig};
use corrdepth_host::training::step::{eval_example, loss};
use corrdepth_host::training::supervision::{low_res_depth, matches_from_depth};
use corrdepth_host::weights::Weights;

#[test]
fn every_parameter_gets_a_finite_nonzero_gradient() {
    let s = generate(
        &SynthConfig {
            width: 160,
            height: 128,
            sources: 2,
            supersample: 1,
        },
        77,
    );
    let ex = eval_example(&s, 2);
    let w = Weights::init(&Spec::TINY, 5).unwrap();
    let inp = Input {
        images: ex.images.iter().map(|v| v.as_slice()).collect(),
        k: ex.k.clone(),
        poses: ex.poses.clone(),
    };
    let out = Reference::for_training(&w)
        .forward(&inp, &Inject::default())
        .unwrap();
    let (l, flow, depth) = loss(&out, &ex, 160, 128).unwrap();
    assert!(
        flow.is_finite() && flow > 0.0 && depth.is_finite() && depth > 0.0,
        "flow {flow} depth {depth}"
    );
    let grads = l.backward().unwrap();
    let mut zero = vec![];
    for (name, var) in &w.vars {
        let g = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("no gradient for {name}"));
        let g: Vec<f32> = g.flatten_all().unwrap().to_vec1().unwrap();
        assert!(
            g.iter().all(|v| v.is_finite()),
            "{name}: non-finite gradient"
        );
        if g.iter().all(|&v| v == 0.0) {
            zero.push(name.clone());
        }
    }
    assert!(
        zero.is_empty(),
        "parameters with an all-zero gradient: {zero:?}"
    );
}

/// The gradients are the loss's derivatives, not just finite numbers: for one
/// parameter tensor of every stage, the directional derivative `g . v` along the
/// gradient's direction `v` (scaled to the tensor's RMS) equals the central
/// difference `(L(w + h v) - L(w - h v)) / 2h` of the loss computed without the
/// autograd graph, on a 64x48 `tiny` with one iteration per loop (fast).
///
/// Tolerance, fixed before measuring: the central difference's own error is the
/// truncation `h^2 |L'''| / 6` (about 1e-6 relative at `h = 1e-3`) plus f32
/// rounding of two losses of order 1 (a few 1e-7 absolute each, divided by
/// `2h`: ~1e-4 absolute) plus ReLU/L1 kinks crossed within `±h` (a fraction of
/// order `h` of the units); 5 % of `|g . v|` plus 1e-3 absolute covers all three
/// with a wide margin. The test is not vacuous: every checked `|g . v|` must be
/// at least ten times the absolute part, and the same comparison with the
/// gradient's sign flipped must fail (an error of 200 %).
#[test]
fn gradients_match_central_differences() {
    use std::collections::BTreeMap;
    let (width, height) = (64, 48);
    // One iteration of each loop and the ground-truth matches injected: then no
    // stopped path (module docs of `reference`: lookup coordinates, triangulated
    // initial depth, log-depth entering an iteration) depends on the weights, so
    // the training gradient is the loss's exact derivative.
    let spec = Spec {
        width: width as u16,
        height: height as u16,
        flow_iters: 1,
        depth_iters: 1,
        ..Spec::TINY
    };
    let s = generate(
        &SynthConfig {
            width,
            height,
            sources: 2,
            supersample: 1,
        },
        78,
    );
    let ex = eval_example(&s, 2);
    let w = Weights::init(&spec, 6).unwrap();
    let inp = Input {
        images: ex.images.iter().map(|v| v.as_slice()).collect(),
        k: ex.k.clone(),
        poses: ex.poses.clone(),
    };
    let low = cameras(&ex.k, &ex.poses).unwrap().scaled(8.0);
    let (lw, lh, gt_low) = low_res_depth(&ex.depth, width, height, 8);
    let inject = Inject {
        matches: Some(
            low.sources
                .iter()
                .map(|src| {
                    let m = matches_from_depth(&gt_low, lw, lh, &low.k_ref, &src.k, &src.rel);
                    // Pixels without a match keep their own position.
                    m.iter()
                        .enumerate()
                        .map(|(i, v)| match (v.is_finite(), i % 2) {
                            (true, _) => *v,
                            (false, 0) => ((i / 2) % lw) as f32,
                            (false, _) => ((i / 2) / lw) as f32,
                        })
                        .collect()
                })
                .collect(),
        ),
    };
    let loss_of = |w: &Weights| -> f64 {
        let out = Reference::new(w).forward(&inp, &inject).unwrap();
        let (l, _, _) = loss(&out, &ex, width, height).unwrap();
        l.to_scalar::<f32>().unwrap() as f64
    };
    let out = Reference::for_training(&w).forward(&inp, &inject).unwrap();
    let (l, _, _) = loss(&out, &ex, width, height).unwrap();
    let grads = l.backward().unwrap();
    // The first weight tensor of every stage (the name's part before the first dot).
    let mut chosen: BTreeMap<String, String> = BTreeMap::new();
    for name in w.vars.keys().filter(|n| n.ends_with(".weight")) {
        let stage = name.split('.').next().unwrap().to_string();
        chosen.entry(stage).or_insert_with(|| name.clone());
    }
    assert!(chosen.len() >= 5, "{chosen:?}");
    let h = 1e-3;
    for name in chosen.values() {
        let t = w.vars[name].as_tensor();
        let values: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
        let rms =
            (values.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / values.len() as f64).sqrt();
        let g: Vec<f32> = grads
            .get(t)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        // Along the gradient, scaled so each element moves by h x the tensor's RMS
        // on average: the most sensitive direction, where kinks matter least.
        let g_rms = (g.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / g.len() as f64).sqrt();
        assert!(g_rms > 0.0, "{name}: zero gradient");
        let v: Vec<f64> = g.iter().map(|x| *x as f64 / g_rms * rms).collect();
        let analytic: f64 = g.iter().zip(&v).map(|(a, b)| *a as f64 * b).sum();
        let shifted = |sign: f64| {
            let moved: Vec<f32> = values
                .iter()
                .zip(&v)
                .map(|(x, d)| (*x as f64 + sign * h * d) as f32)
                .collect();
            let mut all = w.values();
            all.insert(
                name.clone(),
                candle_core::Tensor::from_vec(moved, t.dims(), t.device()).unwrap(),
            );
            loss_of(&w.with_values(&all).unwrap())
        };
        let numeric = (shifted(1.0) - shifted(-1.0)) / (2.0 * h);
        let tolerance = 0.05 * analytic.abs() + 1e-3;
        eprintln!("{name}: g.v {analytic:.6} central difference {numeric:.6}");
        assert!(
            analytic.abs() >= 10.0 * 1e-3,
            "{name}: |g.v| = {analytic} too small to check"
        );
        assert!(
            (numeric - analytic).abs() <= tolerance,
            "{name}: gradient {analytic} but central difference {numeric}"
        );
        assert!(
            (numeric + analytic).abs() > tolerance,
            "{name}: sign check vacuous"
        );
    }
}
