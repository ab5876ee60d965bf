//! RAFT itself, as published (*RAFT: Recurrent All-Pairs Field Transforms for
//! Optical Flow*, Teed and Deng), on `candle-core` (CPU, f32): the optical flow of
//! its pretrained checkpoints, for the "RAFT flow + triangulation" baseline of
//! `eval --compare` ([`triangulated_depth`]).
//!
//! Both variants, read from the converted checkpoints of `./scripts/pretrained`
//! (RAFT's tensor names without `module.`; which variant is told by the tensors):
//! - **RAFT-small**: `SmallEncoder`s of bottleneck blocks (`fnet` with instance
//!   normalisation, 128 channels; `cnet` without, 96 hidden + 64 context), a
//!   4-level pyramid with radius 3 (196 channels), `SmallUpdateBlock` (ConvGRU 96),
//!   the flow upsampled bilinearly (`upflow8`);
//! - **RAFT**: `BasicEncoder`s of residual blocks (`fnet` instance-normalised, 256
//!   channels; `cnet` batch-normalised with its running statistics, 128 + 128),
//!   radius 4 (324 channels), `BasicUpdateBlock` (SepConvGRU 128) and the convex
//!   upsampling of its mask head.
//!
//! Conventions are RAFT's, not the project's (they are what the weights learnt):
//! images enter as `2 rgb - 1`; pixel centres at integers; a level-`l` coordinate
//! is `c / 2^l`; the lookup samples bilinearly with zeros outside (`grid_sample`,
//! `align_corners=True`), and its window channel `(2r + 1) i + j` samples the
//! offset `(x + i - r, y + j - r)` (RAFT's `meshgrid(dy, dx)` puts its first
//! index on x). Instance normalisation: biased variance, eps 1e-5, no affine.

mod corr;
mod upsample;

use crate::ops::{conv_same, instance_norm, NORM_EPS};
use crate::weights::Weights;
use anyhow::{bail, ensure, Context, Result};
use candle_core::{Device, Tensor};
use corr::{lookup, pyramid};
use corrdepth_core::geometry::{triangulate_map, Cameras, TriangulationConfig};
use corrdepth_core::spec::{Spec, RAFT_SMALL_NAMES};
use corrdepth_core::Kernel;
use std::collections::HashMap;
use std::path::Path;
use upsample::{convex_upsample, upflow8};

/// Largest image side [`Raft::flow`] takes: the all-pairs volume holds
/// `(W H / 64)^2` f32, 1 GiB at 1024x1024 (and about as much again while the
/// pyramid is built).
pub const MAX_SIDE: usize = 1024;

/// The two published variants.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// RAFT-small (990,162 parameters).
    Small,
    /// RAFT (5.26 M parameters).
    Large,
}

impl Variant {
    /// (hidden channels, context channels, lookup radius).
    fn dims(self) -> (usize, usize, i64) {
        match self {
            Variant::Small => (96, 64, 3),
            Variant::Large => (128, 128, 4),
        }
    }
}

/// How an encoder normalises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Norm {
    Instance,
    Batch,
    None,
}

/// A RAFT network with its weights.
pub struct Raft {
    /// Small or large.
    pub variant: Variant,
    w: HashMap<String, Tensor>,
}

impl Raft {
    /// Loads a converted checkpoint (`data/pretrained/raft-small.safetensors` or
    /// `raft-sintel`, `raft-kitti`).
    pub fn load(path: &Path) -> Result<Raft> {
        let w = candle_core::safetensors::load(path, &Device::Cpu).with_context(|| {
            format!(
                "cannot read RAFT weights {} (./scripts/pretrained writes them)",
                path.display()
            )
        })?;
        let variant = match w.get("fnet.conv1.weight").map(Tensor::dims) {
            Some([32, 3, 7, 7]) => Variant::Small,
            Some([64, 3, 7, 7]) => Variant::Large,
            _ => bail!(
                "{} is not a RAFT checkpoint (no fnet.conv1.weight of [32|64, 3, 7, 7])",
                path.display()
            ),
        };
        for (name, t) in &w {
            ensure!(
                t.dtype() == candle_core::DType::F32 || name.ends_with("num_batches_tracked"),
                "{}: tensor `{name}` is {:?}, RAFT's weights are f32",
                path.display(),
                t.dtype()
            );
        }
        Ok(Raft { variant, w })
    }

    fn get(&self, name: &str) -> Result<&Tensor> {
        self.w
            .get(name)
            .with_context(|| format!("the RAFT checkpoint has no tensor `{name}`"))
    }

    /// Convolution `name` with "same" padding (k / 2 per side) and `stride`.
    fn conv(&self, name: &str, x: &Tensor, stride: usize) -> Result<Tensor> {
        let k = self.get(&format!("{name}.weight"))?;
        let b = self.get(&format!("{name}.bias"))?;
        conv_same(x, k, b, stride)
    }

    fn norm(&self, name: &str, x: &Tensor, norm: Norm) -> Result<Tensor> {
        match norm {
            Norm::None => Ok(x.clone()),
            Norm::Instance => instance_norm(x),
            Norm::Batch => {
                let p = |s: &str| -> Result<Tensor> {
                    Ok(self.get(&format!("{name}.{s}"))?.reshape((1, (), 1, 1))?)
                };
                let scale = p("weight")?.broadcast_div(&(p("running_var")? + NORM_EPS)?.sqrt()?)?;
                let y = x
                    .broadcast_sub(&p("running_mean")?)?
                    .broadcast_mul(&scale)?;
                Ok(y.broadcast_add(&p("bias")?)?)
            }
        }
    }

    /// One block of an encoder layer: bottleneck (small) or residual (large).
    fn block(&self, p: &str, x: &Tensor, stride: usize, norm: Norm) -> Result<Tensor> {
        let convs: &[(&str, usize)] = match self.variant {
            Variant::Small => &[("1", 1), ("2", stride), ("3", 1)],
            Variant::Large => &[("1", stride), ("2", 1)],
        };
        let mut y = x.clone();
        for (i, s) in convs {
            y = self.conv(&format!("{p}.conv{i}"), &y, *s)?;
            y = self.norm(&format!("{p}.norm{i}"), &y, norm)?.relu()?;
        }
        let skip = if stride == 1 {
            x.clone()
        } else {
            let d = self.conv(&format!("{p}.downsample.0"), x, stride)?;
            self.norm(&format!("{p}.downsample.1"), &d, norm)?
        };
        Ok((skip + y)?.relu()?)
    }

    /// `fnet` or `cnet` on `[1, 3, H, W]` images in [-1, 1]: `[1, C, H/8, W/8]`.
    fn encoder(&self, p: &str, x: &Tensor, norm: Norm) -> Result<Tensor> {
        let x = self.conv(&format!("{p}.conv1"), x, 2)?;
        let mut x = self.norm(&format!("{p}.norm1"), &x, norm)?.relu()?;
        for (layer, stride) in [(1, 1), (2, 2), (3, 2)] {
            x = self.block(&format!("{p}.layer{layer}.0"), &x, stride, norm)?;
            x = self.block(&format!("{p}.layer{layer}.1"), &x, 1, norm)?;
        }
        self.conv(&format!("{p}.conv2"), &x, 1)
    }

    fn gru_pass(&self, suffix: &str, h: &Tensor, x: &Tensor) -> Result<Tensor> {
        let p = "update_block.gru";
        let hx = Tensor::cat(&[h, x], 1)?;
        let z = sigmoid(&self.conv(&format!("{p}.convz{suffix}"), &hx, 1)?)?;
        let r = sigmoid(&self.conv(&format!("{p}.convr{suffix}"), &hx, 1)?)?;
        let rhx = Tensor::cat(&[&(&r * h)?, x], 1)?;
        let q = self.conv(&format!("{p}.convq{suffix}"), &rhx, 1)?.tanh()?;
        // (1 - z) h + z q, as RAFT writes it.
        Ok(((z.affine(-1.0, 1.0)? * h)? + (z * q)?)?)
    }

    /// One update: motion encoder, GRU, flow head (and the large variant's mask).
    fn update(
        &self,
        hidden: &Tensor,
        context: &Tensor,
        corr: &Tensor,
        flow: &Tensor,
    ) -> Result<(Tensor, Tensor, Option<Tensor>)> {
        let e = "update_block.encoder";
        let mut cor = self.conv(&format!("{e}.convc1"), corr, 1)?.relu()?;
        if self.variant == Variant::Large {
            cor = self.conv(&format!("{e}.convc2"), &cor, 1)?.relu()?;
        }
        let flo = self.conv(&format!("{e}.convf1"), flow, 1)?.relu()?;
        let flo = self.conv(&format!("{e}.convf2"), &flo, 1)?.relu()?;
        let out = self
            .conv(&format!("{e}.conv"), &Tensor::cat(&[&cor, &flo], 1)?, 1)?
            .relu()?;
        let motion = Tensor::cat(&[&out, flow], 1)?;
        let input = Tensor::cat(&[context, &motion], 1)?;
        let mut h = self.gru_pass(
            if self.variant == Variant::Small {
                ""
            } else {
                "1"
            },
            hidden,
            &input,
        )?;
        if self.variant == Variant::Large {
            h = self.gru_pass("2", &h, &input)?;
        }
        let f = "update_block.flow_head";
        let delta = self.conv(&format!("{f}.conv1"), &h, 1)?.relu()?;
        let delta = self.conv(&format!("{f}.conv2"), &delta, 1)?;
        let mask = match self.variant {
            Variant::Small => None,
            Variant::Large => {
                let m = self.conv("update_block.mask.0", &h, 1)?.relu()?;
                Some((self.conv("update_block.mask.2", &m, 1)? * 0.25)?)
            }
        };
        Ok((h, delta, mask))
    }

    /// The reference image's share of every flow: its features, the initial hidden
    /// state and the context (`image` as in [`Raft::flow`]).
    pub fn encode_reference(
        &self,
        image: &[f32],
        width: usize,
        height: usize,
    ) -> Result<Reference> {
        check_size(width, height)?;
        let (hdim, cdim, _) = self.variant.dims();
        let x = to_tensor(image, width, height)?;
        let features = self.encoder("fnet", &x, Norm::Instance)?;
        let cnorm = match self.variant {
            Variant::Small => Norm::None,
            Variant::Large => Norm::Batch,
        };
        let c = self.encoder("cnet", &x, cnorm)?;
        Ok(Reference {
            features,
            hidden: c.narrow(1, 0, hdim)?.tanh()?,
            context: c.narrow(1, hdim, cdim)?.relu()?,
            width,
            height,
        })
    }

    /// The flow from `image1` to `image2` (`width x height` RGB in [0, 1], row-major
    /// HWC; both sides multiples of 8 and at least 128, so that the 4th pyramid
    /// level is 2 px or more: at 1 px RAFT's sampler divides by zero) after
    /// `iterations` updates, as RAFT's `forward(test_mode=True)` returns it
    /// upsampled: `2 * height * width` values, the x plane then the y plane, pixels.
    pub fn flow(
        &self,
        image1: &[f32],
        image2: &[f32],
        width: usize,
        height: usize,
        iterations: usize,
    ) -> Result<Vec<f32>> {
        let reference = self.encode_reference(image1, width, height)?;
        self.flow_from(&reference, image2, iterations)
    }

    /// [`Raft::flow`] from an encoded reference.
    pub fn flow_from(&self, r: &Reference, image: &[f32], iterations: usize) -> Result<Vec<f32>> {
        let (flow, mask) = self.low_flow_and_mask(r, image, iterations)?;
        let (w8, h8) = (r.width / 8, r.height / 8);
        match mask {
            None => Ok(upflow8(&flow, w8, h8)),
            Some(mask) => {
                ensure!(
                    mask.dims() == [1, 576, h8, w8],
                    "the RAFT mask head gives {:?}, not [1, 576, {h8}, {w8}]",
                    mask.dims()
                );
                convex_upsample(&flow, &mask, w8, h8)
            }
        }
    }

    /// The flow at 1/8 resolution before RAFT upsamples it (1/8-resolution
    /// pixels, `2 * (height / 8) * (width / 8)` values, the x plane then the y
    /// plane), as [`Raft::flow`] takes its inputs.
    pub fn low_flow(
        &self,
        image1: &[f32],
        image2: &[f32],
        width: usize,
        height: usize,
        iterations: usize,
    ) -> Result<Vec<f32>> {
        let reference = self.encode_reference(image1, width, height)?;
        Ok(self.low_flow_and_mask(&reference, image2, iterations)?.0)
    }

    /// The updates of [`Raft::flow_from`]: the 1/8 flow and the last mask.
    fn low_flow_and_mask(
        &self,
        r: &Reference,
        image: &[f32],
        iterations: usize,
    ) -> Result<(Vec<f32>, Option<Tensor>)> {
        let (_, _, radius) = self.variant.dims();
        let other = self.encoder(
            "fnet",
            &to_tensor(image, r.width, r.height)?,
            Norm::Instance,
        )?;
        let pyramid = pyramid(&r.features, &other)?;
        let (w8, h8) = (r.width / 8, r.height / 8);
        let n = w8 * h8;
        let mut hidden = r.hidden.clone();
        let mut flow = vec![0.0f32; 2 * n];
        let mut mask = None;
        for _ in 0..iterations {
            let corr = lookup(&pyramid, &flow, w8, h8, radius)?;
            let flow_t = Tensor::from_slice(&flow, (1, 2, h8, w8), &Device::Cpu)?;
            let (h, delta, m) = self.update(&hidden, &r.context, &corr, &flow_t)?;
            ensure!(
                delta.dims() == [1, 2, h8, w8],
                "the RAFT flow head gives {:?}, not [1, 2, {h8}, {w8}]",
                delta.dims()
            );
            hidden = h;
            mask = m;
            let delta = delta.flatten_all()?.to_vec1::<f32>()?;
            for (f, d) in flow.iter_mut().zip(&delta) {
                *f += d;
            }
        }
        Ok((flow, mask))
    }
}

/// Weights of spec `small` whose `fnet`, `cnet` and flow stage are RAFT-small's
/// converted checkpoint at `path` (`./scripts/pretrained`), tensor for tensor
/// ([`RAFT_SMALL_NAMES`] maps the flow stage's names; the encoders keep RAFT's),
/// and whose depth stage and upsampler are seeded from `seed` as
/// [`Weights::init`] does. Every tensor of the checkpoint must be used and every
/// encoder and flow tensor of the spec set, with the same shape.
pub fn small_weights(path: &Path, seed: u64) -> Result<Weights> {
    let raft = Raft::load(path)?;
    ensure!(
        raft.variant == Variant::Small,
        "{} is RAFT (large); spec `small` takes RAFT-small's weights (raft-small.safetensors)",
        path.display()
    );
    let weights = Weights::init(&Spec::SMALL, seed)?;
    let ours = |theirs: &str| -> Option<String> {
        if theirs.starts_with("fnet.") || theirs.starts_with("cnet.") {
            return Some(theirs.to_string());
        }
        RAFT_SMALL_NAMES.iter().find_map(|(raft, ours)| {
            let rest = theirs.strip_prefix(raft)?;
            Some(format!("{ours}{rest}"))
        })
    };
    let mut set = std::collections::BTreeSet::new();
    for (name, tensor) in &raft.w {
        let target = ours(name)
            .filter(|n| weights.vars.contains_key(n))
            .with_context(|| format!("RAFT-small tensor `{name}` has no place in spec `small`"))?;
        let var = &weights.vars[&target];
        ensure!(
            var.dims() == tensor.dims(),
            "RAFT-small tensor `{name}` is {:?}, spec `small`'s `{target}` {:?}",
            tensor.dims(),
            var.dims()
        );
        var.set(tensor)?;
        set.insert(target);
    }
    let pretrained =
        |n: &str| n.starts_with("fnet.") || n.starts_with("cnet.") || n.starts_with("flow.");
    if let Some(missing) = weights
        .vars
        .keys()
        .find(|n| pretrained(n) && !set.contains(*n))
    {
        bail!(
            "{} has no tensor for spec `small`'s `{missing}`",
            path.display()
        );
    }
    Ok(Weights {
        note: format!(
            "fnet, cnet and flow stage: RAFT-small's pretrained weights ({}); depth stage and upsampler: random initialisation, seed {seed}",
            path.file_name().map(|f| f.to_string_lossy()).unwrap_or_default()
        ),
        ..weights
    })
}

/// What [`Raft::encode_reference`] keeps of the reference image.
pub struct Reference {
    /// `fnet` features, `[1, D, H/8, W/8]`.
    features: Tensor,
    /// The GRU's initial hidden state (`tanh` of `cnet`'s first channels).
    hidden: Tensor,
    /// The context (`relu` of `cnet`'s other channels).
    context: Tensor,
    width: usize,
    height: usize,
}

/// Sides RAFT runs at: multiples of 8, at least 128 (see [`Raft::flow`]), at most
/// [`MAX_SIDE`].
fn check_size(width: usize, height: usize) -> Result<()> {
    ensure!(
        width.is_multiple_of(8)
            && height.is_multiple_of(8)
            && (128..=MAX_SIDE).contains(&width)
            && (128..=MAX_SIDE).contains(&height),
        "RAFT runs on sides that are multiples of 8 from 128 to {MAX_SIDE} (its 4th pyramid \
         level must be 2 px or more), not {width}x{height}"
    );
    Ok(())
}

fn sigmoid(x: &Tensor) -> Result<Tensor> {
    // 1 / (1 + exp(-x)), as torch.sigmoid.
    Ok((x.neg()?.exp()? + 1.0)?.recip()?)
}

/// `[1, 3, H, W]` in [-1, 1] from HWC RGB in [0, 1].
fn to_tensor(rgb: &[f32], width: usize, height: usize) -> Result<Tensor> {
    ensure!(
        rgb.len() == 3 * width * height,
        "an image of {} values for {width}x{height} RGB",
        rgb.len()
    );
    let t = Tensor::from_slice(rgb, (height, width, 3), &Device::Cpu)?;
    Ok(t.permute((2, 0, 1))?
        .contiguous()?
        .affine(2.0, -1.0)?
        .unsqueeze(0)?)
}

/// The "RAFT flow + triangulation" baseline: RAFT's flow from the reference to
/// every source (`iterations` updates), then per pixel the core's closed-form
/// least-squares depth of all sources' matches
/// ([`corrdepth_core::geometry::triangulate_map`], its validity flags and fill
/// rule). `images[0]` is the reference; `cameras` at the images' resolution.
pub fn triangulated_depth(
    raft: &Raft,
    images: &[&[f32]],
    width: usize,
    height: usize,
    cameras: &Cameras,
    iterations: usize,
) -> Result<Vec<f32>> {
    ensure!(
        images.len() == cameras.sources.len() + 1,
        "{} images for {} source cameras",
        images.len(),
        cameras.sources.len()
    );
    let n = width * height;
    let reference = raft.encode_reference(images[0], width, height)?;
    let mut matches = Vec::new();
    for source in &images[1..] {
        let flow = raft.flow_from(&reference, source, iterations)?;
        matches.push(
            (0..n)
                .flat_map(|p| {
                    [
                        (p % width) as f32 + flow[p],
                        (p / width) as f32 + flow[n + p],
                    ]
                })
                .collect::<Vec<f32>>(),
        );
    }
    let views: Vec<&[f32]> = matches.iter().map(Vec::as_slice).collect();
    let mut depth = vec![0.0f32; n];
    let mut flags = vec![0u8; n];
    triangulate_map(
        Kernel::Simd,
        width,
        height,
        &cameras.k_ref,
        &cameras.sources,
        &views,
        &TriangulationConfig::default(),
        &mut depth,
        &mut flags,
    )
    .map_err(|e| anyhow::anyhow!("triangulation: {e}"))?;
    Ok(depth)
}
