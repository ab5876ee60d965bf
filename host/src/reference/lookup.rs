//! The float reference's correlation: the pyramid of one pair and the radius-3
//! lookup around matched coordinates, in the core's layouts.

use super::Reference;
use anyhow::{ensure, Context, Result};
use candle_core::{DType, Tensor, D};
use corrdepth_core::corr::{CHANNELS, LEVELS, RADIUS, WINDOW, WINDOW_LEN};
use corrdepth_core::spec::LevelRule;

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

impl Reference<'_> {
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

    /// Stage 2: the correlation pyramid of the reference's features against each
    /// source view's, from the `fnet` outputs `[views + 1, D, h, w]` (reference
    /// first); one pyramid per source view, in input order.
    pub(super) fn pyramids(&self, features: &Tensor) -> Result<Vec<RefPyramid>> {
        let reference = features.get(0)?;
        (0..self.spec.views as usize)
            .map(|k| self.pyramid(&reference, &features.get(k + 1)?))
            .collect()
    }
}
