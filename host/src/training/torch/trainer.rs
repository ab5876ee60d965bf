//! Training on libtorch: the loss of [`crate::training::step::loss`] on a [`TorchOutput`],
//! data-parallel gradients (one example per worker thread, each libtorch op on one
//! intra-op thread, gradients averaged) and the AdamW update of
//! [`crate::training::optimiser::AdamW`] (same formula, same element-wise clamp, same skip of
//! non-finite updates).

use super::net::{values, TorchNet, TorchOutput};
use super::Precision;
use crate::reference::Input;
use crate::training::optimiser::AdamW;
use crate::training::step::{loss_targets, Example, MaskedTarget, GAMMA};
use crate::weights::Weights;
use anyhow::{Context, Result};
use std::collections::BTreeMap;
use tch::{Device, Kind, Tensor};

/// The sequence losses on `out`: (total, flow part, depth part).
pub fn loss(
    out: &TorchOutput,
    ex: &Example,
    width: usize,
    height: usize,
    device: Device,
) -> Result<(Tensor, f32, f32)> {
    let targets = loss_targets(ex, width, height)?;
    let (lw, lh) = targets.low;
    let l1 = |x: &Tensor, t: &MaskedTarget, c: usize, h: usize, w: usize| -> Result<Tensor> {
        let shape = [1, c as i64, h as i64, w as i64];
        let v = Tensor::f_from_slice(&t.values)?
            .f_reshape(shape)?
            .f_to_device(device)?;
        let m = Tensor::f_from_slice(&t.mask)?
            .f_reshape(shape)?
            .f_to_device(device)?;
        Ok(((x - v).f_abs()? * m).f_sum(Kind::Float)? / t.divisor)
    };
    let mut flow_loss = Tensor::f_zeros([], (Kind::Float, device))?;
    for (flows, target) in out.flows.iter().zip(&targets.flows) {
        let nf = flows.len();
        for (t, f) in flows.iter().enumerate() {
            let term = l1(f, target, 2, lh, lw)? * GAMMA.powi((nf - 1 - t) as i32);
            flow_loss = flow_loss.f_add(&term)?;
        }
    }
    let mut depth_loss = Tensor::f_zeros([], (Kind::Float, device))?;
    let nd = out.depths.len();
    for (t, d) in out.depths.iter().enumerate() {
        let term = l1(d, &targets.depth_low, 1, lh, lw)? * GAMMA.powi((nd - 1 - t) as i32);
        depth_loss = depth_loss.f_add(&term)?;
    }
    let last = out.up_depths.last().context("no output depth")?;
    depth_loss = depth_loss.f_add(&l1(last, &targets.depth_full, 1, height, width)?)?;
    let (fl, dl) = (
        flow_loss.f_double_value(&[])? as f32,
        depth_loss.f_double_value(&[])? as f32,
    );
    Ok((flow_loss + depth_loss, fl, dl))
}

/// Gradients by parameter name (absent: the parameter did not enter the loss).
pub type Gradients = BTreeMap<String, Tensor>;

/// One example's forward and backward pass: (flow loss, depth loss, gradients), the
/// gradients `None` when the loss is not finite.
pub fn example_gradients(net: &TorchNet, ex: &Example) -> Result<(f32, f32, Option<Gradients>)> {
    let s = net.spec;
    let input = Input {
        images: ex.images.iter().map(Vec::as_slice).collect(),
        k: ex.k.clone(),
        poses: ex.poses.clone(),
    };
    let out = net.forward(&input)?;
    let (l, fl, dl) = loss(&out, ex, s.width as usize, s.height as usize, net.device)?;
    if !(fl + dl).is_finite() {
        return Ok((fl, dl, None));
    }
    // Frozen parameters (no gradient required) are not leaves: backward stops
    // where only they feed in.
    let (names, leaves): (Vec<&String>, Vec<&Tensor>) =
        net.params.iter().filter(|(_, t)| t.requires_grad()).unzip();
    let grads = Tensor::f_run_backward(&[&l], &leaves, false, false)?;
    let map = names
        .into_iter()
        .zip(grads)
        .filter(|(_, g)| g.defined())
        .map(|(n, g)| (n.clone(), g))
        .collect();
    Ok((fl, dl, Some(map)))
}

/// A training run's state on libtorch: parameters and AdamW moments.
pub struct TorchTrainer {
    /// The trainable network.
    pub net: TorchNet,
    m: BTreeMap<String, Tensor>,
    v: BTreeMap<String, Tensor>,
    /// Updates applied (AdamW's step count).
    pub t: u64,
    hyper: [f64; 4],
    /// The parameters' moving average (empty: none kept) and its decay.
    ema: BTreeMap<String, Tensor>,
    ema_decay: f64,
}

impl TorchTrainer {
    /// The state of a candle run (`w`, `opt`) moved to libtorch; the parameters
    /// whose names start with one of `frozen` get no gradient. Sets libtorch to one
    /// intra-op thread: parallelism comes from the workers.
    pub fn new(
        w: &Weights,
        opt: &AdamW,
        device: Device,
        precision: Precision,
        frozen: &[String],
    ) -> Result<Self> {
        tch::set_num_threads(1);
        let mut net = TorchNet::from_weights(w, device, precision, true)?;
        for (name, t) in net.params.iter_mut() {
            if frozen.iter().any(|p| name.starts_with(p.as_str())) {
                *t = t.set_requires_grad(false);
            }
        }
        let (m0, v0) = opt.moments();
        let to_torch =
            |map: &BTreeMap<String, candle_core::Tensor>| -> Result<BTreeMap<String, Tensor>> {
                map.iter()
                    .map(|(n, t)| {
                        let shape: Vec<i64> = t.dims().iter().map(|&d| d as i64).collect();
                        let v = t.flatten_all()?.to_vec1::<f32>()?;
                        Ok((
                            n.clone(),
                            Tensor::f_from_slice(&v)?
                                .f_reshape(&shape)?
                                .f_to_device(device)?,
                        ))
                    })
                    .collect()
            };
        Ok(TorchTrainer {
            m: to_torch(m0)?,
            v: to_torch(v0)?,
            t: opt.t,
            hyper: opt.hyper,
            ema: to_torch(opt.average())?,
            ema_decay: opt.ema_decay,
            net,
        })
    }

    /// Gradients of one optimiser step over `exs`: one worker thread per example,
    /// then the mean of losses and gradients (`None` if any loss is not finite).
    pub fn gradients(&self, exs: &[Example]) -> Result<(f32, f32, Option<Gradients>)> {
        let parts: Vec<(f32, f32, Option<Gradients>)> = match exs {
            [] => anyhow::bail!("an optimiser step needs at least one example"),
            [one] => vec![example_gradients(&self.net, one)?],
            many => std::thread::scope(|s| {
                let handles: Vec<_> = many
                    .iter()
                    .map(|ex| {
                        let net = self.net.share();
                        s.spawn(move || {
                            tch::set_num_threads(1);
                            example_gradients(&net, ex)
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| {
                        h.join()
                            .map_err(|_| anyhow::anyhow!("a training worker panicked"))?
                    })
                    .collect::<Result<Vec<_>>>()
            })?,
        };
        let n = parts.len() as f64;
        let fl = (parts.iter().map(|p| p.0 as f64).sum::<f64>() / n) as f32;
        let dl = (parts.iter().map(|p| p.1 as f64).sum::<f64>() / n) as f32;
        let mut sum: Gradients = BTreeMap::new();
        for (_, _, g) in parts {
            let Some(g) = g else {
                return Ok((fl, dl, None));
            };
            for (name, t) in g {
                let acc = match sum.remove(&name) {
                    Some(a) => a + t,
                    None => t,
                };
                sum.insert(name, acc);
            }
        }
        let mean = sum.into_iter().map(|(k, g)| (k, g / n)).collect();
        Ok((fl, dl, Some(mean)))
    }

    /// One AdamW update at learning rate `lr`; `false` (and no change but the step
    /// count) when a gradient is not finite.
    pub fn step(&mut self, grads: &Gradients, lr: f64) -> Result<bool> {
        let [b1, b2, eps, wd] = self.hyper;
        self.t += 1;
        for g in grads.values() {
            if !g.f_sum(Kind::Float)?.f_double_value(&[])?.is_finite() {
                return Ok(false);
            }
        }
        let (c1, c2) = (1.0 - b1.powi(self.t as i32), 1.0 - b2.powi(self.t as i32));
        tch::no_grad(|| -> Result<()> {
            for (name, theta) in self.net.params.iter_mut() {
                let Some(g) = grads.get(name) else { continue };
                let g = g.f_clamp(-1.0, 1.0)?;
                let m = &self.m[name] * b1 + &g * (1.0 - b1);
                let v = &self.v[name] * b2 + g.f_square()? * (1.0 - b2);
                let update = (&m / c1) / ((&v / c2).f_sqrt()? + eps);
                let next = &*theta * (1.0 - lr * wd) - update * lr;
                theta.f_copy_(&next)?;
                self.m.insert(name.clone(), m);
                self.v.insert(name.clone(), v);
            }
            let d = self.ema_decay;
            for (name, e) in self.ema.iter_mut() {
                let next = &*e * d + &self.net.params[name] * (1.0 - d);
                e.f_copy_(&next)?;
            }
            Ok(())
        })?;
        Ok(true)
    }

    /// Writes parameters and optimiser state back into the candle run state (for
    /// validation on the candle reference and for the checkpoint files).
    pub fn sync(&self, w: &Weights, opt: &mut AdamW) -> Result<()> {
        self.net.write_into(w)?;
        let to_candle =
            |map: &BTreeMap<String, Tensor>| -> Result<BTreeMap<String, candle_core::Tensor>> {
                map.iter()
                    .map(|(n, t)| {
                        let dims: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
                        Ok((
                            n.clone(),
                            candle_core::Tensor::from_vec(
                                values(t)?,
                                dims,
                                &candle_core::Device::Cpu,
                            )?,
                        ))
                    })
                    .collect()
            };
        opt.set_moments(to_candle(&self.m)?, to_candle(&self.v)?)?;
        opt.set_average(to_candle(&self.ema)?)?;
        opt.t = self.t;
        Ok(())
    }
}
