//! Timing the network on the host: `corrdepth bench` (the float reference and the
//! core in f32 / f16 / q8 on one scene, medians of the runs) and, with
//! `--layers`, the q8 core's wall time per tap, each tap timed from the one
//! before it.
//!
//! The engine calls [`Taps::tap`] after every named stage (a convolution, a
//! lookup, an update; see `corrdepth_core::engine::taps`); the time between two
//! taps is the work of the second one's stage. The timer's `Taps::wants` is `false`, so the
//! engine does nothing extra for the taps (no tensor copies): the inference is
//! the one [`corrdepth_core::NoTaps`] runs, plus one clock read per tap.

use crate::corenet::{CoreInput, CoreNet};
use crate::export::{calibrate, calibration_inputs, export_float, export_q8, CALIB_SEED};
use crate::golden::{agreement, reference_run, scene_input};
use crate::weights::Weights;
use anyhow::Result;
use corrdepth_core::engine::NoTaps;
use corrdepth_core::{Engine, Precision, Tap, Taps};
use std::path::Path;
use std::time::Instant;

/// Seconds and calls per tap name in one inference, in the order the names first
/// come.
struct Timer {
    last: Instant,
    taps: Vec<(&'static str, f64, usize)>,
}

impl Taps for Timer {
    fn tap(&mut self, t: &Tap<'_>) {
        let now = Instant::now();
        let i = match self.taps.iter().position(|&(n, ..)| n == t.name) {
            Some(i) => i,
            None => {
                self.taps.push((t.name, 0.0, 0));
                self.taps.len() - 1
            }
        };
        self.taps[i].1 += (now - self.last).as_secs_f64();
        self.taps[i].2 += 1;
        self.last = Instant::now();
    }

    fn wants(&self) -> bool {
        false
    }
}

/// One row of [`layer_times`]: a tap, how often it fires per inference, and the
/// median over the runs of its milliseconds per inference.
pub struct LayerTime {
    /// The tap's name (`fnet.b1.conv1`, `flow.corr`, ...).
    pub name: &'static str,
    /// Calls per inference (iterations, views, pixels for the lookups).
    pub calls: usize,
    /// Median milliseconds per inference.
    pub ms: f64,
}

/// Per-tap times of `runs` inferences of `net` on `input` (one untimed first),
/// and the median total milliseconds per inference.
pub fn layer_times(
    net: &mut CoreNet,
    input: &CoreInput<'_>,
    runs: usize,
) -> Result<(Vec<LayerTime>, f64)> {
    anyhow::ensure!(runs >= 1, "at least one run");
    let mut per_run = Vec::new();
    let mut totals = Vec::new();
    for i in 0..=runs {
        let start = Instant::now();
        let mut timer = Timer {
            last: start,
            taps: Vec::new(),
        };
        net.run(input, &mut timer)?;
        if i > 0 {
            totals.push(start.elapsed().as_secs_f64() * 1e3);
            per_run.push(timer.taps);
        }
    }
    let rows = per_run[0]
        .iter()
        .enumerate()
        .map(|(i, &(name, _, calls))| {
            // The run's time for this tap (0 if its taps came in another order).
            let ms = per_run
                .iter()
                .map(|taps| {
                    taps.get(i)
                        .filter(|t| t.0 == name)
                        .map_or(0.0, |t| t.1 * 1e3)
                })
                .collect();
            LayerTime {
                name,
                calls,
                ms: median(ms),
            }
        })
        .collect();
    Ok((rows, median(totals)))
}

/// `corrdepth bench`: times the reference and the core in f32 / f16 / q8; with
/// `layers`, then the q8 core's time per tap ([`layer_times`]).
pub fn run(
    w: &Weights,
    scene: &Path,
    runs: usize,
    calib_scenes: usize,
    layers: bool,
) -> Result<()> {
    let (imgs, k, poses) = scene_input(w, scene)?;
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all".into());
    println!(
        "scene {} ({}x{}, {} source views), {runs} runs each; candle threads: {threads}, core: 1 thread",
        scene.file_name().unwrap_or(scene.as_os_str()).to_string_lossy(),
        w.spec.width,
        w.spec.height,
        w.spec.views
    );
    let mut times = Vec::new();
    let mut reference = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        let out = reference_run(w, &imgs, &k, &poses)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        reference = out.depth()?;
    }
    let ref_ms = median(times);
    println!(
        "{:<18} {:>10} {:>8} {:>10} {:>8} {:>12} {:>12}",
        "backend", "median ms", "speedup", "AbsRel", "d<1.25", "arena bytes", "weights B"
    );
    println!(
        "{:<18} {:>10.1} {:>8} {:>10} {:>8} {:>12} {:>12}",
        "reference (candle)",
        ref_ms,
        "1.00",
        "-",
        "-",
        "-",
        w.to_bytes()?.len()
    );
    #[cfg(feature = "torch")]
    libtorch_row(w, &imgs, &k, &poses, runs, ref_ms, &reference)?;
    let f32b = export_float(w, Precision::F32)?;
    let cal = calibration_inputs(&w.spec, calib_scenes, CALIB_SEED);
    let am = calibrate(&f32b, &cal, || {})?;
    let files = [
        ("core f32", f32b.clone()),
        ("core f16", export_float(w, Precision::F16)?),
        ("core q8", export_q8(w, &am)?),
    ];
    for (name, bytes) in files {
        let mut net = CoreNet::new(&bytes)?;
        let input = CoreInput {
            images: imgs.iter().map(|v| v.as_slice()).collect(),
            k: k.clone(),
            poses: poses.clone(),
        };
        let mut times = Vec::new();
        let mut depth = Vec::new();
        for _ in 0..runs {
            let t = Instant::now();
            let (d, _) = net.run(&input, &mut NoTaps)?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
            depth = d;
        }
        let ms = median(times);
        let (ar, d1) = agreement(&depth, &reference);
        let p = net.precision();
        println!(
            "{:<18} {:>10.1} {:>8.2} {:>10.5} {:>7.2}% {:>12} {:>12}",
            name,
            ms,
            ref_ms / ms,
            ar,
            100.0 * d1,
            Engine::arena_len(&w.spec, p),
            bytes.len()
        );
        if p == Precision::Q8 {
            split_row(&mut net, &input, runs, (ms, ref_ms), &depth)?;
        }
        if layers && p == Precision::Q8 {
            let (rows, total) = layer_times(&mut net, &input, runs)?;
            print_layer_times(&rows, total);
        }
    }
    Ok(())
}

/// The q8 row again on two threads (`CoreNet::run_split`): its time, its speed-up
/// over the one-thread row (`one_ms`) and whether its depth equals that row's
/// bit for bit (`depth`; an error if not).
fn split_row(
    net: &mut CoreNet,
    input: &CoreInput<'_>,
    runs: usize,
    (one_ms, ref_ms): (f64, f64),
    depth: &[f32],
) -> Result<()> {
    let mut times = Vec::new();
    net.run_split(input)?; // the helper arena's first touch, untimed
    for _ in 0..runs {
        let t = Instant::now();
        let (split, _) = net.run_split(input)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        anyhow::ensure!(
            split
                .iter()
                .map(|d| d.to_bits())
                .eq(depth.iter().map(|d| d.to_bits())),
            "the two-thread q8 depth differs from the one-thread depth"
        );
    }
    let ms = median(times);
    println!(
        "{:<18} {:>10.1} {:>8.2} {:>19} {:>12}",
        "core q8, 2 threads",
        ms,
        ref_ms / ms,
        format!("x{:.2} of 1 thread", one_ms / ms),
        "(same bits)"
    );
    Ok(())
}

/// The per-tap table of `corrdepth bench --layers`, in inference order.
fn print_layer_times(rows: &[LayerTime], total: f64) {
    println!("\ncore q8 per tap (median of the runs; a tap's time runs from the tap before it):");
    println!("{:<22} {:>6} {:>9} {:>7}", "tap", "calls", "ms", "share");
    for r in rows {
        println!(
            "{:<22} {:>6} {:>9.3} {:>6.1}%",
            r.name,
            r.calls,
            r.ms,
            100.0 * r.ms / total
        );
    }
    let sum: f64 = rows.iter().map(|r| r.ms).sum();
    println!(
        "{:<22} {:>6} {:>9.3} {:>6.1}%  (whole inference, timed around it: {total:.3} ms)",
        "sum of taps",
        "",
        sum,
        100.0 * sum / total
    );
}

/// The median of `v` (not empty).
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// The row of the same weights in libtorch (feature `torch`): the torch
/// backend's forward pass in fp32 on the CPU, one intra-op thread, without
/// autograd, timed like the others (median of `runs` after one untimed run),
/// its depth against the candle reference's.
#[cfg(feature = "torch")]
fn libtorch_row(
    w: &Weights,
    imgs: &[Vec<u8>],
    k: &[[f64; 4]],
    poses: &[[[f64; 4]; 4]],
    runs: usize,
    ref_ms: f64,
    reference: &[f32],
) -> Result<()> {
    use crate::training::torch::{net::values, Precision as TorchPrecision, TorchNet};
    use anyhow::Context;
    tch::set_num_threads(1);
    let _no_grad = tch::no_grad_guard();
    let net = TorchNet::from_weights(w, tch::Device::Cpu, TorchPrecision::F32, false)?;
    let images: Vec<Vec<f32>> = imgs
        .iter()
        .map(|v| v.iter().map(|&u| u as f32 / 255.0).collect())
        .collect();
    let input = crate::reference::Input {
        images: images.iter().map(|v| v.as_slice()).collect(),
        k: k.to_vec(),
        poses: poses.to_vec(),
    };
    let mut times = Vec::new();
    let mut depth = Vec::new();
    for i in 0..=runs {
        let t = Instant::now();
        let out = net.forward(&input)?;
        let last = out.up_depths.last().context("no output depth")?;
        depth = values(last)?;
        if i > 0 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let ms = median(times);
    let (ar, d1) = agreement(&depth, reference);
    println!(
        "{:<18} {:>10.1} {:>8.2} {:>10.5} {:>7.2}% {:>12} {:>12}",
        "libtorch fp32",
        ms,
        ref_ms / ms,
        ar,
        100.0 * d1,
        "-",
        w.to_bytes()?.len()
    );
    Ok(())
}
