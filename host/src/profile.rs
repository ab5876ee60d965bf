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

/// Seconds per tap name in one inference, in the order the names first come.
struct Timer {
    last: Instant,
    names: Vec<&'static str>,
    seconds: Vec<f64>,
    calls: Vec<usize>,
}

impl Taps for Timer {
    fn tap(&mut self, t: &Tap<'_>) {
        let now = Instant::now();
        let i = match self.names.iter().position(|&n| n == t.name) {
            Some(i) => i,
            None => {
                self.names.push(t.name);
                self.seconds.push(0.0);
                self.calls.push(0);
                self.names.len() - 1
            }
        };
        self.seconds[i] += (now - self.last).as_secs_f64();
        self.calls[i] += 1;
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
    let mut per_run: Vec<Timer> = Vec::new();
    let mut totals = Vec::new();
    for i in 0..=runs {
        let start = Instant::now();
        let mut timer = Timer {
            last: start,
            names: Vec::new(),
            seconds: Vec::new(),
            calls: Vec::new(),
        };
        net.run(input, &mut timer)?;
        if i > 0 {
            totals.push(start.elapsed().as_secs_f64() * 1e3);
            per_run.push(timer);
        }
    }
    let first = &per_run[0];
    let rows = first
        .names
        .iter()
        .enumerate()
        .map(|(i, &name)| {
            let ms = per_run
                .iter()
                .map(|t| {
                    t.names
                        .get(i)
                        .filter(|&&n| n == name)
                        .map_or(0.0, |_| t.seconds[i] * 1e3)
                })
                .collect();
            LayerTime {
                name,
                calls: first.calls[i],
                ms: median(ms),
            }
        })
        .collect();
    Ok((rows, median(totals)))
}
