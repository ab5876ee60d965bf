//! The q8 convolution (int8 x int8 -> int32, exact): the entry point
//! [`conv_q8`], which checks the arguments and picks a route, the routes by
//! name ([`conv_q8_route`]), the scalar reference, and the block kernel's use
//! for the correlation's level 0 ([`dot_rows_i8`]). The drivers run on the
//! build's instruction set (`native`) through the traits of `isa`, and name
//! no target; integer sums are exact, so every route gives the scalar
//! reference's bits.

mod blocks;
mod direct;

use super::isa::{Block, Isa, Q8Route};
use super::native::Native;
use super::portable::PortableBlock;
use super::shape::{padded, ConvShape, Part};
use super::store::{Conv, QOut};
use crate::error::{check_len, Error};
use crate::kernel::{DotProduct, Kernel};
use crate::nn::quant::Requant;

/// q8 convolution: `acc = bias[co] + sum w * x` (int32, exact), then stored by
/// `out` with `requant[co]` ([`QOut`]). `requant` may be empty for [`QOut::F32`].
///
/// `scratch` (at least [`conv_q8_scratch_len`](super::conv_q8_scratch_len)
/// int16, plus [`conv_q8_band_len`](super::conv_q8_band_len) for an input of
/// several parts) holds the gathered columns and the row band of the SIMD
/// kernel. On 32-bit Arm, [`conv_q8_wide_len`](super::conv_q8_wide_len) more
/// int16 after those let the kernel widen the weights once instead of once per
/// block of pixels (the same sums, fewer instructions); with less, it widens
/// them as it loads them. On x86-64,
/// [`conv_q8_strip_len`](super::conv_q8_strip_len) lets it take the strip.
///
/// [`Kernel::Simd`] takes, in this order, the instruction set's own route if
/// one takes the convolution, the direct kernel (one or two output channels,
/// one input part), the unsigned block (inputs all `>= 0`, where the
/// instruction set has one), else the block driver on its block.
#[allow(clippy::too_many_arguments)]
pub fn conv_q8(
    kernel: Kernel,
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    weights: &[i8],
    bias: &[i32],
    requant: &[Requant],
    mut out: QOut<'_>,
    scratch: &mut [i16],
) -> Result<(), Error> {
    check(s, parts, weights, (bias, requant), &out)?;
    let route = match kernel {
        Kernel::Scalar => Q8Route::Scalar,
        Kernel::Simd | Kernel::SimdDot(_) => {
            choose::<Native>(s, parts, requant, &out, scratch.len())
        }
    };
    let c = Conv::new(s, parts, weights, (bias, requant), &mut out, scratch);
    match run::<Native>(route, kernel.dot_product(), c)? {
        true => Ok(()),
        // `choose` names only routes that take the convolution.
        false => Err(Error::BadParameter {
            what: "q8 convolution route declined the convolution chosen for it",
        }),
    }
}

/// [`conv_q8`] by the named route: `Ok(true)` when it ran, `Ok(false)`
/// (nothing written) when this build has no such route or the route does not
/// take this convolution (see [`Q8Route`]). `dot`: aarch64's `SDOT` for
/// [`Q8Route::Blocks`]. For tests and benchmarks that must reach each route.
#[doc(hidden)]
#[allow(clippy::too_many_arguments)]
pub fn conv_q8_route(
    route: Q8Route,
    dot: Option<DotProduct>,
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    weights: &[i8],
    bias: &[i32],
    requant: &[Requant],
    mut out: QOut<'_>,
    scratch: &mut [i16],
) -> Result<bool, Error> {
    check(s, parts, weights, (bias, requant), &out)?;
    if route == Q8Route::PortableBlocks {
        let (band, rescale) = (<Native as Isa>::BAND_CHANNELS, (bias, requant));
        let out = &mut out;
        blocks::conv_blocks::<PortableBlock>(s, parts, weights, rescale, out, scratch, band, dot)?;
        return Ok(true);
    }
    let c = Conv::new(s, parts, weights, (bias, requant), &mut out, scratch);
    run::<Native>(route, dot, c)
}

/// The arguments of a q8 convolution, each a typed error when wrong.
fn check(
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    weights: &[i8],
    (bias, requant): (&[i32], &[Requant]),
    out: &QOut<'_>,
) -> Result<(), Error> {
    s.check(parts, weights.len(), out.len())?;
    check_len("conv bias", bias, s.cout)?;
    match out {
        QOut::F32 { scale, .. } => check_len("conv output scales", scale, s.cout),
        _ => {
            check_len("conv requant", requant, s.cout)?;
            match requant.iter().all(|r| r.is_valid()) {
                true => Ok(()),
                false => Err(Error::BadParameter {
                    what: "requantization multiplier or shift out of range",
                }),
            }
        }
    }
}

/// The route [`Kernel::Simd`] takes on instruction set `I` (see [`conv_q8`]).
#[inline(always)]
fn choose<I: Isa>(
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    requant: &[Requant],
    out: &QOut<'_>,
    scratch: usize,
) -> Q8Route {
    let float = matches!(out, QOut::F32 { .. });
    if let Some(route) = I::own_route(s, parts, requant, float, scratch) {
        return route;
    }
    if direct::applies(s, parts) {
        return Q8Route::Direct;
    }
    match I::takes_unsigned(parts) {
        true => Q8Route::UnsignedBlocks,
        false => Q8Route::Blocks,
    }
}

/// Runs `route` on instruction set `I` (arguments checked); `Ok(false)` when
/// it does not take the convolution. [`Q8Route::PortableBlocks`] is
/// [`conv_q8_route`]'s alone: on targets with a block of their own nothing
/// else runs it, and a firmware image need not hold it.
fn run<I: Isa>(route: Q8Route, dot: Option<DotProduct>, c: Conv<'_, '_>) -> Result<bool, Error> {
    let (s, parts, w) = (c.s, c.parts, c.weights);
    let rescale = (c.bias, c.requant);
    let band = I::BAND_CHANNELS;
    match route {
        Q8Route::Scalar => scalar(c),
        Q8Route::Direct if direct::applies(s, parts) => {
            let part = &parts[0];
            direct::conv_q8_direct::<I>(s, part, w, c.bias, c.requant, c.out, c.scratch);
        }
        Q8Route::Direct => return Ok(false),
        // Only by name (`conv_q8_route`), so that `conv_q8` does not carry it.
        Q8Route::PortableBlocks => return Ok(false),
        Q8Route::Blocks => {
            blocks::conv_blocks::<I::Block>(s, parts, w, rescale, c.out, c.scratch, band, dot)?
        }
        Q8Route::UnsignedBlocks if I::takes_unsigned(parts) => {
            blocks::conv_blocks::<I::Unsigned>(s, parts, w, rescale, c.out, c.scratch, band, dot)?
        }
        Q8Route::UnsignedBlocks => return Ok(false),
        Q8Route::Lanes | Q8Route::Strip => return I::run_own(route, c),
    }
    Ok(true)
}

/// The scalar reference: the obvious nested loops.
fn scalar(c: Conv<'_, '_>) {
    let (s, weights, bias) = (c.s, c.weights, c.bias);
    let (oh, ow) = (s.out_h(), s.out_w());
    for oy in 0..oh {
        for ox in 0..ow {
            for co in 0..s.cout {
                let mut acc = bias[co];
                s.each_input(c.parts, oy, ox, co, |x, wi| {
                    acc = acc.wrapping_add(x as i32 * weights[wi] as i32);
                });
                c.out
                    .store((oy * ow + ox) * s.cout + co, co, acc, c.requant);
            }
        }
    }
}

/// Exact int8 dot products of the `np <= Q8_PIXELS` consecutive rows
/// `a[p0 .. p0 + np]` (`d` values each, row-major) with every row of `b`: calls
/// `f(i, q, sum_c a[p0 + i][c] * b[q][c])` for `i < np` and every row `q` of `b`.
///
/// This is the q8 convolution's SIMD block kernel on a 1x1 convolution whose input
/// pixels are the rows of `a` and whose output channels' weights are the rows of
/// `b` (the q8 correlation's level 0): on Cortex-M4/M7 four rows' interleaved
/// columns feed eight `SMLAD` per word of `b`. `cols` needs
/// `Q8_PIXELS * padded(d)` values, 4-byte aligned on 32-bit Arm; without
/// them, or with `np` out of range or lengths not whole rows, nothing is called.
/// `dot`: the dot products on aarch64's `SDOT` ([`crate::kernel::Kernel::SimdDot`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn dot_rows_i8(
    a: &[i8],
    p0: usize,
    np: usize,
    b: &[i8],
    d: usize,
    cols: &mut [i16],
    dot: Option<DotProduct>,
    f: impl FnMut(usize, usize, i32),
) {
    dot_rows::<<Native as Isa>::Block>(a, (p0, np), b, d, cols, dot, f);
}

/// [`dot_rows_i8`] on block `B`.
#[inline(always)]
fn dot_rows<B: Block>(
    a: &[i8],
    (p0, np): (usize, usize),
    b: &[i8],
    d: usize,
    cols: &mut [i16],
    dot: Option<DotProduct>,
    mut f: impl FnMut(usize, usize, i32),
) {
    let rp = padded(d);
    let whole = d > 0 && a.len().is_multiple_of(d) && b.len().is_multiple_of(d);
    if !whole || np == 0 || np > B::PIXELS || p0 + np > a.len() / d || cols.len() < B::PIXELS * rp {
        return;
    }
    if B::check_columns(cols).is_err() {
        return;
    }
    let s = ConvShape {
        h: 1,
        w: a.len() / d,
        cin: d,
        cout: b.len() / d,
        kh: 1,
        kw: 1,
        stride: 1,
    };
    let parts = [Part { data: a, c: d }];
    let cols = &mut cols[..B::PIXELS * rp];
    // The gather writes every slot's `d` values; only a padding past them (`d`
    // not a multiple of 16) must be zero.
    if rp != d {
        cols.fill(0);
    }
    let mut row = B::new_row();
    B::gather(&s, &parts, (0, p0), np, cols, &mut row);
    let weights = B::weights(b, &s, 0, &mut [], dot);
    let mut q = 0;
    let mut sums = B::zero_sums();
    while q < s.cout {
        let nb = (s.cout - q).min(4);
        B::dot(&weights, cols, np, (q, nb), &mut sums);
        for (i, row) in sums.as_ref().iter().enumerate().take(np) {
            for (k, v) in row.iter().enumerate().take(nb) {
                f(i, q + k, *v);
            }
        }
        q += nb;
    }
}
