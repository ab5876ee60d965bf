//! The reference is differentiable where training needs it: with the sequence
//! losses of DESIGN.md (flow against ground-truth flow, depth at every iteration
//! and at full resolution), every parameter tensor gets a finite gradient, and
//! every one but none is non-zero.

use candle_core::Tensor;
use corrdepth_core::spec::Spec;
use corrdepth_host::reference::{cameras, Inject, Input, Reference};
use corrdepth_host::supervision::{low_res_depth, matches_from_depth};
use corrdepth_host::synth::{generate, SynthConfig};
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
    let imgs: Vec<Vec<f32>> = s
        .frames
        .iter()
        .map(|f| f.rgb.iter().map(|&v| v as f32 / 255.0).collect())
        .collect();
    let k: Vec<[f64; 4]> = s.frames.iter().map(|f| f.k).collect();
    let poses: Vec<[[f64; 4]; 4]> = s.frames.iter().map(|f| f.pose).collect();
    let w = Weights::init(&Spec::TINY, 5).unwrap();
    let net = Reference::for_training(&w);
    let inp = Input {
        images: imgs.iter().map(|v| v.as_slice()).collect(),
        k: k.clone(),
        poses: poses.clone(),
    };
    let out = net.forward(&inp, &Inject::default()).unwrap();

    let dev = candle_core::Device::Cpu;
    let (lw, lh, gt_low) = low_res_depth(&s.frames[0].depth, 160, 128, 8);
    let low = cameras(&k, &poses).unwrap().scaled(8.0);
    let gamma: f64 = 0.8;
    let mut loss = Tensor::new(0.0f32, &dev).unwrap();
    // Flow: RAFT sequence loss against the flow implied by ground-truth depth.
    for (v, flows) in out.flows.iter().enumerate() {
        let m = matches_from_depth(
            &gt_low,
            lw,
            lh,
            &low.k_ref,
            &low.sources[v].k,
            &low.sources[v].rel,
        );
        let n = lw * lh;
        let mut gt = vec![0.0f32; 2 * n];
        let mut mask = vec![0.0f32; 2 * n];
        for p in 0..n {
            if m[2 * p].is_finite() {
                gt[p] = m[2 * p] - (p % lw) as f32;
                gt[n + p] = m[2 * p + 1] - (p / lw) as f32;
                mask[p] = 1.0;
                mask[n + p] = 1.0;
            }
        }
        let gt = Tensor::from_vec(gt, (1, 2, lh, lw), &dev).unwrap();
        let mask = Tensor::from_vec(mask, (1, 2, lh, lw), &dev).unwrap();
        let nf = flows.len();
        for (t, f) in flows.iter().enumerate() {
            let l = ((f - &gt).unwrap().abs().unwrap() * &mask)
                .unwrap()
                .mean_all()
                .unwrap();
            loss = (loss + (l * gamma.powi((nf - 1 - t) as i32)).unwrap()).unwrap();
        }
    }
    // Depth: sequence loss at 1/8 plus the full-resolution term.
    let gtl = Tensor::from_vec(gt_low, (1, 1, lh, lw), &dev).unwrap();
    let nd = out.depths.len();
    for (t, d) in out.depths.iter().enumerate() {
        let l = (d - &gtl).unwrap().abs().unwrap().mean_all().unwrap();
        loss = (loss + (l * gamma.powi((nd - 1 - t) as i32)).unwrap()).unwrap();
    }
    let gt_full = Tensor::from_vec(s.frames[0].depth.clone(), (1, 1, 128, 160), &dev).unwrap();
    let last = out.up_depths.last().unwrap();
    loss = (loss
        + (last - &gt_full)
            .unwrap()
            .abs()
            .unwrap()
            .mean_all()
            .unwrap())
    .unwrap();

    let grads = loss.backward().unwrap();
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
