//! A training run's records in its folder: log.csv (loss per step), val.csv
//! and val-real.csv (validation per checkpoint), and curve.png; how a resumed
//! run trims them, and how a rerun's log is compared with a logged one.

use crate::io::write_atomic;
use anyhow::{Context, Result};
use std::path::Path;

/// The header of log.csv.
pub(super) const LOG_HEADER: &str = "step,loss,flow_loss,depth_loss,lr,seconds";

/// The header of val.csv and val-real.csv.
pub(super) const VAL_HEADER: &str =
    "step,abs_rel,abs,sq_rel,rmse,delta1,delta2,delta3,iter_abs_rel";

/// The step (first column) of a log.csv / val.csv row.
pub(super) fn row_step(line: &str) -> Option<u64> {
    line.split(',').next()?.parse().ok()
}

/// Keeps the logs consistent with the checkpoint: drops rows past step `start`.
pub(super) fn truncate_logs(out: &Path, start: u64) -> Result<()> {
    for (path, header) in [
        (out.join("log.csv"), LOG_HEADER),
        (out.join("val.csv"), VAL_HEADER),
        (out.join("val-real.csv"), VAL_HEADER),
    ] {
        let kept: Vec<String> = std::fs::read_to_string(&path)
            .unwrap_or_default()
            .lines()
            .skip(1)
            .filter(|line| row_step(line).is_some_and(|step| step <= start))
            .map(str::to_string)
            .collect();
        let mut text = String::from(header) + "\n";
        for line in kept {
            text += &(line + "\n");
        }
        write_atomic(&path, text.as_bytes())?;
    }
    Ok(())
}

/// The loss column of a training log: step -> loss.
pub(super) fn read_losses(path: &Path) -> Result<std::collections::BTreeMap<u64, f64>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(text
        .lines()
        .skip(1)
        .filter_map(|line| {
            let mut fields = line.split(',');
            Some((fields.next()?.parse().ok()?, fields.next()?.parse().ok()?))
        })
        .collect())
}

/// `train --compare-log`: this run's losses against a logged run's, at the common
/// steps. Fails above 5 % (relative) at any step: bit-identical on the machine that
/// logged the run; on other CPUs candle's gemm sums in another order and the curves
/// drift apart slowly, well within that at a few hundred steps.
pub(super) fn compare_logs(mine: &Path, logged: &Path) -> Result<()> {
    let (this_run, logged_run) = (read_losses(mine)?, read_losses(logged)?);
    let common: Vec<u64> = this_run
        .keys()
        .filter(|step| logged_run.contains_key(step))
        .copied()
        .collect();
    anyhow::ensure!(
        !common.is_empty(),
        "{} and {} share no step",
        mine.display(),
        logged.display()
    );
    println!(
        "{:>6} {:>12} {:>12} {:>10}",
        "step", "this run", "logged", "rel diff"
    );
    let mut worst = (common[0], 0.0f64);
    let count = common.len();
    for (index, step) in common.iter().enumerate() {
        let (mine, theirs) = (this_run[step], logged_run[step]);
        let relative = (mine - theirs).abs() / theirs.abs().max(1e-12);
        if relative > worst.1 {
            worst = (*step, relative);
        }
        if index < 5 || index + 1 == count || step % 50 == 0 {
            println!("{step:>6} {mine:>12.6} {theirs:>12.6} {relative:>10.2e}");
        }
    }
    println!(
        "{count} common steps; largest relative difference {:.2e} at step {}",
        worst.1, worst.0
    );
    anyhow::ensure!(
        worst.1 <= 0.05,
        "the rerun does not reproduce the logged loss curve: {:.1} % apart at step {}",
        100.0 * worst.1,
        worst.0
    );
    Ok(())
}

/// curve.png: training loss (moving average, log scale) and validation AbsRel.
pub(super) fn draw_curve(out: &Path) -> Result<()> {
    use crate::viz::{line_chart, Picture};
    let read = |path: &Path, column: usize| -> Vec<(f64, f64)> {
        std::fs::read_to_string(path)
            .unwrap_or_default()
            .lines()
            .skip(1)
            .filter_map(|line| {
                let fields: Vec<&str> = line.split(',').collect();
                Some((
                    fields.first()?.parse().ok()?,
                    fields.get(column)?.parse().ok()?,
                ))
            })
            .collect()
    };
    let raw = read(&out.join("log.csv"), 1);
    let mut smooth = Vec::with_capacity(raw.len());
    let mut average = None::<f64>;
    for (x, y) in raw {
        let value = average.map_or(y, |before| 0.98 * before + 0.02 * y);
        average = Some(value);
        smooth.push((x, value));
    }
    let val = read(&out.join("val.csv"), 1);
    // Synthetic validation in blue; real validation (val-real.csv), if any, in green.
    let val_real = read(&out.join("val-real.csv"), 1);
    let left = line_chart(320, 200, &[(&smooth, [200, 40, 40])], true);
    let mut series = vec![(&val[..], [40, 80, 200])];
    if !val_real.is_empty() {
        series.push((&val_real[..], [30, 150, 60]));
    }
    let right = line_chart(320, 200, &series, false);
    let picture = Picture::row(&[&left, &right], 8);
    write_atomic(
        &out.join("curve.png"),
        &crate::io::png_rgb8(picture.width, picture.height, &picture.rgb)?,
    )
}
