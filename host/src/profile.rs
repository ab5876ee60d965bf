//! Per-layer wall time of the core on the host (`corrdepth bench --layers`): each
//! tap's share of an inference, timed from the tap before it.
//!
//! The engine calls [`Taps::tap`] after every named stage (a convolution, a
//! lookup, an update; see `corrdepth_core::engine::taps`); the time between two
//! taps is the work of the second one's stage. [`Timer::wants`] is `false`, so the
//! engine does nothing extra for the taps (no tensor copies): the inference is
//! the one [`corrdepth_core::NoTaps`] runs, plus one clock read per tap (about
//! 3,500 per tiny inference, 20-30 ns each).

use crate::corenet::{CoreInput, CoreNet};
use crate::golden::median;
use anyhow::Result;
use corrdepth_core::{Tap, Taps};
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
