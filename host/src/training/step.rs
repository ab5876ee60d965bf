//! Training the float reference on synthetic scenes generated on the fly.
//!
//! # Data
//! Scene seeds come from disjoint ranges: training `TRAIN_SEEDS + hash(seed, step) % TRAIN_RANGE`,
//! validation `VAL_SEEDS + i`, the held-out test set `TEST_SEEDS + i` (never seen in
//! training). Each training scene has 4 rendered sources of which the spec's number
//! are drawn at random (random tuples), and every image gets photometric
//! augmentation (brightness 0.8-1.2, contrast 0.8-1.2, gamma 0.8-1.25, Gaussian noise
//! sigma 0-0.02). Scenes are rendered by a second thread while the first trains.
//!
//! # Loss (docs/training.md)
//! `mean_views sum_t g^(N-t) |F_gt - F_t|_1` over every source view's flow iterations (RAFT's
//! sequence loss, against the flow implied by ground-truth depth and poses,
//! [`crate::training::supervision`]) plus `sum_t g^(N-t) |D_gt_low - D_t_low|_1 + |D_gt - D|_1`
//! over the depth iterations and the full-resolution output, g = 0.8, each term a
//! mean over valid pixels.
//!
//! # Optimiser (the `optimiser` module)
//! AdamW (beta 0.9 / 0.999, eps 1e-8, weight decay 1e-4), learning rate 6e-4 with a
//! linear warm-up over `warmup` steps and a linear decay to zero at `steps`;
//! gradients clamped element-wise to [-1, 1] before the step. The optimiser state
//! (first and second moments, step count) is checkpointed with the weights, so
//! `--resume` continues the same run.

use crate::metrics::{compute, Metrics};
use crate::reference::{cameras, Inject, Input, Output, Reference};
use crate::rng::Rng;
use crate::synth::{Scene, SynthConfig};
use crate::training::supervision::{low_res_depth, matches_from_depth};
use crate::weights::Weights;
use anyhow::{Context, Result};
use candle_core::{backprop::GradStore, Device, Tensor};

/// First seed of the training range.
pub const TRAIN_SEEDS: u64 = 10_000_000;
/// Number of training seeds: `TRAIN_SEEDS..TRAIN_SEEDS + TRAIN_RANGE`.
pub const TRAIN_RANGE: u64 = 10_000_000;
/// First seed of the validation set.
pub const VAL_SEEDS: u64 = 20_000_000;
/// First seed of the held-out test set.
pub const TEST_SEEDS: u64 = 30_000_000;
/// Sequence-loss decay.
pub const GAMMA: f64 = 0.8;

/// One training example: images (augmented), cameras and ground truth.
pub struct Example {
    /// RGB in [0, 1], reference first.
    pub images: Vec<Vec<f32>>,
    /// Intrinsics, reference first.
    pub k: Vec<[f64; 4]>,
    /// Camera-to-world poses, reference first.
    pub poses: Vec<[[f64; 4]; 4]>,
    /// Full-resolution reference depth.
    pub depth: Vec<f32>,
}

/// The scene seed of training step `step` (in `TRAIN_SEEDS..TRAIN_SEEDS + TRAIN_RANGE`)
/// and the generator that then draws its tuple and augmentation.
pub fn train_scene_seed(seed: u64, step: u64) -> (u64, Rng) {
    let mut rng = Rng::new(seed, step.wrapping_mul(0x9E37_79B9) ^ 0x7EA1);
    (TRAIN_SEEDS + rng.next_u64() % TRAIN_RANGE, rng)
}

/// The training scene of `step` (deterministic in `seed` and `step`).
pub fn train_example(spec_w: usize, spec_h: usize, views: usize, seed: u64, step: u64) -> Example {
    train_example_with(spec_w, spec_h, views, seed, step, None)
}

/// [`train_example`] with photo textures from `bank` ([`crate::synth::generate_with`]).
pub fn train_example_with(
    spec_w: usize,
    spec_h: usize,
    views: usize,
    seed: u64,
    step: u64,
    bank: Option<&crate::synth::TextureBank>,
) -> Example {
    let (scene_seed, mut rng) = train_scene_seed(seed, step);
    let cfg = SynthConfig {
        width: spec_w,
        height: spec_h,
        sources: 4,
        supersample: 2,
    };
    let scene = crate::synth::generate_with(&cfg, scene_seed, bank);
    // Random tuple: the reference and `views` distinct sources out of 4.
    let mut src: Vec<usize> = (1..=4).collect();
    for i in (1..src.len()).rev() {
        src.swap(i, rng.below(i + 1));
    }
    let ids: Vec<usize> = std::iter::once(0)
        .chain(src.into_iter().take(views))
        .collect();
    let images = ids
        .iter()
        .map(|&i| augment(&scene.frames[i].rgb, &mut rng))
        .collect();
    Example {
        images,
        k: ids.iter().map(|&i| scene.frames[i].k).collect(),
        poses: ids.iter().map(|&i| scene.frames[i].pose).collect(),
        depth: scene.frames[0].depth.clone(),
    }
}

/// An evaluation example (no augmentation, sources 1..=views).
pub fn eval_example(scene: &Scene, views: usize) -> Example {
    let ids: Vec<usize> = (0..=views).collect();
    Example {
        images: ids
            .iter()
            .map(|&i| {
                scene.frames[i]
                    .rgb
                    .iter()
                    .map(|&v| v as f32 / 255.0)
                    .collect()
            })
            .collect(),
        k: ids.iter().map(|&i| scene.frames[i].k).collect(),
        poses: ids.iter().map(|&i| scene.frames[i].pose).collect(),
        depth: scene.frames[0].depth.clone(),
    }
}

/// Photometric augmentation (module docs) of an 8-bit RGB image, to `[0, 1]`.
pub fn augment(rgb: &[u8], rng: &mut Rng) -> Vec<f32> {
    let b = rng.range(0.8, 1.2) as f32;
    let c = rng.range(0.8, 1.2) as f32;
    let g = rng.range(0.8, 1.25) as f32;
    let sigma = rng.range(0.0, 0.02);
    rgb.iter()
        .map(|&v| {
            let x = (v as f32 / 255.0).powf(g);
            let x = ((x - 0.5) * c + 0.5) * b + (sigma * rng.normal()) as f32;
            x.clamp(0.0, 1.0)
        })
        .collect()
}

/// One masked L1 target: values, a 0/1 mask of the same layout, and the divisor
/// (number of valid entries, at least 1, times any extra averaging).
pub struct MaskedTarget {
    /// Target values.
    pub values: Vec<f32>,
    /// 1 where the target is valid.
    pub mask: Vec<f32>,
    /// The L1 sum is divided by this.
    pub divisor: f64,
}

/// The ground truth of one example as the loss uses it, in plain arrays (shared by
/// the candle and libtorch backends): per source view the 1/8 flow `[2, h, w]`
/// (x plane, then y), the 1/8 depth and the full-resolution depth.
pub struct LossTargets {
    /// 1/8 width and height.
    pub low: (usize, usize),
    /// Per source view, the flow target (divisor includes the number of views).
    pub flows: Vec<MaskedTarget>,
    /// 1/8 depth, metres.
    pub depth_low: MaskedTarget,
    /// Full-resolution depth, metres.
    pub depth_full: MaskedTarget,
}

fn depth_target(gt: &[f32]) -> MaskedTarget {
    let mask: Vec<f32> = gt
        .iter()
        .map(|&g| if g.is_finite() && g > 0.0 { 1.0 } else { 0.0 })
        .collect();
    let divisor = mask.iter().sum::<f32>().max(1.0) as f64;
    MaskedTarget {
        values: gt
            .iter()
            .map(|&g| if g.is_finite() { g } else { 0.0 })
            .collect(),
        mask,
        divisor,
    }
}

/// The targets of `ex` for a `width x height` spec.
pub fn loss_targets(ex: &Example, width: usize, height: usize) -> Result<LossTargets> {
    let (lw, lh, gt_low) = low_res_depth(&ex.depth, width, height, 8);
    let low = cameras(&ex.k, &ex.poses)?.scaled(8.0);
    let n = lw * lh;
    let views = low.sources.len();
    let flows = low
        .sources
        .iter()
        .map(|src| {
            let m = matches_from_depth(&gt_low, lw, lh, &low.k_ref, &src.k, &src.rel);
            let mut values = vec![0.0f32; 2 * n];
            let mut mask = vec![0.0f32; 2 * n];
            for p in 0..n {
                if m[2 * p].is_finite() && m[2 * p + 1].is_finite() {
                    values[p] = m[2 * p] - (p % lw) as f32;
                    values[n + p] = m[2 * p + 1] - (p / lw) as f32;
                    mask[p] = 1.0;
                    mask[n + p] = 1.0;
                }
            }
            // Mean over valid pixels and both planes, and over the views (so the flow
            // term weighs the same whatever the number of views).
            let divisor = mask.iter().sum::<f32>().max(1.0) as f64 * views as f64;
            MaskedTarget {
                values,
                mask,
                divisor,
            }
        })
        .collect();
    Ok(LossTargets {
        low: (lw, lh),
        flows,
        depth_low: depth_target(&gt_low),
        depth_full: depth_target(&ex.depth),
    })
}

/// The sequence losses of the module docs; returns (total, flow part, depth part).
pub fn loss(out: &Output, ex: &Example, width: usize, height: usize) -> Result<(Tensor, f32, f32)> {
    let dev = Device::Cpu;
    let targets = loss_targets(ex, width, height)?;
    let (lw, lh) = targets.low;
    let l1 = |x: &Tensor, t: &MaskedTarget, c: usize, h: usize, w: usize| -> Result<Tensor> {
        let values = Tensor::from_slice(&t.values, (1, c, h, w), &dev)?;
        let mask = Tensor::from_slice(&t.mask, (1, c, h, w), &dev)?;
        Ok((((x - &values)?.abs()? * &mask)?.sum_all()? / t.divisor)?)
    };
    let mut flow_loss = Tensor::new(0.0f32, &dev)?;
    for (flows, target) in out.flows.iter().zip(&targets.flows) {
        let nf = flows.len();
        for (t, f) in flows.iter().enumerate() {
            let l = l1(f, target, 2, lh, lw)?;
            flow_loss = (flow_loss + (l * GAMMA.powi((nf - 1 - t) as i32))?)?;
        }
    }
    let mut depth_loss = Tensor::new(0.0f32, &dev)?;
    let nd = out.depths.len();
    for (t, d) in out.depths.iter().enumerate() {
        let l = l1(d, &targets.depth_low, 1, lh, lw)?;
        depth_loss = (depth_loss + (l * GAMMA.powi((nd - 1 - t) as i32))?)?;
    }
    let last = out.up_depths.last().context("no output depth")?;
    depth_loss = (depth_loss + l1(last, &targets.depth_full, 1, height, width)?)?;
    let (fl, dl) = (
        flow_loss.to_scalar::<f32>()?,
        depth_loss.to_scalar::<f32>()?,
    );
    Ok(((flow_loss + depth_loss)?, fl, dl))
}

/// Forward and backward pass of one example: (flow loss, depth loss, gradients), the
/// gradients `None` when the loss is not finite (no backward pass then).
pub fn example_gradients(
    w: &Weights,
    ex: &Example,
    width: usize,
    height: usize,
) -> Result<(f32, f32, Option<GradStore>)> {
    let input = Input {
        images: ex.images.iter().map(|v| v.as_slice()).collect(),
        k: ex.k.clone(),
        poses: ex.poses.clone(),
    };
    let o = Reference::for_training(w).forward(&input, &Inject::default())?;
    let (l, fl, dl) = loss(&o, ex, width, height)?;
    if !(fl + dl).is_finite() {
        return Ok((fl, dl, None));
    }
    Ok((fl, dl, Some(l.backward()?)))
}

/// One optimiser step's gradients over `exs`: each example's forward and backward
/// pass on its own thread (one example runs on the calling thread, bit-identical to
/// [`example_gradients`]), then the mean of the losses and of the gradients. The
/// gradients are `None` when any example's loss is not finite.
///
/// candle's CPU convolutions and their backward passes keep about one core busy for
/// maps this small, so two examples per step use the second core instead of leaving
/// it idle.
pub fn batch_gradients(
    w: &Weights,
    exs: &[Example],
    width: usize,
    height: usize,
) -> Result<(f32, f32, Option<GradStore>)> {
    let parts: Vec<(f32, f32, Option<GradStore>)> = match exs {
        [] => anyhow::bail!("an optimiser step needs at least one example"),
        [one] => vec![example_gradients(w, one, width, height)?],
        many => std::thread::scope(|s| {
            let handles: Vec<_> = many
                .iter()
                .map(|ex| s.spawn(move || example_gradients(w, ex, width, height)))
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .map_err(|_| anyhow::anyhow!("a training thread panicked"))?
                })
                .collect::<Result<Vec<_>>>()
        })?,
    };
    let n = parts.len() as f32;
    let fl = parts.iter().map(|p| p.0).sum::<f32>() / n;
    let dl = parts.iter().map(|p| p.1).sum::<f32>() / n;
    let mut stores = Vec::with_capacity(parts.len());
    for (_, _, g) in parts {
        match g {
            Some(g) => stores.push(g),
            None => return Ok((fl, dl, None)),
        }
    }
    let mut stores = stores.into_iter();
    let mut sum = stores.next().context("no gradients")?;
    if n > 1.0 {
        let rest: Vec<GradStore> = stores.collect();
        for var in w.vars.values() {
            let t = var.as_tensor();
            let Some(first) = sum.get(t) else { continue };
            let mut acc = first.detach();
            for g in &rest {
                if let Some(gi) = g.get(t) {
                    acc = (acc + gi.detach())?;
                }
            }
            sum.insert(t, (acc / n as f64)?);
        }
    }
    Ok((fl, dl, Some(sum)))
}

/// Mean metrics of the final depth over validation `examples` (and of each 1/8
/// iteration).
pub fn validate(w: &Weights, examples: &[Example]) -> Result<(Metrics, Vec<Metrics>)> {
    let spec = w.spec;
    let net = Reference::new(w);
    let (ww, hh) = (spec.width as usize, spec.height as usize);
    let mut finals = Vec::new();
    let mut iters: Vec<Vec<Metrics>> = vec![Vec::new(); spec.depth_iters as usize + 1];
    for ex in examples {
        let input = Input {
            images: ex.images.iter().map(|v| v.as_slice()).collect(),
            k: ex.k.clone(),
            poses: ex.poses.clone(),
        };
        let out = net.forward(&input, &Inject::default())?;
        if let Some(m) = compute(&out.depth()?, &ex.depth) {
            finals.push(m);
        }
        let (_, _, gt_low) = low_res_depth(&ex.depth, ww, hh, 8);
        if let Some(m) = compute(&out.init_depth, &gt_low) {
            iters[0].push(m);
        }
        for (i, d) in out.depths.iter().enumerate() {
            if let Some(m) = compute(&d.flatten_all()?.to_vec1::<f32>()?, &gt_low) {
                iters[i + 1].push(m);
            }
        }
    }
    let f = Metrics::mean(&finals).context("no validation scene had ground truth")?;
    // One entry per iteration (NaN AbsRel where no scene had a value).
    let it = iters
        .iter()
        .map(|v| {
            Metrics::mean(v).unwrap_or(Metrics {
                abs_rel: f64::NAN,
                ..Default::default()
            })
        })
        .collect();
    Ok((f, it))
}

#[cfg(test)]
mod tests {
    use super::*;
    use corrdepth_core::spec::Spec;

    /// A batch's losses and gradients are the means of its examples' (computed on
    /// two threads), and a batch of one is the single-example step.
    #[test]
    fn batch_gradients_are_the_mean_of_the_examples() {
        let spec = Spec::TINY;
        let (w_, h_) = (spec.width as usize, spec.height as usize);
        let w = Weights::init(&spec, 3).unwrap();
        let exs: Vec<Example> = (0..2).map(|i| train_example(w_, h_, 2, 3, i)).collect();
        let singles: Vec<_> = exs
            .iter()
            .map(|ex| example_gradients(&w, ex, w_, h_).unwrap())
            .collect();
        let (fl, dl, g) = batch_gradients(&w, &exs, w_, h_).unwrap();
        let g = g.expect("finite loss");
        assert!((fl - (singles[0].0 + singles[1].0) / 2.0).abs() <= 1e-6 * fl.abs());
        assert!((dl - (singles[0].1 + singles[1].1) / 2.0).abs() <= 1e-6 * dl.abs());
        let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let mut checked = 0;
        for (n, var) in &w.vars {
            let t = var.as_tensor();
            let (Some(a), Some(b)) = (
                singles[0].2.as_ref().unwrap().get(t),
                singles[1].2.as_ref().unwrap().get(t),
            ) else {
                continue;
            };
            let (a, b, m) = (flat(a), flat(b), flat(g.get(t).unwrap()));
            for i in 0..m.len() {
                let want = (a[i] + b[i]) / 2.0;
                assert!(
                    (m[i] - want).abs() <= 1e-6 * (a[i].abs() + b[i].abs()) + 1e-12,
                    "{n}[{i}]: {} vs {want}",
                    m[i]
                );
            }
            checked += 1;
        }
        assert!(checked > 10, "only {checked} gradients compared");
        let (f1, d1, g1) = batch_gradients(&w, &exs[..1], w_, h_).unwrap();
        assert_eq!((f1, d1), (singles[0].0, singles[0].1));
        let (_, any) = w.vars.iter().next().unwrap();
        assert_eq!(
            flat(g1.unwrap().get(any.as_tensor()).unwrap()),
            flat(singles[0].2.as_ref().unwrap().get(any.as_tensor()).unwrap())
        );
        assert!(batch_gradients(&w, &[], w_, h_).is_err());
    }
}
