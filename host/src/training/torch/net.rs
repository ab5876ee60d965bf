//! The network's forward pass on libtorch, mirroring [`crate::reference::Reference`]
//! step for step (see its module docs for the pipeline and where gradients stop).

use super::Precision;
use crate::reference::{cameras, lookup_taps, up_matrix_values, Input};
use crate::weights::Weights;
use anyhow::{ensure, Context, Result};
use corrdepth_core::corr::{CHANNELS, LEVELS, WINDOW_LEN};
use corrdepth_core::geometry::{reproject, triangulate_map, TriangulationConfig};
use corrdepth_core::spec::{graph, wiring, Arch, GruKind, Norm, Spec};
use corrdepth_core::Kernel;
use std::collections::BTreeMap;
use tch::{Device, Kind, Tensor};

/// The network's parameters on one device.
pub struct TorchNet {
    /// The spec.
    pub spec: Spec,
    /// `{layer}.weight` / `{layer}.bias` (trainable leaves when made for training).
    pub params: BTreeMap<String, Tensor>,
    /// Where the tensors live.
    pub device: Device,
    /// Convolution arithmetic.
    pub precision: Precision,
}

/// What training and the equivalence test need of one forward pass.
pub struct TorchOutput {
    /// `fnet` outputs, `[views + 1, D, h, w]`.
    pub features: Tensor,
    /// Context features F1 (1/2), F2 (1/4), F3 (1/8).
    pub context: [Tensor; 3],
    /// Per source view, the pyramid levels `[n, 1, h_l, w_l]`.
    pub pyramids: Vec<Vec<Tensor>>,
    /// Per source view, the flow after each iteration, `[1, 2, h, w]`.
    pub flows: Vec<Vec<Tensor>>,
    /// Triangulated, filled initial depth at 1/8 (metres).
    pub init_depth: Vec<f32>,
    /// Depth at 1/8 after each refinement iteration, `[1, 1, h, w]`.
    pub depths: Vec<Tensor>,
    /// Depth after each upsampling stage (1/4, 1/2, 1/1).
    pub up_depths: Vec<Tensor>,
}

/// A tensor's values as f32 (any kind, any device).
pub fn values(t: &Tensor) -> Result<Vec<f32>> {
    let flat = t
        .f_to_kind(Kind::Float)?
        .f_to_device(Device::Cpu)?
        .f_flatten(0, -1)?;
    Ok(Vec::<f32>::try_from(&flat)?)
}

/// Named values of the graph (see [`corrdepth_core::spec::Wiring`]).
type Values = std::collections::HashMap<&'static str, Tensor>;

fn value<'v>(values: &'v Values, name: &str) -> Result<&'v Tensor> {
    values
        .get(name)
        .with_context(|| format!("the graph has no value `{name}` yet"))
}

/// `names`' values concatenated along channels.
fn concat(values: &Values, names: &[&str]) -> Result<Tensor> {
    let parts = names
        .iter()
        .map(|n| value(values, n))
        .collect::<Result<Vec<_>>>()?;
    Ok(match parts.as_slice() {
        [one] => one.shallow_clone(),
        many => Tensor::f_cat(many, 1)?,
    })
}

/// Instance normalisation of `[b, c, h, w]` per sample and channel (biased
/// variance, epsilon 1e-5, no affine), as [`crate::raft`]'s.
fn instance_norm(x: &Tensor) -> Result<Tensor> {
    let dims = [2i64, 3].as_slice();
    let mean = x.f_mean_dim(dims, true, Kind::Float)?;
    let centred = x - mean;
    let var = centred.f_square()?.f_mean_dim(dims, true, Kind::Float)?;
    Ok(centred / (var + 1e-5).f_sqrt()?)
}

/// `sigmoid(x) = (1 + tanh(x / 2)) / 2`, as in the reference.
fn sigmoid(x: &Tensor) -> Result<Tensor> {
    Ok(((x * 0.5).f_tanh()? + 1.0) * 0.5)
}

impl TorchNet {
    /// The parameters of `w` copied to `device`; `train` makes them trainable leaves.
    pub fn from_weights(
        w: &Weights,
        device: Device,
        precision: Precision,
        train: bool,
    ) -> Result<Self> {
        let mut params = BTreeMap::new();
        for (name, var) in &w.vars {
            let t = var.as_tensor();
            let shape: Vec<i64> = t.dims().iter().map(|&d| d as i64).collect();
            let v = t.flatten_all()?.to_vec1::<f32>()?;
            let tt = Tensor::f_from_slice(&v)?
                .f_reshape(&shape)?
                .f_to_device(device)?;
            params.insert(name.clone(), tt.set_requires_grad(train));
        }
        Ok(TorchNet {
            spec: w.spec,
            params,
            device,
            precision,
        })
    }

    /// Copies the parameters into `w` (same names and shapes).
    pub fn write_into(&self, w: &Weights) -> Result<()> {
        for (name, var) in &w.vars {
            let t = self
                .params
                .get(name)
                .with_context(|| format!("torch net has no `{name}`"))?;
            let v = values(t)?;
            let c = candle_core::Tensor::from_vec(
                v,
                var.as_tensor().dims(),
                &candle_core::Device::Cpu,
            )?;
            var.set(&c)?;
        }
        Ok(())
    }

    /// A handle on the same parameters (no copy), for a worker thread.
    pub fn share(&self) -> TorchNet {
        TorchNet {
            spec: self.spec,
            params: self
                .params
                .iter()
                .map(|(n, t)| (n.clone(), t.shallow_clone()))
                .collect(),
            device: self.device,
            precision: self.precision,
        }
    }

    fn param(&self, name: &str) -> Result<&Tensor> {
        self.params
            .get(name)
            .with_context(|| format!("weights have no tensor `{name}`"))
    }

    fn tensor(&self, v: &[f32], shape: &[i64]) -> Result<Tensor> {
        Ok(Tensor::f_from_slice(v)?
            .f_reshape(shape)?
            .f_to_device(self.device)?)
    }

    /// Convolution `name` with "same" padding and `stride`.
    fn conv(&self, name: &str, x: &Tensor, stride: i64) -> Result<Tensor> {
        let k = self.param(&format!("{name}.weight"))?;
        let b = self.param(&format!("{name}.bias"))?;
        let size = k.size();
        let pad = [size[2] / 2, size[3] / 2];
        Ok(match self.precision {
            Precision::F32 => x.f_conv2d(k, Some(b), [stride, stride], pad, [1, 1], 1)?,
            Precision::Bf16 => {
                // NHWC strides (channels-last: oneDNN's preferred bf16 layout),
                // made by a permute round trip since tch has no memory-format call.
                let bf = Kind::BFloat16;
                let nhwc = |t: &Tensor| -> Result<Tensor> {
                    Ok(t.f_to_kind(bf)?
                        .f_permute([0, 2, 3, 1])?
                        .f_contiguous()?
                        .f_permute([0, 3, 1, 2])?)
                };
                nhwc(x)?
                    .f_conv2d(
                        &nhwc(k)?,
                        Some(b.f_to_kind(bf)?),
                        [stride, stride],
                        pad,
                        [1, 1],
                        1,
                    )?
                    .f_to_kind(Kind::Float)?
            }
        })
    }

    fn relu_conv(&self, name: &str, x: &Tensor, stride: i64) -> Result<Tensor> {
        Ok(self.conv(name, x, stride)?.f_relu()?)
    }

    /// Encoder `prefix` interpreted from the layer table, as
    /// [`crate::reference::Reference`] does: every value it makes, by name.
    fn encoder(&self, prefix: &str, image: &Tensor) -> Result<Values> {
        let mut values = Values::from([("image", image.shallow_clone())]);
        self.run_layers(prefix, &mut values)?;
        Ok(values)
    }

    /// Runs, in table order, every layer whose name starts with `prefix` and a dot.
    fn run_layers(&self, prefix: &str, values: &mut Values) -> Result<()> {
        for (l, w) in graph(&self.spec).iter() {
            let inside = l
                .name
                .strip_prefix(prefix)
                .is_some_and(|r| r.starts_with('.'));
            if !inside {
                continue;
            }
            let x = concat(values, w.inputs)?;
            let mut y = self.conv(l.name, &x, l.stride as i64)?;
            if w.norm == Norm::Instance {
                y = instance_norm(&y)?;
            }
            if w.relu {
                y = y.f_relu()?;
            }
            if let Some((skip, block)) = w.skip {
                let sum = (value(values, skip)? + &y).f_relu()?;
                values.insert(block, sum);
            }
            values.insert(l.name, y);
        }
        Ok(())
    }

    fn gru_pass(&self, prefix: &str, suffix: &str, h: &Tensor, x: &Tensor) -> Result<Tensor> {
        let hx = Tensor::f_cat(&[h, x], 1)?;
        let z = sigmoid(&self.conv(&format!("{prefix}.convz{suffix}"), &hx, 1)?)?;
        let r = sigmoid(&self.conv(&format!("{prefix}.convr{suffix}"), &hx, 1)?)?;
        let rhx = Tensor::f_cat(&[&(r * h), x], 1)?;
        let q = self
            .conv(&format!("{prefix}.convq{suffix}"), &rhx, 1)?
            .f_tanh()?;
        Ok(h + z * (q - h))
    }

    fn gru(&self, prefix: &str, h: &Tensor, x: &Tensor) -> Result<Tensor> {
        let h = self.gru_pass(prefix, "1", h, x)?;
        match self.spec.gru {
            GruKind::Conv => Ok(h),
            GruKind::SepConv => self.gru_pass(prefix, "2", &h, x),
        }
    }

    /// Pyramid levels and their flattened form (with a zero column) of `e`, `f` (`[D, h, w]`).
    fn pyramid(&self, e: &Tensor, f: &Tensor) -> Result<(Vec<Tensor>, Vec<Tensor>)> {
        let size = e.size();
        let (d, h, w) = (size[0], size[1], size[2]);
        let n = h * w;
        let et = e.f_reshape([d, n])?.f_tr()?;
        let fm = f.f_reshape([d, n])?;
        let c0 = (et.f_matmul(&fm)? / (d as f64).sqrt()).f_reshape([n, 1, h, w])?;
        let mut levels = vec![c0];
        for _ in 1..LEVELS {
            let prev = levels.last().context("level")?;
            let s = prev.size();
            let next = if s[2] >= 2 && s[3] >= 2 {
                prev.f_avg_pool2d([2, 2], [2, 2], [0, 0], false, true, None)?
            } else {
                Tensor::f_zeros([n, 1, s[2] / 2, s[3] / 2], (Kind::Float, self.device))?
            };
            levels.push(next);
        }
        let zero = Tensor::f_zeros([n, 1], (Kind::Float, self.device))?;
        let flat = levels
            .iter()
            .map(|lv| {
                let s = lv.size();
                Ok(Tensor::f_cat(&[&lv.f_reshape([n, s[2] * s[3]])?, &zero], 1)?.f_contiguous()?)
            })
            .collect::<Result<_>>()?;
        Ok((levels, flat))
    }

    /// The 196-channel lookup `[1, 196, h, w]` at level-0 positions `coords` (detached).
    fn lookup(
        &self,
        levels: &[Tensor],
        flat: &[Tensor],
        coords: &[f32],
        h: usize,
        w: usize,
    ) -> Result<Tensor> {
        let n = (h * w) as i64;
        let mut outs = Vec::with_capacity(LEVELS);
        for (l, (lv, fl)) in levels.iter().zip(flat).enumerate() {
            let s = lv.size();
            let (idx, wts) = lookup_taps(
                coords,
                l,
                s[2] as usize,
                s[3] as usize,
                self.spec.level_rule(),
            );
            let idx: Vec<i64> = idx.into_iter().map(i64::from).collect();
            let idx = Tensor::f_from_slice(&idx)?
                .f_reshape([n, (WINDOW_LEN * 4) as i64])?
                .f_to_device(self.device)?;
            let wts = self.tensor(&wts, &[n, WINDOW_LEN as i64, 4])?;
            let g = fl
                .f_gather(1, &idx, false)?
                .f_reshape([n, WINDOW_LEN as i64, 4])?;
            outs.push((g * wts).f_sum_dim_intlist([-1i64].as_slice(), false, Kind::Float)?);
        }
        Ok(Tensor::f_cat(&outs, 1)?
            .f_tr()?
            .f_contiguous()?
            .f_reshape([1, CHANNELS as i64, h as i64, w as i64])?)
    }

    /// Bilinear 2x upsampling of `[1, C, H, W]` by two matrix products.
    fn up2(&self, x: &Tensor) -> Result<Tensor> {
        let s = x.size();
        let (c, h, w) = (s[1], s[2], s[3]);
        let aw = self.tensor(&up_matrix_values(w as usize), &[2 * w, w])?;
        let ah = self.tensor(&up_matrix_values(h as usize), &[2 * h, h])?;
        let y = x.f_reshape([c * h, w])?.f_matmul(&aw.f_tr()?)?;
        let y = y
            .f_reshape([c, h, 2 * w])?
            .f_transpose(1, 2)?
            .f_contiguous()?
            .f_reshape([c * 2 * w, h])?;
        let y = y.f_matmul(&ah.f_tr()?)?;
        let y = y
            .f_reshape([c, 2 * w, 2 * h])?
            .f_transpose(1, 2)?
            .f_contiguous()?;
        Ok(y.f_reshape([1, c, 2 * h, 2 * w])?)
    }
}

impl TorchNet {
    /// Runs the network on `input` (the reference's [`Input`]).
    pub fn forward(&self, input: &Input<'_>) -> Result<TorchOutput> {
        let s = self.spec;
        let (wd, ht) = (s.width as usize, s.height as usize);
        let nv = s.views as usize;
        ensure!(
            input.images.len() == nv + 1 && input.k.len() == nv + 1 && input.poses.len() == nv + 1,
            "the spec needs {} images with one intrinsics and one pose each",
            nv + 1
        );
        for (i, im) in input.images.iter().enumerate() {
            ensure!(im.len() == wd * ht * 3, "image {i} is not {wd}x{ht} RGB");
        }
        let low = cameras(&input.k, &input.poses)?.scaled(8.0);
        let (h, w) = (s.low_h(), s.low_w());
        let n = h * w;

        // 1. Encoders (images enter as 2 rgb - 1).
        let imgs = input
            .images
            .iter()
            .map(|im| {
                Ok(self
                    .tensor(im, &[ht as i64, wd as i64, 3])?
                    .f_permute([2, 0, 1])?
                    * 2.0
                    - 1.0)
            })
            .collect::<Result<Vec<_>>>()?;
        let batch = Tensor::f_stack(&imgs, 0)?;
        let features = value(&self.encoder("fnet", &batch)?, s.feature_output())?.shallow_clone();
        let ref_img = batch.f_narrow(0, 0, 1)?;
        let cnet = self.encoder("cnet", &ref_img)?;
        let [f1, f2, c8, out] = s
            .context_taps()
            .map(|n| value(&cnet, n).map(Tensor::shallow_clone));
        let (f1, f2) = (f1?, f2?);
        // The depth stage's [hidden | context] and the flow stage's source (see
        // the reference's `Encoded`).
        let (f3, c8) = match s.arch {
            Arch::Plain => (out?, c8?),
            Arch::RaftSmall => (self.conv("depth.ctx", &c8?, 1)?, out?),
        };

        // 2. Pyramids.
        let e = features.f_get(0)?;
        let pyramids = (0..nv)
            .map(|k| self.pyramid(&e, &features.f_get(k as i64 + 1)?))
            .collect::<Result<Vec<_>>>()?;

        // 3. Flow initialisation and triangulation.
        let (flows, matches) = self.flow_init(&pyramids, &c8, h, w)?;
        let mut init_depth = vec![0.0f32; n];
        let mut init_flags = vec![0u8; n];
        let mref: Vec<&[f32]> = matches.iter().map(Vec::as_slice).collect();
        triangulate_map(
            Kernel::Simd,
            w,
            h,
            &low.k_ref,
            &low.sources,
            &mref,
            &TriangulationConfig::default(),
            &mut init_depth,
            &mut init_flags,
        )
        .map_err(|e| anyhow::anyhow!("triangulation: {e}"))?;

        // 4. Depth refinement on log-depth.
        let (logd, depths) = self.refine(&pyramids, &f3, &init_depth, &low, h, w)?;

        // 5. Upsampling.
        let context = [f1, f2, f3];
        let up_depths = self.upsample(&logd, &context, &ref_img)?;
        Ok(TorchOutput {
            features,
            context,
            pyramids: pyramids.into_iter().map(|p| p.0).collect(),
            flows,
            init_depth,
            depths,
            up_depths,
        })
    }

    /// Flow initialisation per view from zero flow: (flows per iteration, matches).
    #[allow(clippy::type_complexity)]
    fn flow_init(
        &self,
        pyramids: &[(Vec<Tensor>, Vec<Tensor>)],
        c8: &Tensor,
        h: usize,
        w: usize,
    ) -> Result<(Vec<Vec<Tensor>>, Vec<Vec<f32>>)> {
        let s = self.spec;
        let n = h * w;
        let grid: Vec<f32> = (0..n)
            .flat_map(|p| [(p % w) as f32, (p / w) as f32])
            .collect();
        let to_matches = |fl: &[f32]| -> Vec<f32> {
            (0..n)
                .flat_map(|p| [grid[2 * p] + fl[p], grid[2 * p + 1] + fl[n + p]])
                .collect()
        };
        let (fh, fc) = (s.flow_hidden as i64, s.flow_context as i64);
        let fctx = match s.arch {
            Arch::Plain => self.conv("flow.ctx", c8, 1)?,
            Arch::RaftSmall => c8.shallow_clone(),
        };
        let gates = wiring(&s, "flow.gru.convz1").context("no flow GRU")?;
        let hidden0 = fctx.f_narrow(1, 0, fh)?.f_tanh()?;
        let context = fctx.f_narrow(1, fh, fc)?.f_relu()?;
        let mut flows = Vec::new();
        let mut matches = Vec::new();
        for (levels, flat) in pyramids {
            let mut hidden = hidden0.shallow_clone();
            let mut flow = Tensor::f_zeros([1, 2, h as i64, w as i64], (Kind::Float, self.device))?;
            let mut per_iter = Vec::new();
            for _ in 0..s.flow_iters {
                flow = flow.f_detach()?;
                let coords = to_matches(&values(&flow)?);
                let corr = self.lookup(levels, flat, &coords, h, w)?;
                let mut values = Values::from([
                    ("flow.corr", corr),
                    ("flow", flow.shallow_clone()),
                    ("flow.context", context.shallow_clone()),
                ]);
                self.run_layers("flow.menc", &mut values)?;
                let x = concat(&values, &gates.inputs[1..])?;
                hidden = self.gru("flow.gru", &hidden, &x)?;
                let delta = self.conv(
                    "flow.head.conv2",
                    &self.relu_conv("flow.head.conv1", &hidden, 1)?,
                    1,
                )?;
                // Out of place (`f_add`): an in-place `+=` would overwrite a tensor the
                // autograd graph and `per_iter` still hold.
                flow = flow.f_add(&delta)?;
                per_iter.push(flow.shallow_clone());
            }
            matches.push(to_matches(&values(&flow)?));
            flows.push(per_iter);
        }
        Ok((flows, matches))
    }

    /// Depth refinement from the triangulated depth: (final log-depth, depth per iteration).
    fn refine(
        &self,
        pyramids: &[(Vec<Tensor>, Vec<Tensor>)],
        f3: &Tensor,
        init_depth: &[f32],
        low: &corrdepth_core::geometry::Cameras,
        h: usize,
        w: usize,
    ) -> Result<(Tensor, Vec<Tensor>)> {
        let s = self.spec;
        let n = h * w;
        let (hd, cd) = (s.hidden as i64, s.context as i64);
        let mut hidden = f3.f_narrow(1, 0, hd)?.f_tanh()?;
        let context = f3.f_narrow(1, hd, cd)?.f_relu()?;
        let shape = [1, 1, h as i64, w as i64];
        let log0: Vec<f32> = init_depth.iter().map(|d| d.max(1e-3).ln()).collect();
        let mut logd = self.tensor(&log0, &shape)?;
        let mut depths = Vec::new();
        let mut xy = vec![0.0f32; 2 * n];
        let mut front = vec![0u8; n];
        for _ in 0..s.depth_iters {
            logd = logd.f_detach()?;
            let dvals = values(&logd.f_exp()?)?;
            let mut sum: Option<Tensor> = None;
            let mut count = vec![0.0f32; n];
            for (k, (levels, flat)) in pyramids.iter().enumerate() {
                reproject(
                    Kernel::Simd,
                    &dvals,
                    w,
                    h,
                    &low.k_ref,
                    &low.sources[k],
                    &mut xy,
                    &mut front,
                )
                .map_err(|e| anyhow::anyhow!("reprojection: {e}"))?;
                let mask: Vec<f32> = front.iter().map(|&f| f as f32).collect();
                for (c, m) in count.iter_mut().zip(&mask) {
                    *c += m;
                }
                let v = self.lookup(levels, flat, &xy, h, w)? * self.tensor(&mask, &shape)?;
                sum = Some(match sum {
                    Some(acc) => acc + v,
                    None => v,
                });
            }
            let inv: Vec<f32> = count
                .iter()
                .map(|&c| if c > 0.0 { 1.0 / c } else { 0.0 })
                .collect();
            let fused = sum.context("no views")? * self.tensor(&inv, &shape)?;
            let c = self.relu_conv(
                "depth.cenc.conv2",
                &self.relu_conv("depth.cenc.conv1", &fused, 1)?,
                1,
            )?;
            let d = self.relu_conv(
                "depth.denc.conv2",
                &self.relu_conv("depth.denc.conv1", &logd, 1)?,
                1,
            )?;
            hidden = self.gru(
                "depth.gru",
                &hidden,
                &Tensor::f_cat(&[&c, &d, &context], 1)?,
            )?;
            let delta = self.conv(
                "depth.head.conv2",
                &self.relu_conv("depth.head.conv1", &hidden, 1)?,
                1,
            )?;
            logd = logd.f_add(&delta)?;
            depths.push(logd.f_exp()?);
        }
        Ok((logd, depths))
    }

    /// The upsampling module, as [`crate::reference::Reference::upsample`].
    fn upsample(
        &self,
        logd: &Tensor,
        context: &[Tensor; 3],
        image: &Tensor,
    ) -> Result<Vec<Tensor>> {
        let [f1, f2, f3] = context;
        let skips = [f2, f1, image];
        let mut feat = f3.shallow_clone();
        let mut logd = logd.shallow_clone();
        let mut up_depths = Vec::new();
        for (i, skip) in skips.iter().enumerate() {
            let p = format!("up.s{}", i + 1);
            let lu = self.up2(&logd)?;
            let fu = self.up2(&feat)?;
            let x = Tensor::f_cat(&[&lu, &fu, *skip], 1)?;
            let x = self.relu_conv(&format!("{p}.fuse1"), &x, 1)?;
            feat = self.relu_conv(&format!("{p}.fuse2"), &x, 1)?;
            let delta = self.conv(
                &format!("{p}.head2"),
                &self.relu_conv(&format!("{p}.head1"), &feat, 1)?,
                1,
            )?;
            logd = lu + delta;
            up_depths.push(logd.f_exp()?);
        }
        Ok(up_depths)
    }
}
