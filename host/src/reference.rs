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

use crate::ops::{conv_same, instance_norm};
use crate::weights::Weights;
use anyhow::{ensure, Context, Result};
use candle_core::{DType, Device, Tensor, D};
use corrdepth_core::corr::{CHANNELS, LEVELS, RADIUS, WINDOW, WINDOW_LEN};
use corrdepth_core::geometry::{
    reproject, scale_coord, triangulate_map, Cameras, Intrinsics, Pose, TriangulationConfig,
    TriangulationStats,
};
use corrdepth_core::spec::{graph, wiring, Arch, GruKind, LevelRule, Norm, Spec};
use corrdepth_core::Kernel;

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

/// The default of [`set_memory_limit`]: 8 GiB.
pub const DEFAULT_MEMORY_LIMIT: u64 = 8 << 30;

static MEMORY_LIMIT: std::sync::atomic::AtomicU64 =
    std::sync::atomic::AtomicU64::new(DEFAULT_MEMORY_LIMIT);

/// Sets the most memory a forward pass of the reference may need, bytes (the
/// CLI's `--memory-limit`); [`Reference::forward`] refuses a spec whose
/// [`memory_estimate`] is above it before allocating anything.
pub fn set_memory_limit(bytes: u64) {
    MEMORY_LIMIT.store(bytes, std::sync::atomic::Ordering::Relaxed);
}

/// Bytes a forward pass of `spec` holds at its peak, from above: per source
/// view the correlation pyramid twice (its levels and their flattened copies,
/// `n (n + n/3 + 4)` f32 for `n` cells at 1/8) plus the `n x n` product it is
/// made from, and the encoders' largest activations (every image at 1/2 with
/// up to 64 channels, three copies).
pub fn memory_estimate(spec: &Spec) -> u64 {
    let n = (spec.width as u64 / 8) * (spec.height as u64 / 8);
    let pyramid = n.saturating_mul(n + n / 3 + 4).saturating_mul(2);
    let correlation = pyramid.saturating_add(n.saturating_mul(n));
    let half = (spec.width as u64 / 2) * (spec.height as u64 / 2);
    let images = spec.views as u64 + 1;
    let encoders = half
        .saturating_mul(64)
        .saturating_mul(images)
        .saturating_mul(3);
    correlation
        .saturating_mul(spec.views as u64)
        .saturating_add(encoders)
        .saturating_mul(4)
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

/// The bilinear taps of the lookup at pyramid level `l` (`hl x wl` cells) for
/// level-0 positions `coords` (`2 n`): per pixel, window position (x offset major)
/// and corner, the flattened cell index (`hl * wl` = the zero column for samples
/// outside the map or non-finite positions) and its weight; `n * 49 * 4` each.
/// Level coordinates follow `rule` (the spec's). Shared by the candle reference
/// and the libtorch backend.
pub fn lookup_taps(
    coords: &[f32],
    l: usize,
    hl: usize,
    wl: usize,
    rule: LevelRule,
) -> (Vec<u32>, Vec<f32>) {
    let n = coords.len() / 2;
    let cells = hl * wl;
    let mut idx = vec![cells as u32; n * WINDOW_LEN * 4];
    let mut wts = vec![0.0f32; n * WINDOW_LEN * 4];
    let s = (1u32 << l) as f32;
    for p in 0..n {
        let (x, y) = (coords[2 * p], coords[2 * p + 1]);
        if !(x.is_finite() && y.is_finite()) {
            continue;
        }
        let (cx, cy) = (rule.scale(x, s), rule.scale(y, s));
        if cx.abs() > 1e6 || cy.abs() > 1e6 {
            continue;
        }
        for dx in 0..WINDOW {
            for dy in 0..WINDOW {
                let sx = cx + (dx as f32 - RADIUS as f32);
                let sy = cy + (dy as f32 - RADIUS as f32);
                let (x0, y0) = (sx.floor(), sy.floor());
                let (fx, fy) = (sx - x0, sy - y0);
                let base = ((p * WINDOW_LEN) + dx * WINDOW + dy) * 4;
                let corners = [
                    (0i64, 0i64, (1.0 - fx) * (1.0 - fy)),
                    (1, 0, fx * (1.0 - fy)),
                    (0, 1, (1.0 - fx) * fy),
                    (1, 1, fx * fy),
                ];
                for (j, (ox, oy, wt)) in corners.into_iter().enumerate() {
                    let (xi, yi) = (x0 as i64 + ox, y0 as i64 + oy);
                    if xi >= 0 && yi >= 0 && (xi as usize) < wl && (yi as usize) < hl {
                        idx[base + j] = (yi as usize * wl + xi as usize) as u32;
                        wts[base + j] = wt;
                    }
                }
            }
        }
    }
    (idx, wts)
}

/// One view's correlation pyramid in the reference.
pub struct RefPyramid {
    /// Levels `[n, 1, h_l, w_l]` (n = reference pixels).
    pub levels: Vec<Tensor>,
    /// The same levels flattened to `[n, h_l * w_l + 1]`, the last column zero
    /// (the target of out-of-map samples); built once, gathered from by every lookup.
    flat: Vec<Tensor>,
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

/// The flow network's context, shared by every source view (`[1, C, h, w]`).
struct FlowContext {
    /// The initial hidden state, `tanh`, `flow_hidden` channels.
    hidden: Tensor,
    /// The context input of every GRU step, `relu`, `flow_context` channels.
    input: Tensor,
}

/// One source view's flow iterations.
struct ViewFlow {
    /// The flow after each iteration, `[1, 2, h, w]` (x, y; 1/8-resolution pixels).
    per_iteration: Vec<Tensor>,
    /// The final flow (zero when there are no iterations).
    last: Tensor,
}

/// The flow initialisation's outputs (stage 3, before triangulation).
struct FlowInit {
    /// Per source view, the flow after each iteration, `[1, 2, h, w]`.
    flows: Vec<Vec<Tensor>>,
    /// Per source view, the matches to triangulate, `(x, y)` per reference cell
    /// (`2 * h * w`, 1/8-resolution pixels).
    matches: Vec<Vec<f32>>,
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

/// The level-0 positions `grid + flow` (`2 n`, `(x, y)` interleaved) of the grid
/// positions `grid` (`2 n`) displaced by `flow` `[1, 2, h, w]` (x plane, y plane).
fn positions(grid: &[f32], flow: &Tensor) -> Result<Vec<f32>> {
    let n = grid.len() / 2;
    let fl = flow.flatten_all()?.to_vec1::<f32>()?;
    Ok((0..n)
        .flat_map(|p| [grid[2 * p] + fl[p], grid[2 * p + 1] + fl[n + p]])
        .collect())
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

/// `[C, n_out]`-style bilinear 2x interpolation matrix `A` (`2n x n`) with the
/// pixel-centre rule: output `i` samples input `(i + 0.5) / 2 - 0.5`, clamped.
fn up_matrix(n: usize, dev: &Device) -> Result<Tensor> {
    Ok(Tensor::from_vec(up_matrix_values(n), (2 * n, n), dev)?)
}

/// The entries of `up_matrix`, row-major `2n x n` (shared with the libtorch backend).
pub fn up_matrix_values(n: usize) -> Vec<f32> {
    let m = 2 * n;
    let mut a = vec![0.0f32; m * n];
    for i in 0..m {
        let s = scale_coord(i as f32, 2.0).clamp(0.0, (n - 1) as f32);
        let i0 = s.floor() as usize;
        let i1 = (i0 + 1).min(n - 1);
        let f = s - i0 as f32;
        a[i * n + i0] += 1.0 - f;
        a[i * n + i1] += f;
    }
    a
}

/// Bilinear 2x upsampling of `[1, C, H, W]` by two matrix products (differentiable).
fn up2(x: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    ensure!(b == 1, "up2 expects batch 1");
    let dev = x.device();
    let aw = up_matrix(w, dev)?; // [2w, w]
    let ah = up_matrix(h, dev)?; // [2h, h]
    let y = x.reshape((c * h, w))?.matmul(&aw.t()?)?; // [c*h, 2w]
    let y = y
        .reshape((c, h, 2 * w))?
        .transpose(1, 2)?
        .contiguous()?
        .reshape((c * 2 * w, h))?;
    let y = y.matmul(&ah.t()?)?; // [c*2w, 2h]
    let y = y
        .reshape((c, 2 * w, 2 * h))?
        .transpose(1, 2)?
        .contiguous()?;
    Ok(y.reshape((1, c, 2 * h, 2 * w))?)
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

    /// The correlation pyramid of reference features `e` and source features `f`
    /// (`[D, h, w]` each).
    pub fn pyramid(&self, e: &Tensor, f: &Tensor) -> Result<RefPyramid> {
        let (d, h, w) = e.dims3()?;
        let n = h * w;
        let et = e.reshape((d, n))?.t()?; // [n, d]
        let fm = f.reshape((d, n))?; // [d, n]
        let c0 = (et.matmul(&fm)? / (d as f64).sqrt())?.reshape((n, 1, h, w))?;
        let mut levels = vec![c0];
        for _ in 1..LEVELS {
            let prev = levels.last().context("level")?;
            let (_, _, ph, pw) = prev.dims4()?;
            let next = if ph >= 2 && pw >= 2 {
                // Crop to even sides first: the floor rule drops the last row or
                // column anyway, and candle's avg_pool2d backward (nearest-neighbour
                // upsampling of the gradient to the input size) spreads gradient onto
                // the dropped row/column and misplaces it when a side is odd (5x4 ->
                // 2x2 at the tiny spec's last level). Found by the libtorch
                // equivalence test (host/tests/torch.rs); the forward is unchanged.
                prev.narrow(2, 0, ph / 2 * 2)?
                    .narrow(3, 0, pw / 2 * 2)?
                    .avg_pool2d(2)?
            } else {
                Tensor::zeros((n, 1, ph / 2, pw / 2), DType::F32, &self.dev)?
            };
            levels.push(next);
        }
        let flat = levels
            .iter()
            .map(|lv| {
                let (_, _, hl, wl) = lv.dims4()?;
                Ok(Tensor::cat(
                    &[
                        &lv.reshape((n, hl * wl))?,
                        &Tensor::zeros((n, 1), DType::F32, &self.dev)?,
                    ],
                    1,
                )?
                .contiguous()?)
            })
            .collect::<Result<_>>()?;
        Ok(RefPyramid { levels, flat })
    }

    /// Looks up one view: `coords` are level-0 positions (`2 n`, detached);
    /// returns `[1, 196, h, w]`.
    pub fn lookup(&self, pyr: &RefPyramid, coords: &[f32], h: usize, w: usize) -> Result<Tensor> {
        let n = h * w;
        ensure!(
            coords.len() == 2 * n,
            "lookup needs {} coordinates, got {}",
            2 * n,
            coords.len()
        );
        ensure!(
            pyr.levels.first().map(|l| l.dim(0)).transpose()? == Some(n),
            "pyramid is not of a {w}x{h} map"
        );
        let mut outs = Vec::with_capacity(LEVELS);
        for (l, (lv, flat)) in pyr.levels.iter().zip(&pyr.flat).enumerate() {
            let (_, _, hl, wl) = lv.dims4()?;
            let (idx, wts) = lookup_taps(coords, l, hl, wl, self.spec.level_rule());
            let idx = Tensor::from_vec(idx, (n, WINDOW_LEN * 4), &self.dev)?;
            let wts = Tensor::from_vec(wts, (n, WINDOW_LEN, 4), &self.dev)?;
            let g = flat
                .contiguous()?
                .gather(&idx, 1)?
                .reshape((n, WINDOW_LEN, 4))?;
            outs.push((g * wts)?.sum(D::Minus1)?); // [n, 49]
        }
        let v = Tensor::cat(&outs, 1)?; // [n, 196]
        Ok(v.t()?.contiguous()?.reshape((1, CHANNELS, h, w))?)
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

    /// Stage 2: the correlation pyramid of the reference's features against each
    /// source view's, from the `fnet` outputs `[views + 1, D, h, w]` (reference
    /// first); one pyramid per source view, in input order.
    fn pyramids(&self, features: &Tensor) -> Result<Vec<RefPyramid>> {
        let reference = features.get(0)?;
        (0..self.spec.views as usize)
            .map(|k| self.pyramid(&reference, &features.get(k + 1)?))
            .collect()
    }

    /// Stage 3, the flow initialisation: per source view, RAFT-style iterations
    /// from zero flow over that view's pyramid, from the `flow.ctx` context of
    /// `cnet`'s 1/8 feature `flow_features`; the matches `p + flow` (or the
    /// injected ones) go to [`triangulate`].
    fn flow_init(
        &self,
        low: &LowGrid,
        pyramids: &[RefPyramid],
        flow_features: &Tensor,
        inject: &Inject,
    ) -> Result<FlowInit> {
        let n = low.cells();
        let grid: Vec<f32> = (0..n)
            .flat_map(|p| [(p % low.width) as f32, (p / low.width) as f32])
            .collect();
        let (fh, fc) = (
            self.spec.flow_hidden as usize,
            self.spec.flow_context as usize,
        );
        let fctx = match self.spec.arch {
            Arch::Plain => self.conv("flow.ctx", flow_features, 1)?,
            Arch::RaftSmall => flow_features.clone(),
        };
        let context = FlowContext {
            hidden: fctx.narrow(1, 0, fh)?.tanh()?,
            input: fctx.narrow(1, fh, fc)?.relu()?,
        };
        let mut flows = Vec::with_capacity(pyramids.len());
        let mut matches = Vec::with_capacity(pyramids.len());
        for (k, pyramid) in pyramids.iter().enumerate() {
            let view = self.flow_view(low, pyramid, &grid, &context)?;
            let m = match &inject.matches {
                Some(mm) => mm
                    .get(k)
                    .context("injected matches missing a view")?
                    .clone(),
                None => positions(&grid, &view.last)?,
            };
            ensure!(
                m.len() == 2 * n,
                "matches of view {k} have {} values, need {}",
                m.len(),
                2 * n
            );
            flows.push(view.per_iteration);
            matches.push(m);
        }
        Ok(FlowInit { flows, matches })
    }

    /// The flow iterations of one source view: the flow (detached at the start of
    /// each iteration, so the lookup's coordinates carry no gradient) is updated
    /// by [`Reference::flow_update`] from the lookup at `grid + flow`.
    fn flow_view(
        &self,
        low: &LowGrid,
        pyramid: &RefPyramid,
        grid: &[f32],
        context: &FlowContext,
    ) -> Result<ViewFlow> {
        let mut hidden = context.hidden.clone();
        let mut flow = Tensor::zeros((1, 2, low.height, low.width), DType::F32, &self.dev)?;
        let mut per_iteration = Vec::new();
        for _ in 0..self.spec.flow_iters {
            flow = flow.detach();
            let coords = positions(grid, &flow)?;
            let corr = self.lookup(pyramid, &coords, low.height, low.width)?;
            let (next, delta) = self.flow_update(&corr, &flow, &hidden, &context.input)?;
            hidden = next;
            flow = (flow + delta)?;
            per_iteration.push(flow.clone());
        }
        Ok(ViewFlow {
            per_iteration,
            last: flow,
        })
    }

    /// One flow update: the motion encoder over the lookup `corr` `[1, 196, h, w]`
    /// and `flow` `[1, 2, h, w]`, the GRU over `hidden` with the context `input`,
    /// and the head; returns the new hidden state and the flow increment
    /// `[1, 2, h, w]` (1/8-resolution pixels).
    fn flow_update(
        &self,
        corr: &Tensor,
        flow: &Tensor,
        hidden: &Tensor,
        input: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let mut values = Values::from([("flow.corr", corr.clone()), ("flow", flow.clone())]);
        self.run_layers("flow.menc", &mut values)?;
        values.insert("flow.context", input.clone());
        let gates = wiring(&self.spec, "flow.gru.convz1").context("no flow GRU")?;
        let x = concat(&values, &gates.inputs[1..])?;
        let hidden = self.gru("flow.gru", hidden, &x)?;
        let delta = self.conv(
            "flow.head.conv2",
            &self.relu_conv("flow.head.conv1", &hidden, 1)?,
            1,
        )?;
        Ok((hidden, delta))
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

impl Reference<'_> {
    /// The upsampling module (1/8 -> 1/4 -> 1/2 -> 1/1, docs/architecture.md) on a 1/8
    /// log-depth `[1, 1, h, w]`, with the context features `[F1, F2, F3]` and the
    /// reference image `[1, 3, H, W]` (in [-1, 1]) as skips: the depth after each
    /// stage, metres.
    pub fn upsample(
        &self,
        logd: &Tensor,
        context: &[Tensor; 3],
        image: &Tensor,
    ) -> Result<Vec<Tensor>> {
        let [f1, f2, f3] = context;
        let skips = [f2, f1, image];
        let mut feat = f3.clone();
        let mut logd = logd.clone();
        let mut up_depths = Vec::new();
        for (i, skip) in skips.iter().enumerate() {
            let p = format!("up.s{}", i + 1);
            let lu = up2(&logd)?;
            let fu = up2(&feat)?;
            let x = Tensor::cat(&[&lu, &fu, *skip], 1)?;
            let x = self.relu_conv(&format!("{p}.fuse1"), &x, 1)?;
            feat = self.relu_conv(&format!("{p}.fuse2"), &x, 1)?;
            let dl = self.conv(
                &format!("{p}.head2"),
                &self.relu_conv(&format!("{p}.head1"), &feat, 1)?,
                1,
            )?;
            logd = (lu + dl)?;
            up_depths.push(logd.exp()?);
        }
        Ok(up_depths)
    }

    /// The full-resolution depth (metres, row-major) the network would output after
    /// 0, 1, ..., `depth_iters` refinement iterations: the upsampling module run on
    /// the triangulated initial depth and on each iteration's 1/8 depth of `out`
    /// (the last entry is [`Output::depth`] up to rounding of exp/ln).
    pub fn full_res_per_iteration(&self, out: &Output) -> Result<Vec<Vec<f32>>> {
        let (_, _, h, w) = out.context[2].dims4()?;
        let log0: Vec<f32> = out.init_depth.iter().map(|d| d.max(1e-3).ln()).collect();
        let mut lows = vec![Tensor::from_vec(log0, (1, 1, h, w), &self.dev)?];
        for d in &out.depths {
            lows.push(d.log()?);
        }
        lows.iter()
            .map(|l| {
                let ups = self.upsample(l, &out.context, &out.image)?;
                let last = ups.last().context("no upsampling stage")?;
                Ok(last.flatten_all()?.to_vec1::<f32>()?)
            })
            .collect()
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A spec past the limit is refused before any allocation (the 2048x2048
    /// one needs about 46 GiB), and `tiny` is far below it.
    #[test]
    fn huge_specs_are_refused_before_allocating() {
        let huge = Spec {
            width: 2048,
            height: 2048,
            ..Spec::TINY
        };
        assert!(memory_estimate(&huge) > 40 << 30);
        assert!(memory_estimate(&Spec::TINY) < 64 << 20);
        let w = Weights::init(&huge, 0).unwrap();
        let image = vec![0.5f32; 2048 * 2048 * 3];
        let identity = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let input = Input {
            images: vec![&image[..]; 3],
            k: vec![[500.0, 500.0, 1024.0, 1024.0]; 3],
            poses: vec![identity; 3],
        };
        let err = Reference::new(&w)
            .forward(&input, &Inject::default())
            .err()
            .expect("a 46 GiB forward pass was attempted");
        assert!(err.to_string().contains("--memory-limit"), "{err}");
    }
}
