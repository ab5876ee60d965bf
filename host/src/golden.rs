//! Golden stage tensors of the float reference (`corrdepth golden`), and the
//! inputs and agreement measure the golden tests and `corrdepth bench` share.
//!
//! # Golden files (one folder per scene, all `.npy` f32, HWC flattened to 2-D)
//! | file | shape | what |
//! |---|---|---|
//! | `features.npy` | `(views + 1) h8, w8 D` | `fnet` output of every image, reference first |
//! | `context.npy` | `h8, w8 (hidden + context)` | `cnet.out` (F3, before tanh / relu) |
//! | `flow_v{k}_i{t}.npy` | `h8, w8 2` | flow of source view k after flow iteration t (x, y) |
//! | `init_depth.npy` | `h8, w8` | triangulated, filled initial depth (metres) |
//! | `depth_i{t}.npy` | `h8, w8` | depth after refinement iteration t (metres) |
//! | `up_s1.npy`, `up_s2.npy` | `h/4, w/4`; `h/2, w/2` | depth after upsampling stages 1, 2 |
//! | `depth.npy` | `h, w` | the final depth |
//! | `meta.json` | | weights, spec, scene, triangulation counts |
//!
//! The input is tuple 0 of the scene, fitted to the spec's size and rounded to
//! RGB8 (the core's input), given to the reference as `u / 255`.

use crate::corenet::{to_rgb8, CoreInput, CoreNet, Views8};
use crate::io::{npy_f32, Manifest};
use crate::pipeline::load_tuple;
use crate::reference::{Inject, Input, Reference};
use crate::weights::{spec_to_json, Weights};
use anyhow::{Context, Result};
use candle_core::Tensor;
use corrdepth_core::engine::NoTaps;
use corrdepth_core::Precision;
use std::path::Path;

/// `[1, C, H, W]` (or `[C, H, W]`) to HWC values and `(h, w, c)`.
pub fn to_hwc(t: &Tensor) -> Result<(usize, usize, usize, Vec<f32>)> {
    let t = if t.rank() == 4 { t.get(0)? } else { t.clone() };
    let (c, h, w) = t.dims3()?;
    let v = t
        .permute((1, 2, 0))?
        .contiguous()?
        .flatten_all()?
        .to_vec1::<f32>()?;
    Ok((h, w, c, v))
}

/// The inputs of tuple 0 of a scene folder: RGB8 images, K, poses.
pub fn scene_input(w: &Weights, dir: &Path) -> Result<Views8> {
    let (m, d) = Manifest::load(dir)?;
    let views = load_tuple(&m, &d, 0, &w.spec)?;
    Ok((
        views.iter().map(|v| to_rgb8(&v.rgb)).collect(),
        views.iter().map(|v| v.k).collect(),
        views.iter().map(|v| v.pose).collect(),
    ))
}

/// The reference on RGB8 inputs (as `u / 255`).
pub fn reference_run(
    w: &Weights,
    imgs: &[Vec<u8>],
    k: &[[f64; 4]],
    poses: &[[[f64; 4]; 4]],
) -> Result<crate::reference::Output> {
    let f: Vec<Vec<f32>> = imgs
        .iter()
        .map(|v| v.iter().map(|&u| u as f32 / 255.0).collect())
        .collect();
    let input = Input {
        images: f.iter().map(|v| v.as_slice()).collect(),
        k: k.to_vec(),
        poses: poses.to_vec(),
    };
    Reference::new(w).forward(&input, &Inject::default())
}

pub use corrdepth_core::fixture::digest;

/// `input.bin`: what the core-only tests and the firmware (no image decoder
/// there) run on; the format is [`corrdepth_core::fixture`]'s, which parses it.
pub fn input_bin(
    imgs: &[Vec<u8>],
    k: &[[f64; 4]],
    poses: &[[[f64; 4]; 4]],
    w: usize,
    h: usize,
) -> Vec<u8> {
    let mut b = corrdepth_core::fixture::MAGIC.to_vec();
    for v in [imgs.len() as u32, w as u32, h as u32] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    for (kk, p) in k.iter().zip(poses) {
        for v in kk {
            b.extend_from_slice(&(*v as f32).to_le_bytes());
        }
        for r in p {
            for v in r {
                b.extend_from_slice(&(*v as f32).to_le_bytes());
            }
        }
    }
    for im in imgs {
        b.extend_from_slice(im);
    }
    b
}

/// The golden files of one scene folder; with `core_q8` (a q8 weights file) also
/// `input.bin` and `q8.digest` (the digest of that file's depth on this input,
/// which every target must reproduce bit for bit).
pub fn make(
    w: &Weights,
    dir: &Path,
    weights_path: Option<&Path>,
    core_q8: Option<&[u8]>,
) -> Result<Vec<(String, Vec<u8>)>> {
    let (imgs, k, poses) = scene_input(w, dir)?;
    let out = reference_run(w, &imgs, &k, &poses)?;
    let mut q8_digest = None;
    if let Some(q8) = core_q8 {
        let mut net = CoreNet::new(q8)?;
        {
            let e = net.engine();
            anyhow::ensure!(
                e.precision() == Precision::Q8 && *e.spec() == w.spec,
                "--core-weights must be a q8 file of the same spec"
            );
        }
        let input = CoreInput {
            images: imgs.iter().map(|v| v.as_slice()).collect(),
            k: k.clone(),
            poses: poses.clone(),
        };
        let (d, _) = net.run(&input, &mut NoTaps)?;
        q8_digest = Some(digest(&d));
    }
    let s = w.spec;
    let (h, wd) = (s.low_h(), s.low_w());
    let mut files = Vec::new();
    let nv = s.views as usize + 1;
    let mut feats = Vec::new();
    for v in 0..nv {
        let (_, _, c, x) = to_hwc(&out.features.get(v)?)?;
        anyhow::ensure!(c == s.feat as usize, "feature channels");
        feats.extend(x);
    }
    files.push((
        "features.npy".into(),
        npy_f32(nv * h, wd * s.feat as usize, &feats),
    ));
    let (_, _, c, ctx) = to_hwc(&out.context[2])?;
    files.push(("context.npy".into(), npy_f32(h, wd * c, &ctx)));
    for (vk, fl) in out.flows.iter().enumerate() {
        for (t, f) in fl.iter().enumerate() {
            let (_, _, _, x) = to_hwc(f)?;
            files.push((format!("flow_v{vk}_i{t}.npy"), npy_f32(h, wd * 2, &x)));
        }
    }
    files.push(("init_depth.npy".into(), npy_f32(h, wd, &out.init_depth)));
    for (t, d) in out.depths.iter().enumerate() {
        files.push((
            format!("depth_i{t}.npy"),
            npy_f32(h, wd, &d.flatten_all()?.to_vec1::<f32>()?),
        ));
    }
    for (i, d) in out.up_depths.iter().enumerate() {
        let (hh, ww, _, x) = to_hwc(d)?;
        let name = if i == 2 {
            "depth.npy".to_string()
        } else {
            format!("up_s{}.npy", i + 1)
        };
        files.push((name, npy_f32(hh, ww, &x)));
    }
    if let Some(dg) = q8_digest {
        files.push((
            "input.bin".into(),
            input_bin(&imgs, &k, &poses, s.width as usize, s.height as usize),
        ));
        files.push(("q8.digest".into(), format!("{dg:016x}\n").into_bytes()));
    }
    let meta = serde_json::json!({
        "weights": weights_path.map(|p| p.display().to_string()),
        "note": w.note,
        "trained": w.trained,
        "spec": serde_json::from_str::<serde_json::Value>(&spec_to_json(&s))?,
        "scene": dir.file_name().map(|n| n.to_string_lossy().into_owned()),
        "triangulation": {
            "valid": out.init_stats.valid,
            "fill_depth": out.init_stats.fill_depth,
        },
        "regenerate": "./scripts/fixtures (corrdepth golden --weights <weights> --core-weights <q8 file>)",
    });
    files.push((
        "meta.json".into(),
        (serde_json::to_string_pretty(&meta)? + "\n").into_bytes(),
    ));
    Ok(files)
}

/// AbsRel and δ < 1.25 of `a` against `b`.
pub fn agreement(a: &[f32], b: &[f32]) -> (f64, f64) {
    let mut s = 0.0;
    let mut good = 0usize;
    let mut n = 0usize;
    for (x, y) in a.iter().zip(b) {
        if !(y.is_finite() && *y > 0.0) {
            continue;
        }
        n += 1;
        s += ((x - y).abs() / y) as f64;
        if x.is_finite() && *x > 0.0 && (x / y).max(y / x) < 1.25 {
            good += 1;
        }
    }
    (s / n.max(1) as f64, good as f64 / n.max(1) as f64)
}

/// Loads a golden `.npy` as `(rows, cols, values)`.
pub fn load_npy(dir: &Path, name: &str) -> Result<(usize, usize, Vec<f32>)> {
    let p = dir.join(name);
    let b = std::fs::read(&p).with_context(|| format!("cannot read {}", p.display()))?;
    crate::io::parse_npy(&b)
}
