//! AdamW with a state that checkpoints and resumes exactly (moments, step count,
//! the weights' moving average), and the learning-rate schedule: linear warm-up,
//! then linear decay to zero.

use crate::io::write_atomic;
use crate::weights::Weights;
use anyhow::{Context, Result};
use candle_core::{backprop::GradStore, Device, Tensor};
use std::collections::BTreeMap;
use std::path::Path;

/// AdamW with checkpointable state.
pub struct AdamW {
    /// Step count (number of updates applied).
    pub t: u64,
    m: BTreeMap<String, Tensor>,
    v: BTreeMap<String, Tensor>,
    /// beta1, beta2, eps, weight decay.
    pub hyper: [f64; 4],
    /// Exponential moving average of the parameters ([`AdamW::average`]); empty
    /// when the run keeps none.
    ema: BTreeMap<String, Tensor>,
    /// Its decay per update (0: no average).
    pub ema_decay: f64,
}

impl AdamW {
    /// Fresh state for `w`.
    pub fn new(w: &Weights) -> Result<Self> {
        let mut m = BTreeMap::new();
        let mut v = BTreeMap::new();
        for (n, var) in &w.vars {
            m.insert(n.clone(), var.as_tensor().zeros_like()?);
            v.insert(n.clone(), var.as_tensor().zeros_like()?);
        }
        Ok(AdamW {
            t: 0,
            m,
            v,
            hyper: [0.9, 0.999, 1e-8, 1e-4],
            ema: BTreeMap::new(),
            ema_decay: 0.0,
        })
    }

    /// Keeps an exponential moving average of the parameters with this decay per
    /// update (Polyak averaging: validation and `best.safetensors` then use the
    /// average, which swings far less from step to step than the raw weights).
    /// The average starts at the current weights.
    pub fn keep_average(&mut self, w: &Weights, decay: f64) -> Result<()> {
        anyhow::ensure!(
            (0.0..1.0).contains(&decay),
            "the average's decay must be in [0, 1), got {decay}"
        );
        self.ema_decay = decay;
        self.ema = if decay > 0.0 {
            w.vars
                .iter()
                .map(|(n, var)| Ok((n.clone(), var.as_tensor().detach().copy()?)))
                .collect::<Result<_>>()?
        } else {
            BTreeMap::new()
        };
        Ok(())
    }

    /// The moving average by parameter name (empty: none kept).
    pub fn average(&self) -> &BTreeMap<String, Tensor> {
        &self.ema
    }

    /// Replaces the moving average (same names and shapes as the weights).
    pub fn set_average(&mut self, ema: BTreeMap<String, Tensor>) -> Result<()> {
        for (name, old) in &self.ema {
            let new = ema
                .get(name)
                .with_context(|| format!("average lacks `{name}`"))?;
            anyhow::ensure!(
                new.dims() == old.dims(),
                "average of `{name}` has another shape"
            );
        }
        self.ema = ema;
        Ok(())
    }

    /// Moves the average one update towards `w`: ema = d·ema + (1 − d)·w.
    fn update_average(&mut self, w: &Weights) -> Result<()> {
        let d = self.ema_decay;
        for (n, e) in self.ema.iter_mut() {
            let theta = w.get(n)?.detach();
            *e = ((&*e * d)? + (theta * (1.0 - d))?)?.detach();
        }
        Ok(())
    }

    /// The weights to validate and keep: the moving average where the run keeps
    /// one, else `w` itself.
    pub fn evaluated(&self, w: &Weights) -> Result<Weights> {
        if self.ema.is_empty() {
            return w.duplicate();
        }
        let mut average = w.with_values(&self.ema)?;
        average.note += &format!(" (moving average, decay {})", self.ema_decay);
        Ok(average)
    }

    /// The first and second moments by parameter name (for another backend).
    pub fn moments(&self) -> (&BTreeMap<String, Tensor>, &BTreeMap<String, Tensor>) {
        (&self.m, &self.v)
    }

    /// Replaces the moments (same names and shapes as [`AdamW::new`] made).
    pub fn set_moments(
        &mut self,
        m: BTreeMap<String, Tensor>,
        v: BTreeMap<String, Tensor>,
    ) -> Result<()> {
        for (name, old) in &self.m {
            let (Some(a), Some(b)) = (m.get(name), v.get(name)) else {
                anyhow::bail!("moments lack `{name}`");
            };
            anyhow::ensure!(
                a.dims() == old.dims() && b.dims() == old.dims(),
                "moments of `{name}` have another shape"
            );
        }
        self.m = m;
        self.v = v;
        Ok(())
    }

    /// One update at learning rate `lr` with gradients clamped to [-1, 1]. When any
    /// gradient is not finite the update is skipped (the step still counts) and
    /// `false` is returned, so one bad example cannot poison the moments.
    pub fn step(&mut self, w: &Weights, grads: &GradStore, lr: f64) -> Result<bool> {
        let [b1, b2, eps, wd] = self.hyper;
        self.t += 1;
        for var in w.vars.values() {
            if let Some(g) = grads.get(var.as_tensor()) {
                if !g.sum_all()?.to_scalar::<f32>()?.is_finite() {
                    return Ok(false);
                }
            }
        }
        let (c1, c2) = (1.0 - b1.powi(self.t as i32), 1.0 - b2.powi(self.t as i32));
        for (n, var) in &w.vars {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            // Detached throughout: a gradient tensor can hold the whole forward graph
            // of its step, and moments that referenced it would keep every step's
            // graph alive (memory grows without bound).
            let g = g.detach().clamp(-1.0f32, 1.0f32)?;
            let m = ((self.m[n].clone() * b1)? + (&g * (1.0 - b1))?)?.detach();
            let v = ((self.v[n].clone() * b2)? + (g.sqr()? * (1.0 - b2))?)?.detach();
            let upd = ((&m / c1)? / ((&v / c2)?.sqrt()? + eps)?)?;
            let theta = var.as_tensor().detach();
            let next = ((theta * (1.0 - lr * wd))? - (upd * lr)?)?.detach();
            var.set(&next)?;
            self.m.insert(n.clone(), m);
            self.v.insert(n.clone(), v);
        }
        self.update_average(w)?;
        Ok(true)
    }

    /// The state as safetensors bytes: `m.{name}`, `v.{name}`, metadata `step` and
    /// `run` (the run's arguments, checked on resume). Moments that are all zero
    /// (a frozen parameter's: `small`'s 990 k pretrained ones) are left out, and
    /// read back as zeros ([`AdamW::from_bytes`]).
    pub fn to_bytes(&self, run: &str) -> Result<Vec<u8>> {
        let mut all: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (pre, map) in [("m", &self.m), ("v", &self.v), ("e", &self.ema)] {
            for (n, t) in map {
                let values = t.flatten_all()?.to_vec1::<f32>()?;
                if pre != "e" && values.iter().all(|&x| x == 0.0) {
                    continue;
                }
                let bytes: Vec<u8> = values.iter().flat_map(|x| x.to_le_bytes()).collect();
                all.push((format!("{pre}.{n}"), t.dims().to_vec(), bytes));
            }
        }
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = all
            .iter()
            .map(|(n, s, b)| {
                Ok((
                    n.clone(),
                    safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)?,
                ))
            })
            .collect::<Result<_, safetensors::SafeTensorError>>()?;
        let mut meta = std::collections::HashMap::new();
        meta.insert("step".to_string(), self.t.to_string());
        meta.insert("run".to_string(), run.to_string());
        if !self.ema.is_empty() {
            meta.insert("ema_decay".to_string(), self.ema_decay.to_string());
        }
        Ok(safetensors::serialize(views, Some(meta))?)
    }

    /// Saves the state alone (see [`AdamW::to_bytes`]).
    pub fn save(&self, path: &Path, run: &str) -> Result<()> {
        write_atomic(path, &self.to_bytes(run)?)
    }

    /// The `run` arguments stored by [`AdamW::to_bytes`], if any.
    pub fn stored_run(path: &Path) -> Result<Option<String>> {
        let bytes =
            std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        Self::run_of(&bytes).with_context(|| format!("in optimiser state {}", path.display()))
    }

    /// The run string stored in serialised state ([`AdamW::to_bytes`]).
    pub fn run_of(bytes: &[u8]) -> Result<Option<String>> {
        let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)?;
        Ok(meta.metadata().as_ref().and_then(|m| m.get("run")).cloned())
    }

    /// Loads state saved by [`AdamW::save`] for weights `w`.
    pub fn load(path: &Path, w: &Weights) -> Result<Self> {
        let bytes =
            std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        Self::from_bytes(&bytes, w)
            .with_context(|| format!("in optimiser state {}", path.display()))
    }

    /// [`AdamW::load`] from bytes.
    pub fn from_bytes(bytes: &[u8], w: &Weights) -> Result<Self> {
        let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)?;
        let t = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get("step"))
            .and_then(|s| s.parse().ok())
            .context("optimiser state has no step")?;
        let ema_decay: f64 = match meta.metadata().as_ref().and_then(|m| m.get("ema_decay")) {
            Some(d) => d.parse().context("optimiser state has a bad ema_decay")?,
            None => 0.0,
        };
        let st = safetensors::SafeTensors::deserialize(bytes)?;
        let mut s = AdamW::new(w)?;
        s.t = t;
        s.keep_average(w, ema_decay)?;
        for (pre, map) in [("m", &mut s.m), ("v", &mut s.v), ("e", &mut s.ema)] {
            for (n, t) in map.iter_mut() {
                let name = format!("{pre}.{n}");
                if pre != "e" && !st.names().iter().any(|stored| **stored == name) {
                    continue; // all zero (not stored): `t` is zeros already
                }
                let tv = st
                    .tensor(&name)
                    .with_context(|| format!("optimiser state lacks {pre}.{n}"))?;
                let vals: Vec<f32> = tv
                    .data()
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect();
                *t = Tensor::from_vec(vals, t.dims(), &Device::Cpu)?;
            }
        }
        Ok(s)
    }
}

/// Learning rate at `step` (0-based) of `total`: linear warm-up, then linear decay.
pub fn learning_rate(base: f64, step: u64, warmup: u64, total: u64) -> f64 {
    if step < warmup {
        base * (step + 1) as f64 / warmup as f64
    } else {
        base * (1.0 - (step - warmup) as f64 / (total.saturating_sub(warmup)).max(1) as f64)
            .max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::{Inject, Input, Reference};
    use crate::training::step::{
        loss, train_example, train_scene_seed, TEST_SEEDS, TRAIN_RANGE, TRAIN_SEEDS, VAL_SEEDS,
    };
    use corrdepth_core::spec::Spec;

    #[test]
    fn schedule_warms_up_then_decays_to_zero() {
        assert!((learning_rate(1.0, 0, 10, 100) - 0.1).abs() < 1e-12);
        assert!((learning_rate(1.0, 9, 10, 100) - 1.0).abs() < 1e-12);
        assert!((learning_rate(1.0, 55, 10, 100) - 0.5).abs() < 1e-12);
        assert_eq!(learning_rate(1.0, 100, 10, 100), 0.0);
    }

    /// Two steps from the same seed give the same losses and weights (a rerun
    /// reproduces the logged curve), the optimiser state survives a save/load, and
    /// the training data ranges are disjoint from validation and test.
    #[test]
    fn seeded_steps_reproduce_and_state_round_trips() {
        let spec = Spec::TINY;
        let (w_, h_) = (spec.width as usize, spec.height as usize);
        let run = || -> (Vec<f32>, Weights, AdamW) {
            let w = Weights::init(&spec, 9).unwrap();
            let mut opt = AdamW::new(&w).unwrap();
            let mut losses = vec![];
            for step in 0..2 {
                let ex = train_example(w_, h_, 2, 9, step);
                let input = Input {
                    images: ex.images.iter().map(|v| v.as_slice()).collect(),
                    k: ex.k.clone(),
                    poses: ex.poses.clone(),
                };
                let out = Reference::for_training(&w)
                    .forward(&input, &Inject::default())
                    .unwrap();
                let (l, _, _) = loss(&out, &ex, w_, h_).unwrap();
                losses.push(l.to_scalar::<f32>().unwrap());
                opt.step(&w, &l.backward().unwrap(), 6e-4).unwrap();
            }
            (losses, w, opt)
        };
        let (a, wa, oa) = run();
        let (b, wb, _) = run();
        assert_eq!(a, b);
        assert!(wa.to_bytes().unwrap() == wb.to_bytes().unwrap());
        let dir = tempfile::tempdir().unwrap();
        oa.save(&dir.path().join("o.safetensors"), "test").unwrap();
        assert_eq!(
            AdamW::stored_run(&dir.path().join("o.safetensors"))
                .unwrap()
                .as_deref(),
            Some("test")
        );
        let back = AdamW::load(&dir.path().join("o.safetensors"), &wa).unwrap();
        assert_eq!(back.t, 2);
        // The moments hold no autograd graph (else every step's graph would be kept).
        assert!(
            oa.m.values().chain(oa.v.values()).all(|t| !t.track_op()),
            "optimiser state tracks ops"
        );
        let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for n in oa.m.keys() {
            assert_eq!(flat(&oa.m[n]), flat(&back.m[n]), "m.{n}");
            assert_eq!(flat(&oa.v[n]), flat(&back.v[n]), "v.{n}");
        }
        // The generated training seeds stay in their range, below validation and test.
        for step in 0..1000 {
            let (s, _) = train_scene_seed(9, step);
            assert!((TRAIN_SEEDS..VAL_SEEDS).contains(&s));
        }
        const { assert!(TRAIN_SEEDS + TRAIN_RANGE <= VAL_SEEDS && VAL_SEEDS + 1_000_000 <= TEST_SEEDS) };
    }

    /// All-zero moments (a frozen parameter's) are not stored, and load back as
    /// zeros: a fresh state's file holds no tensor, and the loaded state equals it.
    #[test]
    fn zero_moments_are_left_out_and_read_back() {
        let w = Weights::init(&Spec::TINY, 5).unwrap();
        let fresh = AdamW::new(&w).unwrap();
        let bytes = fresh.to_bytes("frozen").unwrap();
        let stored = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        assert!(stored.names().is_empty(), "zero moments were stored");
        let back = AdamW::from_bytes(&bytes, &w).unwrap();
        for (a, b) in fresh
            .m
            .values()
            .chain(fresh.v.values())
            .zip(back.m.values().chain(back.v.values()))
        {
            assert_eq!(a.dims(), b.dims());
            let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            assert!(b.iter().all(|&x| x == 0.0));
        }
    }

    /// The moving average is ema_t = d·ema_{t-1} + (1 − d)·w_t from ema_0 = w_0,
    /// checked against that recurrence evaluated in f64 on the recorded weights;
    /// it survives a save/load, and `evaluated` hands it out as weights.
    #[test]
    fn moving_average_follows_its_recurrence_and_round_trips() {
        let w = Weights::init(&Spec::TINY, 4).unwrap();
        let mut opt = AdamW::new(&w).unwrap();
        let decay = 0.75;
        opt.keep_average(&w, decay).unwrap();
        let name = "fnet.stem.weight";
        let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let mut expected: Vec<f64> = flat(w.get(name).unwrap())
            .iter()
            .map(|&x| x as f64)
            .collect();
        for _ in 0..3 {
            // Any loss will do: the sum of squares of two tensors.
            let loss = (w.get(name).unwrap().sqr().unwrap().sum_all().unwrap()
                + w.get("fnet.stem.bias").unwrap().sum_all().unwrap())
            .unwrap();
            assert!(opt.step(&w, &loss.backward().unwrap(), 1e-2).unwrap());
            for (e, x) in expected.iter_mut().zip(flat(w.get(name).unwrap())) {
                *e = decay * *e + (1.0 - decay) * x as f64;
            }
        }
        let got = flat(&opt.average()[name]);
        let scale = expected.iter().fold(0f64, |m, x| m.max(x.abs()));
        // Three f32 updates, each rounding twice: well under 8 ulps of the largest value.
        for (g, e) in got.iter().zip(&expected) {
            assert!(
                (*g as f64 - e).abs() <= 8.0 * f32::EPSILON as f64 * scale,
                "{g} vs {e}"
            );
        }
        assert_ne!(
            got,
            flat(w.get(name).unwrap()),
            "the average is not the weights"
        );
        let back = AdamW::from_bytes(&opt.to_bytes("run").unwrap(), &w).unwrap();
        assert_eq!(back.ema_decay, decay);
        assert_eq!(flat(&back.average()[name]), got);
        let evaluated = back.evaluated(&w).unwrap();
        assert_eq!(flat(evaluated.get(name).unwrap()), got);
        // Without an average, the evaluated weights are the weights.
        let plain = AdamW::new(&w).unwrap();
        let plain_back = AdamW::from_bytes(&plain.to_bytes("run").unwrap(), &w).unwrap();
        assert!(plain_back.average().is_empty() && plain_back.ema_decay == 0.0);
        assert_eq!(
            flat(plain.evaluated(&w).unwrap().get(name).unwrap()),
            flat(w.get(name).unwrap())
        );
    }
}
