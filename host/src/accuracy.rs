//! The accuracy comparison behind `corrdepth eval --compare`: the float reference,
//! the core at f16 and q8, and two baselines, all on the same tuples, with the
//! paper's metrics (see [`crate::metrics`]) and the error after each refinement
//! iteration (the paper's Fig. 7).
//!
//! # Baselines
//! - **Triangulated flow init**: the reference's 1/8-resolution depth after the
//!   flow stage and closed-form triangulation, before any depth refinement,
//!   bilinearly upsampled to full resolution ([`upsample_bilinear`]).
//! - **Median constant**: every pixel of every tuple gets one depth, the median
//!   ground-truth depth of [`MEDIAN_SCENES`] *training* scenes (seeds
//!   [`crate::training::step::TRAIN_SEEDS`]+), so the baseline sees nothing of the test set.

use crate::corenet::CoreNet;
use crate::datasets::open_scene;
use crate::io::View;
use crate::metrics::{compute, Metrics};
use crate::parallax::{label, parallax_map, Binned, EDGES};
use crate::pipeline::{estimate_views, load_tuple, Estimate, Net};
use crate::plane_sweep::{plane_sweep, SweepConfig};
use crate::raft::{triangulated_depth, Raft};
use crate::reference::cameras;
use crate::synth::{generate, SynthConfig};
use crate::training::step::TRAIN_SEEDS;
use crate::viz::{line_chart, Picture};
use crate::weights::Weights;
use anyhow::{Context, Result};
use corrdepth_core::geometry::Cameras;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Training scenes whose pooled ground truth gives the median-constant baseline.
pub const MEDIAN_SCENES: u64 = 64;

/// One row of the comparison.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// What produced the depth.
    pub name: String,
    /// Mean over tuples of the final full-resolution metrics.
    pub metrics: Metrics,
    /// Mean 1/8-resolution AbsRel after triangulation (index 0) and after each
    /// refinement iteration (empty for the baselines).
    pub iter_abs_rel: Vec<f64>,
    /// Mean full-resolution AbsRel of the output after 0, 1, ..., N refinement
    /// iterations (the float reference only; empty otherwise).
    pub iter_abs_rel_full: Vec<f64>,
    /// Tuples evaluated.
    pub tuples: usize,
    /// The final depth's errors pooled by ground-truth parallax ([`crate::parallax`]).
    pub by_parallax: Binned,
}

/// Bilinear upsampling of a `lw x lh` map by `f` with the pixel-centre convention:
/// full-resolution pixel `u` samples the low map at `(u + 0.5) / f - 0.5`, clamped
/// to the border. Output is `lw*f x lh*f`, row-major.
pub fn upsample_bilinear(low: &[f32], lw: usize, lh: usize, f: usize) -> Vec<f32> {
    let (w, h) = (lw * f, lh * f);
    let coord = |u: usize, n: usize| {
        let x = ((u as f64 + 0.5) / f as f64 - 0.5).clamp(0.0, (n - 1) as f64);
        let i = (x.floor() as usize).min(n.saturating_sub(2));
        (i, x - i as f64)
    };
    let mut out = vec![0.0f32; w * h];
    if lw == 0 || lh == 0 {
        return out;
    }
    for y in 0..h {
        let (y0, fy) = if lh == 1 { (0, 0.0) } else { coord(y, lh) };
        let y1 = (y0 + 1).min(lh - 1);
        for x in 0..w {
            let (x0, fx) = if lw == 1 { (0, 0.0) } else { coord(x, lw) };
            let x1 = (x0 + 1).min(lw - 1);
            let at = |yy: usize, xx: usize| low[yy * lw + xx] as f64;
            let top = at(y0, x0) * (1.0 - fx) + at(y0, x1) * fx;
            let bot = at(y1, x0) * (1.0 - fx) + at(y1, x1) * fx;
            out[y * w + x] = (top * (1.0 - fy) + bot * fy) as f32;
        }
    }
    out
}

/// The median valid ground-truth depth (metres) over `n` training scenes rendered at
/// `width x height`.
pub fn median_training_depth(width: usize, height: usize, n: u64) -> f32 {
    let cfg = SynthConfig {
        width,
        height,
        sources: 0,
        supersample: 1,
    };
    let mut all: Vec<f32> = (0..n)
        .flat_map(|i| generate(&cfg, TRAIN_SEEDS + i).frames[0].depth.clone())
        .filter(|d| d.is_finite() && *d > 0.0)
        .collect();
    if all.is_empty() {
        return 1.0;
    }
    let mid = all.len() / 2;
    all.select_nth_unstable_by(mid, f32::total_cmp);
    all[mid]
}

/// The median valid ground-truth depth (metres) over every frame with depth of a
/// scene (e.g. a real data set's training split), each fitted to `width x height`.
pub fn median_scene_depth(scene: &Path, width: usize, height: usize) -> Result<f32> {
    let (m, dir) = open_scene(scene)?;
    let mut all = Vec::new();
    for i in 0..m.frames.len() {
        if m.frames[i].depth.is_some() {
            let v = crate::io::load_view(&m, &dir, i)?.fit(width, height);
            all.extend(v.depth.unwrap_or_default().into_iter().filter(|d| *d > 0.0));
        }
    }
    anyhow::ensure!(
        !all.is_empty(),
        "{} has no ground-truth depth",
        scene.display()
    );
    let mid = all.len() / 2;
    all.select_nth_unstable_by(mid, f32::total_cmp);
    Ok(all[mid])
}

/// A network under comparison: a row name and how to run it.
pub enum Contender<'a> {
    /// The candle float reference.
    Reference(&'a Weights),
    /// A core network (precision from its weights file).
    Core(String, CoreNet),
}

/// A "RAFT flow + triangulation" baseline ([`crate::raft::triangulated_depth`]):
/// its row name, the network, and its update count.
pub struct RaftBaseline {
    /// Row name, e.g. "baseline: RAFT-small flow + triangulation (12 updates)".
    pub name: String,
    /// The pretrained RAFT.
    pub raft: Raft,
    /// Flow updates (12 is RAFT's training unroll; its evaluation uses 24-32).
    pub iterations: usize,
}

/// Evaluates every contender and the baselines on every tuple of every scene in
/// `dirs`; `tick` is called once per tuple. The triangulated-init baseline comes from
/// the first contender, which must be the reference. Rows: contenders in order, then
/// the triangulated-init, plane-sweep ([`crate::plane_sweep`]), RAFT (`rafts`, in
/// order) and constant baselines.
pub fn compare(
    dirs: &[PathBuf],
    contenders: &mut [Contender<'_>],
    median: f32,
    sweep: &SweepConfig,
    rafts: &[RaftBaseline],
    mut tick: impl FnMut(),
) -> Result<Vec<Row>> {
    let names: Vec<String> = contenders
        .iter()
        .map(|c| match c {
            Contender::Reference(_) => "float reference".to_string(),
            Contender::Core(n, _) => n.clone(),
        })
        .collect();
    let Some(Contender::Reference(first)) = contenders.first() else {
        anyhow::bail!(
            "the first contender must be the float reference (the baselines come from it)"
        );
    };
    let spec = first.spec;
    let n = contenders.len();
    // Rows: the contenders, then the baselines (triangulated init, plane sweep,
    // the RAFTs, constant).
    let rows_total = n + 3 + rafts.len();
    let mut finals: Vec<Vec<Metrics>> = vec![Vec::new(); rows_total];
    let mut binned: Vec<Binned> = vec![Binned::default(); rows_total];
    let mut iters: Vec<Vec<Vec<f64>>> = vec![Vec::new(); n];
    let mut iters_full: Vec<Vec<Vec<f64>>> = vec![Vec::new(); n];
    for d in dirs {
        let (m, dir) = open_scene(d)?;
        for t in 0..m.tuples.len() {
            let views = load_tuple(&m, &dir, t, &spec)?;
            let gt = views[0].depth.as_deref().with_context(|| {
                format!(
                    "scene {} has no ground truth for its reference view",
                    d.display()
                )
            })?;
            let cams = cameras(
                &views.iter().map(|v| v.k).collect::<Vec<_>>(),
                &views.iter().map(|v| v.pose).collect::<Vec<_>>(),
            )
            .with_context(|| format!("cameras of scene {}", d.display()))?;
            let par = parallax_map(gt, views[0].width, views[0].height, &cams);
            for (ci, c) in contenders.iter_mut().enumerate() {
                let mut net = match c {
                    Contender::Reference(w) => Net::Reference(w),
                    Contender::Core(_, core) => Net::Core(core),
                };
                anyhow::ensure!(
                    net.spec()? == spec,
                    "{} has another spec than the float reference",
                    names[ci]
                );
                let e = estimate_views(views.clone(), &mut net)
                    .with_context(|| format!("{} on scene {}", names[ci], d.display()))?;
                let sm = e.metrics.clone().with_context(|| {
                    format!(
                        "scene {} has no ground truth for its reference view",
                        d.display()
                    )
                })?;
                finals[ci].push(sm.final_depth);
                binned[ci].add(&e.depth, gt, &par);
                let mut it = vec![sm.init_low.map_or(f64::NAN, |m| m.abs_rel)];
                it.extend(
                    sm.iterations_low
                        .iter()
                        .map(|m| m.map_or(f64::NAN, |m| m.abs_rel)),
                );
                iters[ci].push(it);
                if !sm.iterations_full.is_empty() {
                    iters_full[ci].push(
                        sm.iterations_full
                            .iter()
                            .map(|m| m.map_or(f64::NAN, |m| m.abs_rel))
                            .collect(),
                    );
                }
                if ci == 0 {
                    let depths = baseline_depths(&e, &views, &cams, median, sweep, rafts)
                        .with_context(|| format!("baselines on scene {}", d.display()))?;
                    for (row, depth) in (n..).zip(&depths) {
                        if let Some(mm) = compute(depth, gt) {
                            finals[row].push(mm);
                        }
                        binned[row].add(depth, gt, &par);
                    }
                }
            }
            tick();
        }
    }
    let mut rows = Vec::new();
    let all_names = names
        .iter()
        .cloned()
        .chain([
            "baseline: triangulated flow init".to_string(),
            format!(
                "baseline: plane sweep (ZNCC {w}x{w}, {p} planes {a}-{b} m)",
                w = sweep.window,
                p = sweep.planes,
                a = sweep.near,
                b = sweep.far
            ),
        ])
        .chain(rafts.iter().map(|r| r.name.clone()))
        .chain([format!("baseline: median constant ({median:.2} m)")]);
    // Per-tuple rows -> the mean of each column.
    let mean_columns = |v: &Vec<Vec<f64>>| -> Vec<f64> {
        let k = v.first().map_or(0, Vec::len);
        (0..k)
            .map(|j| v.iter().map(|r| r[j]).sum::<f64>() / v.len() as f64)
            .collect()
    };
    for (i, name) in all_names.enumerate() {
        let metrics = Metrics::mean(&finals[i]).context("no tuple had ground truth")?;
        let iter_abs_rel = iters.get(i).map_or(Vec::new(), mean_columns);
        let iter_abs_rel_full = iters_full.get(i).map_or(Vec::new(), mean_columns);
        rows.push(Row {
            name,
            metrics,
            iter_abs_rel,
            iter_abs_rel_full,
            tuples: finals[i].len(),
            by_parallax: binned[i].clone(),
        });
    }
    Ok(rows)
}

/// The baselines' depth maps of one tuple, in row order: the triangulated init of
/// the float reference's estimate `e` (bilinearly upsampled from 1/8), the plane
/// sweep, each RAFT flow + triangulation, the constant.
fn baseline_depths(
    e: &Estimate,
    views: &[View],
    cams: &Cameras,
    median: f32,
    sweep: &SweepConfig,
    rafts: &[RaftBaseline],
) -> Result<Vec<Vec<f32>>> {
    let (w, h) = (e.view.width, e.view.height);
    anyhow::ensure!(
        w.is_multiple_of(8) && h.is_multiple_of(8),
        "the input size {w}x{h} is not a multiple of 8"
    );
    let mut out = vec![
        upsample_bilinear(&e.low_depths[0], w / 8, h / 8, 8),
        plane_sweep(views, sweep),
    ];
    let images: Vec<&[f32]> = views.iter().map(|v| v.rgb.as_slice()).collect();
    for r in rafts {
        out.push(
            triangulated_depth(&r.raft, &images, w, h, cams, r.iterations)
                .with_context(|| r.name.clone())?,
        );
    }
    out.push(vec![median; w * h]);
    Ok(out)
}

/// The comparison as a Markdown table (the paper's AbsRel, Abs, SqRel, RMSE, δ<1.25, plus
/// δ<1.25² and δ<1.25³, in %), then the per-iteration 1/8 AbsRel of the networks
/// (and the float reference's full-resolution output after each iteration), then the
/// errors by parallax ([`parallax_markdown`]).
pub fn markdown(rows: &[Row]) -> String {
    let mut s = String::from(
        "| method | AbsRel | Abs (m) | SqRel (m) | RMSE (m) | δ<1.25 | δ<1.25² | δ<1.25³ |\n|---|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in rows {
        let m = &r.metrics;
        s += &format!(
            "| {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.1} % | {:.1} % | {:.1} % |\n",
            r.name,
            m.abs_rel,
            m.abs,
            m.sq_rel,
            m.rmse,
            100.0 * m.delta1,
            100.0 * m.delta2,
            100.0 * m.delta3
        );
    }
    let nets: Vec<&Row> = rows.iter().filter(|r| !r.iter_abs_rel.is_empty()).collect();
    if let Some(k) = nets.iter().map(|r| r.iter_abs_rel.len()).max() {
        s += "\n| 1/8 AbsRel | init |";
        for i in 1..k {
            s += &format!(" iter {i} |");
        }
        s += "\n|---|";
        s += &"---:|".repeat(k);
        s += "\n";
        for r in &nets {
            s += &format!("| {} |", r.name);
            for v in &r.iter_abs_rel {
                s += &format!(" {v:.4} |");
            }
            s += "\n";
        }
        for r in nets.iter().filter(|r| !r.iter_abs_rel_full.is_empty()) {
            s += &format!("| {}, full-resolution output |", r.name);
            for v in &r.iter_abs_rel_full {
                s += &format!(" {v:.4} |");
            }
            s += "\n";
        }
    }
    s += &parallax_markdown(rows);
    s
}

/// The final depth's pixel-pooled AbsRel and δ<1.25 per ground-truth parallax bin
/// ([`crate::parallax`]), with each bin's share of the valid pixels.
pub fn parallax_markdown(rows: &[Row]) -> String {
    let Some(first) = rows.first() else {
        return String::new();
    };
    let total: usize = first.by_parallax.pixels.iter().sum();
    let mut s = String::from("\n| parallax | pixels |");
    for r in rows {
        s += &format!(" {} AbsRel / δ<1.25 |", r.name);
    }
    s += "\n|---|---:|";
    s += &"---:|".repeat(rows.len());
    s += "\n";
    let cell = |a: f64, d: f64| format!(" {a:.3} / {:.1} % |", 100.0 * d);
    for b in 0..EDGES.len() {
        let px = first.by_parallax.pixels[b];
        s += &format!(
            "| {} | {:.1} % |",
            label(b),
            100.0 * px as f64 / total.max(1) as f64
        );
        for r in rows {
            s += &cell(r.by_parallax.abs_rel(b), r.by_parallax.delta1(b));
        }
        s += "\n";
    }
    s += "| all (pixel-pooled) | 100 % |";
    for r in rows {
        let (a, d) = r.by_parallax.pooled();
        s += &cell(a, d);
    }
    s + "\n"
}

/// The iteration plot (Fig. 7 of the paper): mean AbsRel after triangulation
/// (x = 0) and each refinement iteration: every network's 1/8 depth, and the float
/// reference's full-resolution output, one line each, with a legend.
pub fn iteration_chart(rows: &[Row]) -> Picture {
    const COLOURS: [[u8; 3]; 5] = [
        [40, 80, 200],
        [40, 160, 60],
        [200, 40, 40],
        [150, 60, 170],
        [230, 140, 20],
    ];
    let points = |v: &[f64]| -> Vec<(f64, f64)> {
        v.iter().enumerate().map(|(i, &y)| (i as f64, y)).collect()
    };
    let mut lines: Vec<(String, Vec<(f64, f64)>)> = rows
        .iter()
        .filter(|r| !r.iter_abs_rel.is_empty())
        .map(|r| (format!("{} (1/8)", r.name), points(&r.iter_abs_rel)))
        .collect();
    lines.extend(
        rows.iter()
            .filter(|r| !r.iter_abs_rel_full.is_empty())
            .map(|r| {
                (
                    format!("{} (full res)", r.name),
                    points(&r.iter_abs_rel_full),
                )
            }),
    );
    let series: Vec<_> = lines
        .iter()
        .zip(COLOURS.iter().cycle())
        .map(|((_, p), &c)| (p.as_slice(), c))
        .collect();
    let chart = line_chart(480, 300, &series, false);
    let mut pic = Picture::new(chart.width, chart.height + 24 + 14 * lines.len());
    pic.rgb.fill(255);
    pic.text(
        4,
        2,
        "ABSREL PER REFINEMENT ITERATION (0 = INIT)",
        2,
        [0, 0, 0],
    );
    pic.blit(&chart, 0, 16);
    for (i, ((n, _), c)) in lines.iter().zip(COLOURS.iter().cycle()).enumerate() {
        pic.text(6, chart.height + 22 + 14 * i, &format!("-- {n}"), 2, *c);
    }
    pic
}

/// Writes `table.md`, `metrics.json` and `iterations.png` into `out` (each file
/// atomically).
pub fn write_report(out: &Path, rows: &[Row], note: &str, input: [usize; 2]) -> Result<()> {
    use crate::io::{png_rgb8, write_atomic};
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let pic = iteration_chart(rows);
    let png = png_rgb8(pic.width, pic.height, &pic.rgb)?;
    let json = serde_json::to_string_pretty(
        &serde_json::json!({ "weights": note, "input": input, "rows": rows }),
    )?;
    write_atomic(&out.join("table.md"), markdown(rows).as_bytes())?;
    write_atomic(&out.join("metrics.json"), (json + "\n").as_bytes())?;
    write_atomic(&out.join("iterations.png"), &png)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upsampling_keeps_constants_and_interpolates_ramps() {
        let c = upsample_bilinear(&[2.5; 6], 3, 2, 8);
        assert_eq!(c.len(), 24 * 16);
        assert!(c.iter().all(|&v| (v - 2.5).abs() < 1e-6));
        // A ramp in x: low pixel i has value i; full-res position 8i+3.5 sits on its
        // centre (interior pixels; the border half-pixels are clamped).
        let r = upsample_bilinear(&[0.0, 1.0, 2.0, 3.0], 4, 1, 8);
        for i in 1..3 {
            let centre = (r[8 * i + 3] + r[8 * i + 4]) / 2.0;
            assert!((centre - i as f32).abs() < 1e-6, "pixel {i}: {centre}");
        }
        // Halfway between centres 0 and 1 (x = 8): value 0.5 + 1/16 step.
        assert!((r[8] - (8.5 / 8.0 - 0.5)).abs() < 1e-6);
        assert_eq!(r[0], 0.0);
        assert_eq!(r[31], 3.0);
    }

    #[test]
    fn median_depth_is_a_plausible_room_depth() {
        let m = median_training_depth(40, 32, 4);
        assert!(m > 0.5 && m < 20.0, "median {m}");
    }
}
