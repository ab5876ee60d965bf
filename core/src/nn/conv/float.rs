//! The float convolution: f32 or f16 storage, f32 arithmetic. [`Kernel::Scalar`]
//! is the nested-loop reference; [`Kernel::Simd`] gathers each output pixel's
//! column once and runs `wide::f32x8` FMAs over four output channels at a time.

use super::scratch::{conv_scratch_len, PIXELS};
use super::shape::{padded, ConvShape, Part};
use crate::error::{check_len, Error};
use crate::kernel::Kernel;
use half::f16;
use wide::f32x8;

/// Float storage: f32 or IEEE half (arithmetic is always f32).
pub trait FloatElem: crate::arena::Element {
    /// Widens to f32 (exact).
    fn to_f32(self) -> f32;
    /// Narrows from f32 (round to nearest even for f16).
    fn from_f32(v: f32) -> Self;
    /// Widens a slice into `dst` (same length).
    fn widen(src: &[Self], dst: &mut [f32]);
}

impl FloatElem for f32 {
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self
    }
    #[inline(always)]
    fn from_f32(v: f32) -> f32 {
        v
    }
    #[inline]
    fn widen(src: &[f32], dst: &mut [f32]) {
        dst.copy_from_slice(src);
    }
}

impl FloatElem for f16 {
    #[inline(always)]
    fn to_f32(self) -> f32 {
        f16::to_f32(self)
    }
    #[inline(always)]
    fn from_f32(v: f32) -> f16 {
        f16::from_f32(v)
    }
    #[inline]
    fn widen(src: &[f16], dst: &mut [f32]) {
        use half::slice::HalfFloatSliceExt;
        src.convert_to_f32_slice(dst);
    }
}

/// Float convolution: `out = act(bias + sum w * x)` with `act` = ReLU when `relu`.
///
/// `scratch` (f32, at least [`conv_scratch_len`]) is used by the SIMD kernel.
#[allow(clippy::too_many_arguments)]
pub fn conv_float<T: FloatElem, W: FloatElem>(
    kernel: Kernel,
    s: &ConvShape,
    parts: &[Part<'_, T>],
    weights: &[W],
    bias: &[W],
    relu: bool,
    out: &mut [T],
    scratch: &mut [f32],
) -> Result<(), Error> {
    s.check(parts, weights.len(), out.len())?;
    conv_float_impl(kernel, s, parts, weights, bias, scratch, |i, v| {
        out[i] = T::from_f32(if relu { v.max(0.0) } else { v })
    })
}

/// Float convolution added into an f32 map: `out += bias + sum w * x` (the
/// residual heads).
#[allow(clippy::too_many_arguments)]
pub fn conv_float_add<T: FloatElem, W: FloatElem>(
    kernel: Kernel,
    s: &ConvShape,
    parts: &[Part<'_, T>],
    weights: &[W],
    bias: &[W],
    out: &mut [f32],
    scratch: &mut [f32],
) -> Result<(), Error> {
    s.check(parts, weights.len(), out.len())?;
    conv_float_impl(kernel, s, parts, weights, bias, scratch, |i, v| out[i] += v)
}

fn conv_float_impl<T: FloatElem, W: FloatElem>(
    kernel: Kernel,
    s: &ConvShape,
    parts: &[Part<'_, T>],
    weights: &[W],
    bias: &[W],
    scratch: &mut [f32],
    mut store: impl FnMut(usize, f32),
) -> Result<(), Error> {
    check_len("conv bias", bias, s.cout)?;
    let (oh, ow, rl) = (s.out_h(), s.out_w(), s.row_len());
    match kernel {
        Kernel::Scalar => {
            for oy in 0..oh {
                for ox in 0..ow {
                    for co in 0..s.cout {
                        let mut acc = bias[co].to_f32();
                        s.each_input(parts, oy, ox, co, |x, wi| {
                            acc += x.to_f32() * weights[wi].to_f32();
                        });
                        store((oy * ow + ox) * s.cout + co, acc);
                    }
                }
            }
        }
        Kernel::Simd | Kernel::SimdDot(_) => {
            if scratch.len() < conv_scratch_len(s) {
                return Err(Error::BufferSize {
                    buffer: "conv scratch",
                    expected: conv_scratch_len(s),
                    got: scratch.len(),
                });
            }
            let rp = padded(rl);
            let (cols, wbuf) = scratch.split_at_mut(PIXELS * rp);
            let wbuf = &mut wbuf[..4 * rp];
            // Zero tails: products past `rl` are 0 whatever the weights there.
            cols.fill(0.0);
            wbuf.fill(0.0);
            for oy in 0..oh {
                let mut ox = 0;
                while ox < ow {
                    let np = (ow - ox).min(PIXELS);
                    for j in 0..np {
                        s.gather(
                            parts,
                            oy,
                            ox + j,
                            &mut cols[j * rp..j * rp + rl],
                            0.0,
                            |d: &mut [f32], s: &[T]| {
                                for (d, s) in d.iter_mut().zip(s) {
                                    *d = s.to_f32();
                                }
                            },
                        );
                    }
                    let mut co = 0;
                    while co < s.cout {
                        let nb = (s.cout - co).min(4);
                        let sums = if let Some(wf) = as_f32(weights) {
                            dot_block(cols, rp, np, wf, co * rl, rl, nb)
                        } else {
                            for j in 0..nb {
                                W::widen(
                                    &weights[(co + j) * rl..(co + j + 1) * rl],
                                    &mut wbuf[j * rp..j * rp + rl],
                                );
                            }
                            dot_block(cols, rp, np, wbuf, 0, rp, nb)
                        };
                        for (px, row) in sums.iter().enumerate().take(np) {
                            let base = (oy * ow + ox + px) * s.cout;
                            for j in 0..nb {
                                store(base + co + j, row[j] + bias[co + j].to_f32());
                            }
                        }
                        co += nb;
                    }
                    ox += np;
                }
            }
        }
    }
    Ok(())
}

/// 8 f32 from `w[off..]`, zero padded past the end of `w`.
#[inline(always)]
fn ld_f32(w: &[f32], off: usize) -> f32x8 {
    if off + 8 <= w.len() {
        let a: [f32; 8] = w[off..off + 8].try_into().unwrap_or([0.0; 8]);
        f32x8::new(a)
    } else {
        let mut a = [0.0f32; 8];
        if off < w.len() {
            let n = (w.len() - off).min(8);
            a[..n].copy_from_slice(&w[off..off + n]);
        }
        f32x8::new(a)
    }
}

/// Dot products of `np <= PIXELS` zero-padded columns (`cols[p * rp..]`, `rp`
/// a multiple of 16) with `nb <= 4` weight rows starting at `w[w0 + j * ws]`.
/// Weights past a row's end are read (they meet zero columns) but never past
/// the end of `w`.
#[inline(always)]
fn dot_block(
    cols: &[f32],
    rp: usize,
    np: usize,
    w: &[f32],
    w0: usize,
    ws: usize,
    nb: usize,
) -> [[f32; 4]; PIXELS] {
    let row = |j: usize| w0 + j.min(nb - 1) * ws;
    let (r0, r1, r2, r3) = (row(0), row(1), row(2), row(3));
    let c1 = if np > 1 { rp } else { 0 };
    let z = f32x8::ZERO;
    let (mut a0, mut a1, mut a2, mut a3) = (z, z, z, z);
    let (mut b0, mut b1, mut b2, mut b3) = (z, z, z, z);
    let slow = r3 + rp > w.len() || c1 + rp > cols.len();
    let ld = |s: &[f32], i: usize| -> f32x8 {
        if slow {
            ld_f32(s, i)
        } else {
            let a: [f32; 8] = s[i..i + 8].try_into().unwrap_or([0.0; 8]);
            f32x8::new(a)
        }
    };
    let mut i = 0;
    while i < rp {
        let x0 = ld(cols, i);
        let x1 = ld(cols, c1 + i);
        let w_0 = ld(w, r0 + i);
        a0 = x0.mul_add(w_0, a0);
        b0 = x1.mul_add(w_0, b0);
        let w_1 = ld(w, r1 + i);
        a1 = x0.mul_add(w_1, a1);
        b1 = x1.mul_add(w_1, b1);
        let w_2 = ld(w, r2 + i);
        a2 = x0.mul_add(w_2, a2);
        b2 = x1.mul_add(w_2, b2);
        let w_3 = ld(w, r3 + i);
        a3 = x0.mul_add(w_3, a3);
        b3 = x1.mul_add(w_3, b3);
        i += 8;
    }
    [
        [
            a0.reduce_add(),
            a1.reduce_add(),
            a2.reduce_add(),
            a3.reduce_add(),
        ],
        [
            b0.reduce_add(),
            b1.reduce_add(),
            b2.reduce_add(),
            b3.reduce_add(),
        ],
    ]
}

/// The slice as f32 when `W` is f32 (no copy), else `None`.
#[inline(always)]
pub(crate) fn as_f32<W: FloatElem>(w: &[W]) -> Option<&[f32]> {
    if core::mem::size_of::<W>() == 4 {
        let p = w.as_ptr().cast::<f32>();
        // SAFETY: f32 is the only 4-byte FloatElem, so W is f32 and the cast is the
        // identity.
        Some(unsafe { core::slice::from_raw_parts(p, w.len()) })
    } else {
        None
    }
}
