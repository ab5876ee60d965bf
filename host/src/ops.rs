//! The candle operations the float networks share: the reference network
//! ([`crate::reference`]) and RAFT as published ([`crate::raft`]).

use anyhow::Result;
use candle_core::{Tensor, D};

/// Epsilon of the normalisations, PyTorch's default (`InstanceNorm2d`,
/// `BatchNorm2d`).
pub const NORM_EPS: f64 = 1e-5;

/// Convolution of `[N, C, H, W]` `x` with kernel `k` (`[O, C, kh, kw]`) and bias `b`
/// (`[O]`), "same" zero padding (`k / 2` per side, also for 1x5 / 5x1 kernels) and
/// `stride`: the one convolution of the reference and of
/// [`crate::raft`].
pub fn conv_same(x: &Tensor, k: &Tensor, b: &Tensor, stride: usize) -> Result<Tensor> {
    let (_, _, kh, kw) = k.dims4()?;
    let y = if kh == kw {
        x.conv2d(k, kh / 2, stride, 1, 1)?
    } else {
        x.pad_with_zeros(2, kh / 2, kh / 2)?
            .pad_with_zeros(3, kw / 2, kw / 2)?
            .conv2d(k, 0, stride, 1, 1)?
    };
    Ok(y.broadcast_add(&b.reshape((1, (), 1, 1))?)?)
}

/// Per-channel normalisation over each image's pixels (biased variance, epsilon
/// 1e-5, no affine): PyTorch's `InstanceNorm2d` default, as RAFT's `fnet` uses it.
pub fn instance_norm(x: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    let flat = x.reshape((b, c, h * w))?;
    let mean = flat.mean_keepdim(D::Minus1)?;
    let centred = flat.broadcast_sub(&mean)?;
    let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
    Ok(centred
        .broadcast_div(&(var + NORM_EPS)?.sqrt()?)?
        .reshape((b, c, h, w))?)
}
