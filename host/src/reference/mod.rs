//! The float reference network on `candle-core` (CPU, f32), for both specs from one
//! code path driven by [`Spec`] and the layer table of [`corrdepth_core::spec`].
//!
//! # Pipeline (module docs of `corrdepth_core::spec` list the layers)
//! [`Reference::forward`] runs one method per stage, in the order of the core
//! engine's stages (`corrdepth_core::engine`): `encode` (1), `pyramids` (2),
//! `flow_init` and `triangulate` (3), `refine` (4), [`Reference::upsample`] (5).
//!
//! 1. `fnet` on every image (batched), `cnet` on the reference: F1 (1/2), F2
//!    (1/4), F3 (1/8) = [hidden | context]; hidden state `tanh`, context `relu`.
//!    Images enter as `2 * rgb - 1`.
//! 2. Correlation pyramid per source view: `E^T E_k / sqrt(D)` by matmul, then
//!    `avg_pool2d(2)` three times (floor). The lookup gathers the four bilinear
//!    neighbours of each of the 7x7 window positions from the flattened level with
//!    a zero column for "outside", in the core's channel order
//!    (`49 l + 7 (dx + 3) + (dy + 3)`) and with the core's level-centre rule
//!    (`(c + 0.5) / 2^l - 0.5`).
//! 3. Flow initialisation per view, RAFT-style from zero flow; the matches
//!    `p + flow` are triangulated with the core's closed form
//!    ([`corrdepth_core::geometry::triangulate_map`], same validity flags and fill
//!    rule as on the device) on the 1/8-resolution cameras.
//! 4. Depth refinement on log-depth `L = ln D`: per iteration the core reprojects
//!    `exp(L)` into every view, the lookups are fused by the mean over the views in
//!    front, encoded with `L`, and the GRU's head predicts `ΔL`: `L <- L + ΔL`
//!    (a multiplicative depth update, scale-free across scenes).
//! 5. Three 2x stages upsample `L` and the features bilinearly (the project's
//!    pixel-centre rule, border clamped) and add a predicted `ΔL`.
//!
//! # Gradients
//! The graph is differentiable with candle's autograd wherever training needs it:
//! encoders, correlation values, GRUs, heads, upsampler. Stopped, as in RAFT: the
//! sampling coordinates of every lookup (the flow and the reprojection are
//! detached at the start of each iteration, so each iteration's update is trained
//! by the sequence loss at that iteration), the triangulated initial depth, and the
//! log-depth entering each refinement iteration.

mod flow;
mod lookup;
mod memory;
mod upsample;

use crate::ops::{conv_same, instance_norm};
use memory::MEMORY_LIMIT;

use crate::weights::Weights;
use anyhow::{ensure, Context, Result};
use candle_core::{Device, Tensor};
use corrdepth_core::geometry::{
    reproject, triangulate_map, Cameras, Intrinsics, Pose, TriangulationConfig, TriangulationStats,
};
use corrdepth_core::spec::{graph, Arch, GruKind, Norm, Spec};
use corrdepth_core::Kernel;
pub use lookup::{lookup_taps, RefPyramid};
pub use memory::{memory_estimate, set_memory_limit, DEFAULT_MEMORY_LIMIT};
pub use upsample::up_matrix_values;

/// One inference's input, at the spec's resolution.
pub struct Input<'a> {
    /// Images, reference first, RGB in `[0, 1]`, HWC, `width x height` of the spec.
    pub images: Vec<&'a [f32]>,
    /// Intrinsics per image (full resolution), reference first.
    pub k: Vec<[f64; 4]>,
    /// Camera-to-world poses, reference first.
    pub poses: Vec<[[f64; 4]; 4]>,
}

/// Optional replacements of network stages, for tests and baselines.
#[derive(Default)]
pub struct Inject {
    /// Per source view, the 1/8-resolution matches `(x, y)` of every reference
    /// pixel (`2 * h * w`), used instead of the flow network's output.
    pub matches: Option<Vec<Vec<f32>>>,
}

/// Every intermediate of one inference (tensors are `[1, C, H, W]` unless stated).
pub struct Output {
    /// `fnet` outputs, `[views + 1, D, h, w]`.
    pub features: Tensor,
    /// The reference image as the network sees it, `[1, 3, H, W]` in [-1, 1].
    pub image: Tensor,
    /// Context features F1 (1/2), F2 (1/4), F3 (1/8).
    pub context: [Tensor; 3],
    /// Per source view, the correlation pyramid.
    pub pyramids: Vec<RefPyramid>,
    /// Per source view, the flow after each iteration, `[1, 2, h, w]` (x, y).
    pub flows: Vec<Vec<Tensor>>,
    /// Per source view, the matches that were triangulated (`2 * h * w`).
    pub matches: Vec<Vec<f32>>,
    /// Triangulated, filled initial depth at 1/8 (metres, `h * w`).
    pub init_depth: Vec<f32>,
    /// Triangulation flags (`corrdepth_core::geometry::flags`).
    pub init_flags: Vec<u8>,
    /// Triangulation counts.
    pub init_stats: TriangulationStats,
    /// Depth at 1/8 after each refinement iteration, `[1, 1, h, w]`, metres.
    pub depths: Vec<Tensor>,
    /// Depth after each upsampling stage (1/4, 1/2, 1/1), metres.
    pub up_depths: Vec<Tensor>,
}

impl Output {
    /// The final full-resolution depth, metres, row-major.
    pub fn depth(&self) -> Result<Vec<f32>> {
        let d = self.up_depths.last().context("no upsampling output")?;
        Ok(d.flatten_all()?.to_vec1::<f32>()?)
    }
}

/// The reference network: weights plus the forward pass.
pub struct Reference<'w> {
    w: &'w Weights,
    spec: Spec,
    dev: Device,
    /// Record the autograd graph (training); otherwise the weights enter detached
    /// and intermediates are freed as soon as they are used.
    train: bool,
}

/// The 1/8 grid the flow and depth iterations run on.
struct LowGrid {
    /// Rows of the grid (cells).
    height: usize,
    /// Columns of the grid (cells).
    width: usize,
    /// The cameras scaled to the grid (intrinsics in 1/8-resolution pixels).
    cameras: Cameras,
}

impl LowGrid {
    /// Cells of the grid, `height * width`.
    fn cells(&self) -> usize {
        self.height * self.width
    }
}

/// The encoders' outputs (stage 1).
struct Encoded {
    /// `fnet` outputs, `[views + 1, D, h, w]`, reference first.
    features: Tensor,
    /// The reference image as the network sees it, `[1, 3, H, W]` in [-1, 1].
    image: Tensor,
    /// `cnet`'s F1 (1/2), F2 (1/4) and F3 (1/8, the depth stage's [hidden |
    /// context]: `cnet.out`, or `depth.ctx` on [`Arch::RaftSmall`]).
    context: [Tensor; 3],
    /// Where the flow stage's [hidden | context] comes from: `cnet`'s last
    /// residual block at 1/8, the input of `flow.ctx` (plain), or `cnet`'s output
    /// itself (RAFT-small).
    flow_features: Tensor,
}

/// Named values of the graph (see [`corrdepth_core::spec::Wiring`]).
type Values = std::collections::HashMap<&'static str, Tensor>;

/// The value `name` of `values`.
fn value<'v>(values: &'v Values, name: &str) -> Result<&'v Tensor> {
    values
        .get(name)
        .with_context(|| format!("the graph has no value `{name}` yet"))
}

/// `names`' values concatenated along channels (one name: the value itself).
fn concat(values: &Values, names: &[&str]) -> Result<Tensor> {
    let parts = names
        .iter()
        .map(|n| value(values, n))
        .collect::<Result<Vec<_>>>()?;
    Ok(match parts.as_slice() {
        [one] => (*one).clone(),
        many => Tensor::cat(many, 1)?,
    })
}

/// The triangulated initial depth (stage 3).
struct InitialDepth {
    /// Filled depth at 1/8, metres, `h * w`.
    depth: Vec<f32>,
    /// Flags per cell (`corrdepth_core::geometry::flags`).
    flags: Vec<u8>,
    /// Counts.
    stats: TriangulationStats,
}

/// The depth refinement's outputs (stage 4).
struct Refined {
    /// Depth after each iteration, `[1, 1, h, w]`, metres.
    depths: Vec<Tensor>,
    /// The final log-depth `ln D`, `[1, 1, h, w]` (the initial one when there are
    /// no iterations), the upsampler's input.
    log_depth: Tensor,
}

/// Triangulates the per-view `matches` with the core's closed form on the 1/8
/// cameras (same validity flags and fill rule as on the device).
fn triangulate(low: &LowGrid, matches: &[Vec<f32>]) -> Result<InitialDepth> {
    let n = low.cells();
    let mut depth = vec![0.0f32; n];
    let mut flags = vec![0u8; n];
    let views: Vec<&[f32]> = matches.iter().map(|m| m.as_slice()).collect();
    let stats = triangulate_map(
        Kernel::Simd,
        low.width,
        low.height,
        &low.cameras.k_ref,
        &low.cameras.sources,
        &views,
        &TriangulationConfig::default(),
        &mut depth,
        &mut flags,
    )
    .map_err(|e| anyhow::anyhow!("triangulation: {e}"))?;
    Ok(InitialDepth {
        depth,
        flags,
        stats,
    })
}

/// `sigmoid(x) = (1 + tanh(x / 2)) / 2`: no overflow of `exp` for large |x|, so the
/// gradient stays finite.
fn sigmoid(x: &Tensor) -> Result<Tensor> {
    Ok(((x * 0.5)?.tanh()? + 1.0)?.affine(0.5, 0.0)?)
}

impl<'w> Reference<'w> {
    /// A reference network over `w` for inference (CPU, no autograd graph).
    pub fn new(w: &'w Weights) -> Self {
        Reference {
            w,
            spec: w.spec,
            dev: Device::Cpu,
            train: false,
        }
    }

    /// A reference network that records the autograd graph (for training).
    pub fn for_training(w: &'w Weights) -> Self {
        Reference {
            train: true,
            ..Self::new(w)
        }
    }

    /// Convolution `name` of the layer table with "same" padding and `stride`.
    pub(crate) fn conv(&self, name: &str, x: &Tensor, stride: usize) -> Result<Tensor> {
        let (k, b) = (
            self.w.get(&format!("{name}.weight"))?,
            self.w.get(&format!("{name}.bias"))?,
        );
        let (k, b) = if self.train {
            (k.clone(), b.clone())
        } else {
            (k.detach(), b.detach())
        };
        conv_same(x, &k, &b, stride)
    }

    fn relu_conv(&self, name: &str, x: &Tensor, stride: usize) -> Result<Tensor> {
        Ok(self.conv(name, x, stride)?.relu()?)
    }

    /// Encoder `p` (`fnet` or `cnet`) interpreted from the layer table
    /// ([`corrdepth_core::spec::graph`]: inputs, normalisation, relu, residual
    /// sums) on `image` `[b, 3, H, W]`: every value it makes, by name.
    fn encoder(&self, p: &str, image: &Tensor) -> Result<Values> {
        let mut values = Values::from([("image", image.clone())]);
        self.run_layers(p, &mut values)?;
        Ok(values)
    }

    /// Runs, in table order, every layer whose name starts with `prefix` and a
    /// dot, reading its inputs from `values` and adding its outputs (and its
    /// block's, for a residual block's last convolution) to them.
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
            let mut y = self.conv(l.name, &x, l.stride)?;
            if w.norm == Norm::Instance {
                y = instance_norm(&y)?;
            }
            if w.relu {
                y = y.relu()?;
            }
            if let Some((skip, block)) = w.skip {
                let sum = (value(values, skip)? + &y)?.relu()?;
                values.insert(block, sum);
            }
            values.insert(l.name, y);
        }
        Ok(())
    }

    fn gru_pass(&self, p: &str, suffix: &str, h: &Tensor, x: &Tensor) -> Result<Tensor> {
        let hx = Tensor::cat(&[h, x], 1)?;
        let z = sigmoid(&self.conv(&format!("{p}.convz{suffix}"), &hx, 1)?)?;
        let r = sigmoid(&self.conv(&format!("{p}.convr{suffix}"), &hx, 1)?)?;
        let rhx = Tensor::cat(&[&(r * h)?, x], 1)?;
        let q = self.conv(&format!("{p}.convq{suffix}"), &rhx, 1)?.tanh()?;
        // h' = (1 - z) h + z q = h + z (q - h)
        Ok((h + (z * (q - h)?)?)?)
    }

    /// ConvGRU (one pass) or SepConvGRU (1x5 pass then 5x1 pass), as in RAFT.
    fn gru(&self, p: &str, h: &Tensor, x: &Tensor) -> Result<Tensor> {
        let h = self.gru_pass(p, "1", h, x)?;
        match self.spec.gru {
            GruKind::Conv => Ok(h),
            GruKind::SepConv => self.gru_pass(p, "2", &h, x),
        }
    }

    /// Runs the network. `inject` replaces stages (see [`Inject`]). The stages run
    /// in the core engine's order (`corrdepth_core::engine`): encoders, correlation
    /// pyramids, flow initialisation and triangulation, depth refinement,
    /// upsampling.
    pub fn forward(&self, input: &Input<'_>, inject: &Inject) -> Result<Output> {
        self.check_input(input)?;
        let cameras = cameras(&input.k, &input.poses)?;
        let low = LowGrid {
            height: self.spec.low_h(),
            width: self.spec.low_w(),
            cameras: cameras.scaled(8.0),
        };
        let encoded = self.encode(input)?;
        let pyramids = self.pyramids(&encoded.features)?;
        let flow = self.flow_init(&low, &pyramids, &encoded.flow_features, inject)?;
        let initial = triangulate(&low, &flow.matches)?;
        let [_, _, f3] = &encoded.context;
        let refined = self.refine(&low, &pyramids, f3, &initial.depth)?;
        let up_depths = self.upsample(&refined.log_depth, &encoded.context, &encoded.image)?;
        Ok(Output {
            features: encoded.features,
            image: encoded.image,
            context: encoded.context,
            pyramids,
            flows: flow.flows,
            matches: flow.matches,
            init_depth: initial.depth,
            init_flags: initial.flags,
            init_stats: initial.stats,
            depths: refined.depths,
            up_depths,
        })
    }

    /// Checks `input` against the spec: `views + 1` images of `width x height` RGB,
    /// one intrinsics and one pose per image.
    fn check_input(&self, input: &Input<'_>) -> Result<()> {
        let s = self.spec;
        let (need, limit) = (
            memory_estimate(&s),
            MEMORY_LIMIT.load(std::sync::atomic::Ordering::Relaxed),
        );
        ensure!(
            need <= limit,
            "the {}x{} spec needs about {:.1} GiB in the reference backend, above the limit of {:.1} GiB (--memory-limit raises it)",
            s.width,
            s.height,
            need as f64 / (1u64 << 30) as f64,
            limit as f64 / (1u64 << 30) as f64
        );
        let (wd, ht) = (s.width as usize, s.height as usize);
        let nv = s.views as usize;
        ensure!(
            input.images.len() == nv + 1,
            "the spec needs {} images (reference + {nv} sources), got {}",
            nv + 1,
            input.images.len()
        );
        ensure!(
            input.k.len() == nv + 1 && input.poses.len() == nv + 1,
            "one intrinsics and one pose per image"
        );
        for (i, im) in input.images.iter().enumerate() {
            ensure!(
                im.len() == wd * ht * 3,
                "image {i} has {} values, the spec's {wd}x{ht} RGB needs {}",
                im.len(),
                wd * ht * 3
            );
        }
        Ok(())
    }

    /// Stage 1, the encoders: `fnet` on every image (batched), `cnet` on the
    /// reference. Images (RGB in `[0, 1]`, HWC) enter as `2 * rgb - 1`, CHW.
    fn encode(&self, input: &Input<'_>) -> Result<Encoded> {
        let (wd, ht) = (self.spec.width as usize, self.spec.height as usize);
        let images: Vec<Tensor> = input
            .images
            .iter()
            .map(|im| {
                Tensor::from_slice(im, (ht, wd, 3), &self.dev)?
                    .permute((2, 0, 1))?
                    .affine(2.0, -1.0)
            })
            .collect::<candle_core::Result<_>>()?;
        let batch = Tensor::stack(&images, 0)?;
        let s = &self.spec;
        let features = value(&self.encoder("fnet", &batch)?, s.feature_output())?.clone();
        let image = batch.narrow(0, 0, 1)?;
        let cnet = self.encoder("cnet", &image)?;
        let [f1, f2, c8, out] = s.context_taps().map(|n| value(&cnet, n).cloned());
        let (f3, flow_features) = match s.arch {
            Arch::Plain => (out?, c8?),
            // The depth stage's own state from cnet's 1/8 feature; the flow's is
            // cnet's output, split.
            Arch::RaftSmall => (self.conv("depth.ctx", &c8?, 1)?, out?),
        };
        Ok(Encoded {
            features,
            image,
            context: [f1?, f2?, f3],
            flow_features,
        })
    }

    /// Stage 4, depth refinement on log-depth `L = ln D` from the triangulated
    /// `init_depth` (metres, `h * w`, floored at 1 mm), with `cnet`'s F3 =
    /// [hidden | context] `[1, hidden + context, h, w]`: per iteration `L` is
    /// detached, the views' lookups are fused ([`Reference::fused_lookup`]) and
    /// `L <- L + ΔL` ([`Reference::depth_update`]).
    fn refine(
        &self,
        low: &LowGrid,
        pyramids: &[RefPyramid],
        f3: &Tensor,
        init_depth: &[f32],
    ) -> Result<Refined> {
        let (hd, cd) = (self.spec.hidden as usize, self.spec.context as usize);
        let mut hidden = f3.narrow(1, 0, hd)?.tanh()?;
        let context = f3.narrow(1, hd, cd)?.relu()?;
        let log0: Vec<f32> = init_depth.iter().map(|d| d.max(1e-3).ln()).collect();
        let mut log_depth = Tensor::from_vec(log0, (1, 1, low.height, low.width), &self.dev)?;
        let mut depths = Vec::new();
        for _ in 0..self.spec.depth_iters {
            log_depth = log_depth.detach();
            let fused = self.fused_lookup(low, pyramids, &log_depth)?;
            let (next, delta) = self.depth_update(&fused, &log_depth, &hidden, &context)?;
            hidden = next;
            log_depth = (log_depth + delta)?;
            depths.push(log_depth.exp()?);
        }
        Ok(Refined { depths, log_depth })
    }

    /// The lookups of every source view at the reprojection of the depth
    /// `exp(log_depth)` (`[1, 1, h, w]`, detached), fused by the mean over the
    /// views the pixel is in front of (zero where it is in front of none):
    /// `[1, 196, h, w]`.
    fn fused_lookup(
        &self,
        low: &LowGrid,
        pyramids: &[RefPyramid],
        log_depth: &Tensor,
    ) -> Result<Tensor> {
        let (h, w, n) = (low.height, low.width, low.cells());
        let depth: Vec<f32> = log_depth.exp()?.flatten_all()?.to_vec1::<f32>()?;
        let mut xy = vec![0.0f32; 2 * n];
        let mut front = vec![0u8; n];
        let mut sum: Option<Tensor> = None;
        let mut count = vec![0.0f32; n];
        for (k, pyramid) in pyramids.iter().enumerate() {
            reproject(
                Kernel::Simd,
                &depth,
                w,
                h,
                &low.cameras.k_ref,
                &low.cameras.sources[k],
                &mut xy,
                &mut front,
            )
            .map_err(|e| anyhow::anyhow!("reprojection: {e}"))?;
            let mask: Vec<f32> = front.iter().map(|&f| f as f32).collect();
            for (c, m) in count.iter_mut().zip(&mask) {
                *c += m;
            }
            let v = self
                .lookup(pyramid, &xy, h, w)?
                .broadcast_mul(&Tensor::from_vec(mask, (1, 1, h, w), &self.dev)?)?;
            sum = Some(match sum {
                Some(acc) => (acc + v)?,
                None => v,
            });
        }
        let inv: Vec<f32> = count
            .iter()
            .map(|&c| if c > 0.0 { 1.0 / c } else { 0.0 })
            .collect();
        Ok(sum.context("no views")?.broadcast_mul(&Tensor::from_vec(
            inv,
            (1, 1, h, w),
            &self.dev,
        )?)?)
    }

    /// One depth update: the correlation encoder over `fused` `[1, 196, h, w]`,
    /// the depth encoder over `log_depth` `[1, 1, h, w]`, the GRU over `hidden`
    /// with `context`, and the head; returns the new hidden state and `ΔL`
    /// `[1, 1, h, w]` (log-metres).
    fn depth_update(
        &self,
        fused: &Tensor,
        log_depth: &Tensor,
        hidden: &Tensor,
        context: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let c = self.relu_conv(
            "depth.cenc.conv2",
            &self.relu_conv("depth.cenc.conv1", fused, 1)?,
            1,
        )?;
        let d = self.relu_conv(
            "depth.denc.conv2",
            &self.relu_conv("depth.denc.conv1", log_depth, 1)?,
            1,
        )?;
        let hidden = self.gru("depth.gru", hidden, &Tensor::cat(&[&c, &d, context], 1)?)?;
        let delta = self.conv(
            "depth.head.conv2",
            &self.relu_conv("depth.head.conv1", &hidden, 1)?,
            1,
        )?;
        Ok((hidden, delta))
    }
}

/// Validated cameras from manifest-style intrinsics and poses (reference first).
pub fn cameras(k: &[[f64; 4]], poses: &[[[f64; 4]; 4]]) -> Result<Cameras> {
    let intr = |i: usize| -> Result<Intrinsics> {
        let [fx, fy, cx, cy] = k[i];
        Intrinsics::new(fx as f32, fy as f32, cx as f32, cy as f32)
            .map_err(|_| anyhow::anyhow!("view {i}: bad intrinsics {:?}", k[i]))
    };
    let pose = |i: usize| -> Result<Pose> {
        let m = poses[i].map(|r| r.map(|v| v as f32));
        Pose::from_matrix(&m, i).map_err(|e| anyhow::anyhow!("{e}"))
    };
    ensure!(
        k.len() == poses.len() && k.len() >= 2,
        "need a reference and at least one source view"
    );
    let sources: Vec<(Intrinsics, Pose)> = (1..k.len())
        .map(|i| Ok((intr(i)?, pose(i)?)))
        .collect::<Result<_>>()?;
    Cameras::new(intr(0)?, &pose(0)?, &sources).map_err(|e| anyhow::anyhow!("{e}"))
}
