//! Stage 5 of the float reference: the learnt 2x upsampling stages to full
//! resolution, and the bilinear 2x matrix they start from.

use super::{Output, Reference};
use anyhow::{ensure, Context, Result};
use candle_core::{Device, Tensor};
use corrdepth_core::geometry::scale_coord;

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
