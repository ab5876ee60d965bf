//! The reference is differentiable where training needs it: with the training loss
//! itself (`corrdepth_host::train::loss`: flow sequence loss against ground-truth
//! flow, depth sequence loss and the full-resolution term), every parameter tensor
//! gets a finite gradient, and none is all zero.

use corrdepth_core::spec::Spec;
use corrdepth_host::reference::{Inject, Input, Reference};
use corrdepth_host::synth::{generate, SynthConfig};
use corrdepth_host::train::{eval_example, loss};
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
