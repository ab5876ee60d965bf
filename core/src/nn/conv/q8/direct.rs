//! The q8 SIMD kernel for convolutions with at most [`MAX_OUTPUTS`] output
//! channels and a one-part input (the heads' last layers: log-depth and flow):
//! each output is dotted straight from the input rows, without the gather into
//! columns, which costs more than the MACs when one or two channels share it.
//!
//! With OHWI weights and an HWC input, a kernel row of output channel `co` inside
//! the input is one contiguous run of `kw * cin` input values against one
//! contiguous run of weights, so each row is one dot product ([`dot`]); rows at
//! the left or right border go tap by tap. Integer sums are exact, so the results
//! equal the scalar kernel's bit for bit.

use super::super::isa::Isa;
use super::super::shape::{ConvShape, Part};
use super::super::store::QOut;
use crate::nn::quant::Requant;

/// The most output channels the direct kernel takes.
pub(super) const MAX_OUTPUTS: usize = 2;

/// True when [`conv_q8_direct`] runs this convolution.
pub(super) fn applies(s: &ConvShape, parts: &[Part<'_, i8>]) -> bool {
    s.cout <= MAX_OUTPUTS && parts.len() == 1
}

/// The convolution of `part` (arguments checked by [`super::conv_q8`]) on
/// instruction set `I`: its dot product ([`Isa::dot_i8`]), and where it widens
/// the weights once into `scratch` ([`Isa::direct_weights`], 32-bit Arm), the
/// pixels whose field lies inside the input take [`inside_wide`].
pub(super) fn conv_q8_direct<I: Isa>(
    s: &ConvShape,
    part: &Part<'_, i8>,
    weights: &[i8],
    bias: &[i32],
    requant: &[Requant],
    out: &mut QOut<'_>,
    scratch: &mut [i16],
) {
    let (oh, ow) = (s.out_h(), s.out_w());
    let (ph, pw) = (s.kh / 2, s.kw / 2);
    let row_len = s.kw * s.cin;
    let wide = I::direct_weights(weights, s, oh * ow, scratch);
    for oy in 0..oh {
        let top = (oy * s.stride).checked_sub(ph).filter(|&t| t + s.kh <= s.h);
        for ox in 0..ow {
            let x0 = (ox * s.stride) as isize - pw as isize;
            let inside = x0 >= 0 && x0 as usize + s.kw <= s.w;
            if let (Some(wide), Some(top), true) = (&wide, top, inside) {
                let field = (top * s.w + x0 as usize) * s.cin;
                inside_wide::<I>(s, part, field, wide, (bias, requant), out, oy * ow + ox);
                continue;
            }
            for co in 0..s.cout {
                let mut acc = bias.get(co).copied().unwrap_or(0);
                for ky in 0..s.kh {
                    let iy = (oy * s.stride + ky) as isize - ph as isize;
                    if iy < 0 || iy as usize >= s.h {
                        continue;
                    }
                    let w0 = (co * s.kh + ky) * row_len;
                    let Some(w) = weights.get(w0..w0 + row_len) else {
                        continue;
                    };
                    let row = iy as usize * s.w;
                    if inside {
                        let start = (row + x0 as usize) * s.cin;
                        if let Some(x) = part.data.get(start..start + row_len) {
                            acc = acc.wrapping_add(I::dot_i8(x, w));
                        }
                        continue;
                    }
                    for (kx, wk) in w.chunks_exact(s.cin).enumerate() {
                        let ix = x0 + kx as isize;
                        if ix < 0 || ix as usize >= s.w {
                            continue;
                        }
                        let start = (row + ix as usize) * s.cin;
                        if let Some(x) = part.data.get(start..start + s.cin) {
                            acc = acc.wrapping_add(I::dot_i8(x, wk));
                        }
                    }
                }
                out.store((oy * ow + ox) * s.cout + co, co, acc, requant);
            }
        }
    }
}

/// Output pixel `i` (every channel) whose receptive field lies inside the input,
/// its first value at `field`, against the widened weights: each kernel row one
/// [`Isa::direct_row`].
#[inline(always)]
fn inside_wide<I: Isa>(
    s: &ConvShape,
    part: &Part<'_, i8>,
    field: usize,
    wide: &I::DirectWeights<'_>,
    (bias, requant): (&[i32], &[Requant]),
    out: &mut QOut<'_>,
    i: usize,
) {
    let row_len = s.kw * s.cin;
    for co in 0..s.cout {
        let mut acc = bias.get(co).copied().unwrap_or(0);
        for ky in 0..s.kh {
            let start = field + ky * s.w * s.cin;
            let x = part.data.get(start..start + row_len);
            if let Some(sum) = x.and_then(|x| I::direct_row(wide, co, ky, x)) {
                acc = acc.wrapping_add(sum);
            }
        }
        out.store(i * s.cout + co, co, acc, requant);
    }
}
