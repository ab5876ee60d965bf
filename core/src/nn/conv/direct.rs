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

#[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
use super::q8::dot_i8_scalar;
use super::q8::QOut;
use super::{ConvShape, Part};
use crate::nn::quant::Requant;

/// The most output channels the direct kernel takes.
pub(super) const MAX_OUTPUTS: usize = 2;

/// True when [`conv_q8_direct`] runs this convolution.
pub(super) fn applies(s: &ConvShape, parts: &[Part<'_, i8>]) -> bool {
    s.cout <= MAX_OUTPUTS && parts.len() == 1
}

/// The convolution of `part` (arguments checked by [`super::conv_q8`]). On 32-bit
/// Arm, when the kernel rows are whole quads and `scratch` has room, the weights
/// are widened once ([`super::cortex_m::WideRows`]) and the pixels whose field
/// lies inside the input take [`inside_wide`].
pub(super) fn conv_q8_direct(
    s: &ConvShape,
    part: &Part<'_, i8>,
    weights: &[i8],
    bias: &[i32],
    requant: &[Requant],
    out: &mut QOut<'_>,
    _scratch: &mut [i16],
) {
    let (oh, ow) = (s.out_h(), s.out_w());
    let (ph, pw) = (s.kh / 2, s.kw / 2);
    let row_len = s.kw * s.cin;
    #[cfg(target_arch = "arm")]
    let wide = match row_len.is_multiple_of(4) {
        true => {
            super::cortex_m::WideRows::new(weights, (s.kh * row_len, s.cout), oh * ow, _scratch)
        }
        false => None,
    };
    for oy in 0..oh {
        let top = (oy * s.stride).checked_sub(ph).filter(|&t| t + s.kh <= s.h);
        for ox in 0..ow {
            let x0 = (ox * s.stride) as isize - pw as isize;
            let inside = x0 >= 0 && x0 as usize + s.kw <= s.w;
            #[cfg(target_arch = "arm")]
            if let (Some(wide), Some(top), true) = (&wide, top, inside) {
                let field = (top * s.w + x0 as usize) * s.cin;
                inside_wide(s, part, field, wide, bias, requant, out, oy * ow + ox);
                continue;
            }
            let _ = top;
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
                            acc = acc.wrapping_add(dot(x, w));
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
                            acc = acc.wrapping_add(dot(x, wk));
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
/// [`dot_quads_wide`](super::cortex_m::dot_quads_wide).
#[cfg(target_arch = "arm")]
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn inside_wide(
    s: &ConvShape,
    part: &Part<'_, i8>,
    field: usize,
    wide: &super::cortex_m::WideRows<'_>,
    bias: &[i32],
    requant: &[Requant],
    out: &mut QOut<'_>,
    i: usize,
) {
    let row_len = s.kw * s.cin;
    for co in 0..s.cout {
        let mut acc = bias.get(co).copied().unwrap_or(0);
        for ky in 0..s.kh {
            let start = field + ky * s.w * s.cin;
            let w = wide.row_part(co, ky * row_len / 2, row_len / 2);
            if let (Some(x), Some(w)) = (part.data.get(start..start + row_len), w) {
                acc = acc.wrapping_add(super::cortex_m::dot_quads_wide(x, w));
            }
        }
        out.store(i * s.cout + co, co, acc, requant);
    }
}

/// `sum a[i] b[i]` over int8: on Cortex-M with the DSP extension four values per
/// step (one word of each, two `SXTB16` each, two `SMLAD`), the rest one by one.
#[cfg(corrdepth_dsp)]
#[inline(always)]
fn dot(a: &[i8], b: &[i8]) -> i32 {
    use super::cortex_m::load_u32 as word;
    use crate::nn::dsp::{smlad, sxtb16, sxtb16_ror8};
    let mut acc = 0i32;
    let (qa, qb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (qa.remainder(), qb.remainder());
    for (x, y) in qa.zip(qb) {
        let (x, y) = (word(x), word(y));
        acc = smlad(
            sxtb16_ror8(x),
            sxtb16_ror8(y),
            smlad(sxtb16(x), sxtb16(y), acc),
        );
    }
    acc.wrapping_add(dot_i8_scalar(ra, rb))
}

/// `sum a[i] b[i]` over int8: 16 values per step with a masked last chunk
/// (x86-64 AVX2).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
fn dot(a: &[i8], b: &[i8]) -> i32 {
    super::x86::dot_i8(a, b)
}

/// `sum a[i] b[i]` over int8 (the compiler vectorises it where it can).
#[cfg(not(any(corrdepth_dsp, all(target_arch = "x86_64", target_feature = "avx2"))))]
#[inline(always)]
fn dot(a: &[i8], b: &[i8]) -> i32 {
    dot_i8_scalar(a, b)
}
