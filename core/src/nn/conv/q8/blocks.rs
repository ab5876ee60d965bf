//! The q8 block driver: blocks of `B::PIXELS` output pixels by four output
//! channels, on any instruction set's [`Block`], and the stores of a block's
//! sums. An input of several parts with
//! a row band (`band`: stride 1, few channels) goes through it tile by tile, so
//! that every gather reads one part.

use super::super::band;
use super::super::band::{Band, TILE};
use super::super::isa::Block;
use super::super::rescale::HighBlock;
use super::super::shape::{padded, ConvShape, Part};
use super::super::store::{as_i8, QOut};
use crate::error::Error;
use crate::kernel::DotProduct;
use crate::nn::quant::Requant;

/// The block driver of [`conv_q8`](super::conv_q8) (arguments checked there)
/// on block `B`, with a row band for inputs of up to `band_channels` channels.
/// `scratch`: the columns (`B::PIXELS * padded(row_len)` int16), the band if
/// any, then what is left, for `B`'s widened weights.
///
/// Never inlined into its caller: as a function of its own the block loops
/// compile tighter on Cortex-M4.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
pub(crate) fn conv_blocks<B: Block>(
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    weights: &[i8],
    (bias, requant): (&[i32], &[Requant]),
    out: &mut QOut<'_>,
    scratch: &mut [i16],
    band_channels: usize,
    dot: Option<DotProduct>,
) -> Result<(), Error> {
    let band_len = band::len(s, band_channels).div_ceil(2);
    let banded = parts.len() > 1 && band_len > 0;
    let rp = padded(s.row_len());
    let need = B::PIXELS * rp + if banded { band_len } else { 0 };
    if scratch.len() < need {
        return Err(Error::BufferSize {
            buffer: "conv scratch",
            expected: need,
            got: scratch.len(),
        });
    }
    B::check_columns(scratch)?;
    let (oh, ow) = (s.out_h(), s.out_w());
    let (cols, rest) = scratch.split_at_mut(B::PIXELS * rp);
    cols.fill(0);
    // The band (if any), then what is left: room for the widened weights.
    let band_len = if banded { band_len } else { 0 };
    let (band, spare) = rest.split_at_mut(band_len.next_multiple_of(2).min(rest.len()));
    let mut blocks = Blocks::<B> {
        s,
        bias,
        requant,
        out,
        cols,
        weights: B::weights(weights, s, oh * ow, spare, dot),
    };
    match Band::new(s, band_channels, as_i8(band)).filter(|_| banded) {
        Some(mut band) => {
            let mut x0 = 0;
            while x0 < ow {
                let x1 = (x0 + TILE).min(ow);
                band.start_tile(x0);
                for oy in 0..oh {
                    band.pack(s, parts, oy);
                    let (row, bx) = band.pixel(x0);
                    blocks.row(&band.shape, &[band.part()], (row, bx), oy, x0, x1);
                }
                x0 = x1;
            }
        }
        None => {
            for oy in 0..oh {
                blocks.row(s, parts, (oy, 0), oy, 0, ow);
            }
        }
    }
    Ok(())
}

/// One q8 block convolution's fixed arguments and column scratch.
struct Blocks<'a, 'o, B: Block> {
    s: &'a ConvShape,
    bias: &'a [i32],
    requant: &'a [Requant],
    out: &'a mut QOut<'o>,
    cols: &'a mut [i16],
    weights: B::Weights<'a>,
}

impl<B: Block> Blocks<'_, '_, B> {
    /// Output pixels `(oy, x0 .. x1)`, gathered from `inputs` of `shape` (the
    /// convolution's, or the band's) at its output pixel `at` for `(oy, x0)` and
    /// the next columns for the next pixels.
    #[inline(always)]
    fn row(
        &mut self,
        shape: &ConvShape,
        inputs: &[Part<'_, i8>],
        at: (usize, usize),
        oy: usize,
        x0: usize,
        x1: usize,
    ) {
        let s = self.s;
        // One block of sums for the whole row (not zeroed for every block).
        let mut sums = B::zero_sums();
        let mut state = B::new_row();
        let mut ox = x0;
        while ox < x1 {
            let np = (x1 - ox).min(B::PIXELS);
            let gx = at.1 + ox - x0;
            B::gather(shape, inputs, (at.0, gx), np, self.cols, &mut state);
            let mut co = 0;
            while co < s.cout {
                let nb = (s.cout - co).min(4);
                B::dot(&self.weights, self.cols, np, (co, nb), &mut sums);
                let base = (oy * s.out_w() + ox) * s.cout + co;
                let sums = &sums.as_ref()[..np];
                let rescale = (self.bias, self.requant);
                store_block::<B>(self.out, (base, s.cout), co, sums, nb, rescale);
                co += nb;
            }
            ox += np;
        }
    }
}

/// Stores a block of sums: `sums[px][j]` (plus `bias[co + j]`) goes to
/// `base + px * stride + j`, for `j < nb`. The variant is matched once per
/// block, not per value.
#[inline(always)]
fn store_block<B: Block>(
    out: &mut QOut<'_>,
    (base, stride): (usize, usize),
    co: usize,
    sums: &[[i32; 4]],
    nb: usize,
    (bias, rq): (&[i32], &[Requant]),
) {
    let (Some(b), nb) = (bias.get(co..co + nb), nb.min(4)) else {
        return;
    };
    let rq = rq.get(co..co + nb).unwrap_or(&[]);
    match out {
        QOut::I8 { out, relu } => {
            let lo = if *relu { 0 } else { -127 };
            if let Some(block) = HighBlock::new(b, rq) {
                if let (Some([p0, p1]), Some(o)) = (
                    B::pair_i8(&block, sums, lo),
                    out.get_mut(base..base + stride + 4),
                ) {
                    o[..4].copy_from_slice(&p0);
                    o[stride..stride + 4].copy_from_slice(&p1);
                    return;
                }
                // One loop per saturation range, with constant bounds (`USAT`
                // for ReLU on Arm).
                for (px, row) in sums.iter().enumerate() {
                    if let Some(o) = out.get_mut(base + px * stride..base + px * stride + 4) {
                        match relu {
                            true => block.store_i8(row, o, 0),
                            false => block.store_i8(row, o, -127),
                        }
                    }
                }
                return;
            }
            for (px, row) in sums.iter().enumerate() {
                let o = &mut out[base + px * stride..base + px * stride + nb];
                for (((d, &a), &bb), r) in o.iter_mut().zip(row).zip(b).zip(rq) {
                    *d = r.to_i8(a.wrapping_add(bb), lo);
                }
            }
        }
        QOut::I16 { out } => {
            if let Some(block) = HighBlock::new(b, rq) {
                if let (Some([p0, p1]), Some(o)) = (
                    B::pair_i16(&block, sums),
                    out.get_mut(base..base + stride + 4),
                ) {
                    o[..4].copy_from_slice(&p0);
                    o[stride..stride + 4].copy_from_slice(&p1);
                    return;
                }
                for (px, row) in sums.iter().enumerate() {
                    if let Some(o) = out.get_mut(base + px * stride..base + px * stride + 4) {
                        block.store_i16(row, o);
                    }
                }
                return;
            }
            for (px, row) in sums.iter().enumerate() {
                let o = &mut out[base + px * stride..base + px * stride + nb];
                for (((d, &a), &bb), r) in o.iter_mut().zip(row).zip(b).zip(rq) {
                    *d = r.to_i16(a.wrapping_add(bb));
                }
            }
        }
        QOut::F32 { out, scale, add } => {
            let sc = &scale[co..co + nb];
            for (px, row) in sums.iter().enumerate() {
                let o = &mut out[base + px * stride..base + px * stride + nb];
                for (((d, &a), &bb), &k) in o.iter_mut().zip(row).zip(b).zip(sc) {
                    let v = a.wrapping_add(bb) as f32 * k;
                    *d = if *add { *d + v } else { v };
                }
            }
        }
    }
}
