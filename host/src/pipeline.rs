//! Running the network on a scene tuple, and turning results into files:
//! shared by `corrdepth estimate` and `corrdepth eval`.

use crate::corenet::{to_rgb8, Collect, CoreInput, CoreNet};
use crate::io::{load_view, npy_f32, png_gray16, png_rgb8, Manifest, View};
use crate::metrics::{compute, Metrics};
use crate::reference::{Inject, Input, Reference};
use crate::training::supervision::low_res_depth;
use crate::viz::{depth_picture, depth_range, Picture};
use crate::weights::Weights;
use anyhow::{ensure, Context, Result};
use corrdepth_core::spec::Spec;
use serde::Serialize;
use std::path::Path;

/// One estimate and what it was made from.
pub struct Estimate {
    /// The reference view fitted to the spec's size (image, ground truth, camera).
    pub view: View,
    /// Final depth, metres, `width x height` of the spec.
    pub depth: Vec<f32>,
    /// Depth at 1/8 after triangulation and after each refinement iteration.
    pub low_depths: Vec<Vec<f32>>,
    /// Reference backend only (empty for the core): the full-resolution depth the
    /// network outputs after 0, 1, ..., N refinement iterations
    /// ([`Reference::full_res_per_iteration`]).
    pub full_depths: Vec<Vec<f32>>,
    /// Per-stage metrics (when the reference has ground truth).
    pub metrics: Option<StageMetrics>,
    /// The tuple's [`geometry_warnings`] (empty from [`estimate_views`]).
    pub warnings: Vec<String>,
}

/// Metrics of the final depth and of the intermediate stages.
#[derive(Clone, Debug, Serialize)]
pub struct StageMetrics {
    /// The final full-resolution depth against the (fitted) ground truth.
    pub final_depth: Metrics,
    /// 1/8-resolution triangulated initial depth against the 1/8 ground truth.
    pub init_low: Option<Metrics>,
    /// 1/8-resolution depth after each refinement iteration.
    pub iterations_low: Vec<Option<Metrics>>,
    /// Reference backend only (empty for the core): the full-resolution output after
    /// 0, 1, ..., N refinement iterations.
    pub iterations_full: Vec<Option<Metrics>>,
}

/// Which network runs an estimate.
pub enum Net<'a> {
    /// The candle float reference.
    Reference(&'a Weights),
    /// The no_std core engine (its weights file decides the precision).
    Core(&'a mut CoreNet),
}

/// The reference view and its sources of tuple `t`, fitted to the spec's size.
pub fn load_tuple(m: &Manifest, dir: &Path, t: usize, spec: &Spec) -> Result<Vec<View>> {
    load_tuple_views(m, dir, t, spec).map(|(views, _)| views)
}

/// Shortest baseline between a source camera and the reference, metres, below
/// which a tuple is warned about: no parallax to measure depth from.
pub const MIN_BASELINE: f64 = 1e-3;

/// What is wrong, though not fatal, with a tuple's geometry: a source that is the
/// reference frame itself, or a source camera within [`MIN_BASELINE`] of the
/// reference's centre (poses camera-to-world: the centre is the translation).
pub fn geometry_warnings(m: &Manifest, t: usize, views: &[View]) -> Vec<String> {
    let Some(tuple) = m.tuples.get(t) else {
        return Vec::new();
    };
    let Some(reference) = views.first() else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for (i, (v, &frame)) in views.iter().skip(1).zip(&tuple.sources).enumerate() {
        let baseline = crate::video::baseline(&reference.pose, &v.pose);
        if frame == tuple.reference {
            out.push(format!(
                "tuple {t}: source {} is the reference frame itself ({frame})",
                i + 1
            ));
        } else if baseline < MIN_BASELINE {
            out.push(format!(
                "tuple {t}: source {} (frame {frame}) is {:.2} mm from the reference camera: \
                 no baseline, so no parallax to measure depth from",
                i + 1,
                baseline * 1e3
            ));
        }
    }
    out
}

/// [`load_tuple`] and the tuple's [`geometry_warnings`].
fn load_tuple_views(
    m: &Manifest,
    dir: &Path,
    t: usize,
    spec: &Spec,
) -> Result<(Vec<View>, Vec<String>)> {
    let tuple = m
        .tuples
        .get(t)
        .with_context(|| format!("the scene has {} tuple(s), no tuple {t}", m.tuples.len()))?;
    let nv = spec.views as usize;
    ensure!(
        tuple.sources.len() >= nv,
        "tuple {t} has {} source view(s), the spec needs {nv}",
        tuple.sources.len()
    );
    let (ww, hh) = (spec.width as usize, spec.height as usize);
    let views = std::iter::once(tuple.reference)
        .chain(tuple.sources.iter().copied().take(nv))
        .map(|i| Ok(load_view(m, dir, i)?.fit(ww, hh)))
        .collect::<Result<Vec<_>>>()?;
    let warnings = geometry_warnings(m, t, &views);
    Ok((views, warnings))
}

impl Net<'_> {
    /// The spec of the network.
    pub fn spec(&self) -> Result<Spec> {
        Ok(match self {
            Net::Reference(w) => w.spec,
            Net::Core(c) => *c.engine().spec(),
        })
    }
}

/// Runs `net` on tuple `t` of a scene folder.
pub fn estimate(m: &Manifest, dir: &Path, t: usize, net: &mut Net<'_>) -> Result<Estimate> {
    let (views, warnings) = load_tuple_views(m, dir, t, &net.spec()?)?;
    let mut e = estimate_views(views, net)?;
    e.warnings = warnings;
    Ok(e)
}

/// Runs `net` on loaded views (reference first, fitted to the spec's size as
/// [`load_tuple`] returns them), so that callers comparing several networks on
/// one tuple decode its images once.
pub fn estimate_views(views: Vec<View>, net: &mut Net<'_>) -> Result<Estimate> {
    let spec = net.spec()?;
    let (ww, hh) = (spec.width as usize, spec.height as usize);
    let (depth, low_depths, full_depths) = match net {
        Net::Reference(w) => {
            let input = Input {
                images: views.iter().map(|v| v.rgb.as_slice()).collect(),
                k: views.iter().map(|v| v.k).collect(),
                poses: views.iter().map(|v| v.pose).collect(),
            };
            let net = Reference::new(w);
            let out = net.forward(&input, &Inject::default())?;
            let mut low = vec![out.init_depth.clone()];
            for d in &out.depths {
                low.push(d.flatten_all()?.to_vec1::<f32>()?);
            }
            let full = net.full_res_per_iteration(&out)?;
            (out.depth()?, low, full)
        }
        Net::Core(c) => {
            let rgb8: Vec<Vec<u8>> = views.iter().map(|v| to_rgb8(&v.rgb)).collect();
            let input = CoreInput {
                images: rgb8.iter().map(|v| v.as_slice()).collect(),
                k: views.iter().map(|v| v.k).collect(),
                poses: views.iter().map(|v| v.pose).collect(),
            };
            let mut taps = Collect {
                only: vec!["depth.init", "logd"],
                ..Default::default()
            };
            let (depth, _) = c.run(&input, &mut taps)?;
            let mut low = vec![taps
                .map
                .get(&("depth.init".to_string(), 0, 0))
                .context("no initial depth")?
                .v
                .clone()];
            for i in 0..spec.depth_iters {
                let l = taps
                    .map
                    .get(&("logd".to_string(), 0, i))
                    .context("missing refinement iteration")?;
                low.push(l.v.iter().map(|x| x.exp()).collect());
            }
            (depth, low, Vec::new())
        }
    };
    check_depth(&depth)?;
    let view = views.into_iter().next().context("no reference view")?;
    let metrics = match &view.depth {
        Some(gt) => {
            let (_, _, gt_low) = low_res_depth(gt, ww, hh, 8);
            compute(&depth, gt).map(|final_depth| StageMetrics {
                final_depth,
                init_low: compute(&low_depths[0], &gt_low),
                iterations_low: low_depths[1..]
                    .iter()
                    .map(|d| compute(d, &gt_low))
                    .collect(),
                iterations_full: full_depths.iter().map(|d| compute(d, gt)).collect(),
            })
        }
        None => None,
    };
    Ok(Estimate {
        view,
        depth,
        low_depths,
        full_depths,
        metrics,
        warnings: Vec::new(),
    })
}

/// Refuses a depth map with non-finite or non-positive values: the network's
/// output is `exp(log depth)`, so such a value means it overflowed or saturated
/// (bad or badly quantized weights), and writing it would give an all-zero
/// `depth.png`, an empty point cloud and metrics of nulls with exit status 0.
pub fn check_depth(depth: &[f32]) -> Result<()> {
    let bad = depth
        .iter()
        .filter(|d| !(d.is_finite() && **d > 0.0))
        .count();
    anyhow::ensure!(
        bad == 0,
        "the network produced {bad} of {} depth values that are not finite and positive \
         (its activations overflowed or saturated: check the weights); nothing written",
        depth.len()
    );
    Ok(())
}

/// The files of an estimate, in memory (written together by the caller).
pub struct Outputs {
    /// `depth.png`: 16-bit grey, millimetres (0 = no value, saturates at 65.535 m).
    pub depth_png: Vec<u8>,
    /// `depth.npy`: the network's depth exactly, `f32` metres, `height x width`
    /// (NumPy's format, little-endian, C order).
    pub depth_npy: Vec<u8>,
    /// `depth_color.png`: image | estimate | ground truth (if any), one colour scale.
    pub color_png: Vec<u8>,
    /// `points.ply`: coloured point cloud in world coordinates (binary PLY).
    pub ply: Vec<u8>,
    /// `metrics.json`, when the reference has ground truth.
    pub metrics_json: Option<String>,
}

/// Depth in metres as the 16-bit PNG's millimetres (0 = no value; saturates at
/// 65.535 m).
pub fn millimetres(depth: &[f32]) -> Vec<u16> {
    depth
        .iter()
        .map(|d| {
            if d.is_finite() && *d > 0.0 {
                (d * 1000.0).round().clamp(0.0, 65535.0) as u16
            } else {
                0
            }
        })
        .collect()
}

/// Encodes an estimate's files.
pub fn outputs(e: &Estimate) -> Result<Outputs> {
    let v = &e.view;
    let (w, h) = (v.width, v.height);
    let depth_png = png_gray16(w, h, &millimetres(&e.depth))?;
    let depth_npy = npy_f32(h, w, &e.depth);
    let range = match &v.depth {
        Some(gt) => depth_range(gt),
        None => depth_range(&e.depth),
    }
    .unwrap_or((0.1, 10.0));
    let img = Picture::from_rgb_f32(w, h, &v.rgb);
    let est = depth_picture(w, h, &e.depth, range);
    let color = match &v.depth {
        Some(gt) => Picture::row(&[&img, &est, &depth_picture(w, h, gt, range)], 4),
        None => Picture::row(&[&img, &est], 4),
    };
    let color_png = png_rgb8(color.width, color.height, &color.rgb)?;
    let ply = ply(v, &e.depth);
    let metrics_json = e
        .metrics
        .as_ref()
        .map(serde_json::to_string_pretty)
        .transpose()?;
    Ok(Outputs {
        depth_png,
        depth_npy,
        color_png,
        ply,
        metrics_json,
    })
}

/// Binary little-endian PLY of every pixel with depth, in world coordinates
/// (camera-to-world pose applied), coloured by the image.
pub fn ply(v: &View, depth: &[f32]) -> Vec<u8> {
    let [fx, fy, cx, cy] = v.k;
    let p = &v.pose;
    let mut pts: Vec<([f32; 3], [u8; 3])> = Vec::new();
    for y in 0..v.height {
        for x in 0..v.width {
            let d = depth[y * v.width + x] as f64;
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let c = [(x as f64 - cx) / fx * d, (y as f64 - cy) / fy * d, d];
            let wp: Vec<f32> = (0..3)
                .map(|i| (p[i][0] * c[0] + p[i][1] * c[1] + p[i][2] * c[2] + p[i][3]) as f32)
                .collect();
            let i = (y * v.width + x) * 3;
            let col = [0, 1, 2].map(|k| (v.rgb[i + k].clamp(0.0, 1.0) * 255.0).round() as u8);
            pts.push(([wp[0], wp[1], wp[2]], col));
        }
    }
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment corrdepth estimate, world coordinates in metres\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        pts.len()
    );
    let mut out = header.into_bytes();
    for (xyz, c) in pts {
        for v in xyz {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&c);
    }
    out
}
