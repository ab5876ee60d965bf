//! 2-D convolution over HWC maps, in float (f32 or f16 storage, f32 arithmetic) and
//! in q8 (int8 x int8 -> int32).
//!
//! # Layouts
//! - Maps are **HWC**: `data[(y * w + x) * c + ch]`.
//! - The input is the channel concatenation of one or more [`Part`]s ("concat by
//!   layout": nothing is copied; part `i` supplies channels
//!   `c_0 + .. + c_{i-1} ..` of the convolution's input).
//! - Weights are **OHWI**: `w[((co * kh + ky) * kw + kx) * cin + ci]`, `ci` over the
//!   concatenated input.
//! - Zero padding `kh / 2`, `kw / 2`; output `((h + 2 (kh/2) - kh) / stride + 1)`
//!   rows (the same for columns).
//!
//! # Kernels
//! - [`Kernel::Scalar`]: the obvious nested loops, the reference.
//! - [`Kernel::Simd`]: per output pixel, the receptive field is gathered once into
//!   a zero-padded column (`kh * kw * cin` values, im2col of one pixel) and dotted
//!   with four output channels' contiguous weight rows at a time: `wide::f32x8`
//!   FMAs for float (equal to the scalar kernel up to summation order), and for q8
//!   `i16x16` multiply-add pairs (`pmaddwd` / NEON) on x86-64 and aarch64, and the
//!   DSP instructions `SXTB16` + `SMLAD` on Cortex-M (`target_arch = "arm"` with the
//!   `dsp` target feature). Integer sums are exact, so q8 is bit-identical to the
//!   scalar kernel on every target.

use super::quant::Requant;
use crate::error::{check_len, Error};
use crate::Kernel;
use half::f16;
use wide::f32x8;

/// One input part: a `h x w x c` HWC map (the spatial size is the convolution's).
#[derive(Clone, Copy)]
pub struct Part<'a, T> {
    /// The map.
    pub data: &'a [T],
    /// Its channels.
    pub c: usize,
}

/// Geometry of one convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvShape {
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Input channels (sum over the parts).
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel height.
    pub kh: usize,
    /// Kernel width.
    pub kw: usize,
    /// Stride (both axes).
    pub stride: usize,
}

impl ConvShape {
    /// Output height.
    pub const fn out_h(&self) -> usize {
        (self.h + 2 * (self.kh / 2) - self.kh) / self.stride + 1
    }

    /// Output width.
    pub const fn out_w(&self) -> usize {
        (self.w + 2 * (self.kw / 2) - self.kw) / self.stride + 1
    }

    /// Weight elements, `cout * kh * kw * cin`.
    pub const fn weight_len(&self) -> usize {
        self.cout * self.kh * self.kw * self.cin
    }

    /// Length of one output channel's weight row (and of the gathered column),
    /// `kh * kw * cin`.
    pub const fn row_len(&self) -> usize {
        self.kh * self.kw * self.cin
    }

    fn check<T>(&self, parts: &[Part<'_, T>], weights: usize, out_len: usize) -> Result<(), Error> {
        if self.h == 0 || self.w == 0 || self.cin == 0 || self.cout == 0 {
            return Err(Error::BadDimensions {
                what: "convolution with a zero dimension",
            });
        }
        if self.kh == 0 || self.kw == 0 || self.kh % 2 == 0 || self.kw % 2 == 0 {
            return Err(Error::BadDimensions {
                what: "convolution kernels must have odd sizes",
            });
        }
        if self.stride == 0 {
            return Err(Error::BadDimensions {
                what: "convolution stride must be positive",
            });
        }
        if self.h + 2 * (self.kh / 2) < self.kh || self.w + 2 * (self.kw / 2) < self.kw {
            return Err(Error::BadDimensions {
                what: "convolution input smaller than its kernel",
            });
        }
        let mut c = 0;
        for p in parts {
            check_len("conv input part", p.data, self.h * self.w * p.c)?;
            c += p.c;
        }
        if c != self.cin || parts.is_empty() {
            return Err(Error::BadDimensions {
                what: "convolution input parts do not add up to its input channels",
            });
        }
        if weights != self.weight_len() {
            return Err(Error::BufferSize {
                buffer: "conv weights",
                expected: self.weight_len(),
                got: weights,
            });
        }
        if out_len != self.out_h() * self.out_w() * self.cout {
            return Err(Error::BufferSize {
                buffer: "conv output",
                expected: self.out_h() * self.out_w() * self.cout,
                got: out_len,
            });
        }
        Ok(())
    }

    /// Gathers the receptive field of output pixel `(oy, ox)` into `col`
    /// (`row_len` values, OHWI order without the O), zeros outside the input.
    #[inline]
    fn gather<T: Copy, U: Copy>(
        &self,
        parts: &[Part<'_, T>],
        oy: usize,
        ox: usize,
        col: &mut [U],
        zero: U,
        conv: impl Fn(T) -> U,
    ) {
        let (ph, pw) = (self.kh / 2, self.kw / 2);
        for ky in 0..self.kh {
            let iy = (oy * self.stride + ky) as isize - ph as isize;
            for kx in 0..self.kw {
                let ix = (ox * self.stride + kx) as isize - pw as isize;
                let base = (ky * self.kw + kx) * self.cin;
                let dst = &mut col[base..base + self.cin];
                if iy < 0 || ix < 0 || iy as usize >= self.h || ix as usize >= self.w {
                    dst.fill(zero);
                    continue;
                }
                let pix = iy as usize * self.w + ix as usize;
                let mut off = 0;
                for p in parts {
                    let src = &p.data[pix * p.c..(pix + 1) * p.c];
                    for (d, s) in dst[off..off + p.c].iter_mut().zip(src) {
                        *d = conv(*s);
                    }
                    off += p.c;
                }
            }
        }
    }
}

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

/// Scratch values the SIMD kernels need: the gathered column plus, for f16
/// weights, four widened weight rows (the float kernel uses `5 * row_len`, q8
/// `row_len`; callers provide the larger).
pub const fn conv_scratch_len(shape: &ConvShape) -> usize {
    5 * shape.row_len()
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
            let (ph, pw) = (s.kh / 2, s.kw / 2);
            for oy in 0..oh {
                for ox in 0..ow {
                    for co in 0..s.cout {
                        let mut acc = bias[co].to_f32();
                        for ky in 0..s.kh {
                            let iy = (oy * s.stride + ky) as isize - ph as isize;
                            if iy < 0 || iy as usize >= s.h {
                                continue;
                            }
                            for kx in 0..s.kw {
                                let ix = (ox * s.stride + kx) as isize - pw as isize;
                                if ix < 0 || ix as usize >= s.w {
                                    continue;
                                }
                                let pix = iy as usize * s.w + ix as usize;
                                let mut ci = ((co * s.kh + ky) * s.kw + kx) * s.cin;
                                for p in parts {
                                    for &x in &p.data[pix * p.c..(pix + 1) * p.c] {
                                        acc += x.to_f32() * weights[ci].to_f32();
                                        ci += 1;
                                    }
                                }
                            }
                        }
                        store((oy * ow + ox) * s.cout + co, acc);
                    }
                }
            }
        }
        Kernel::Simd => {
            if scratch.len() < conv_scratch_len(s) {
                return Err(Error::BufferSize {
                    buffer: "conv scratch",
                    expected: conv_scratch_len(s),
                    got: scratch.len(),
                });
            }
            let (col, wbuf) = scratch.split_at_mut(rl);
            let wbuf = &mut wbuf[..4 * rl];
            for oy in 0..oh {
                for ox in 0..ow {
                    s.gather(parts, oy, ox, col, 0.0, |v| v.to_f32());
                    let base = (oy * ow + ox) * s.cout;
                    let mut co = 0;
                    while co < s.cout {
                        let nb = (s.cout - co).min(4);
                        let rows = &weights[co * rl..(co + nb) * rl];
                        let sums = if let Some(wf) = as_f32(rows) {
                            dot4(col, wf, rl, nb)
                        } else {
                            W::widen(rows, &mut wbuf[..nb * rl]);
                            dot4(col, &wbuf[..nb * rl], rl, nb)
                        };
                        for j in 0..nb {
                            store(base + co + j, sums[j] + bias[co + j].to_f32());
                        }
                        co += nb;
                    }
                }
            }
        }
    }
    Ok(())
}

/// The slice as f32 when `W` is f32 (no copy), else `None`.
#[inline(always)]
pub(crate) fn as_f32<W: FloatElem>(w: &[W]) -> Option<&[f32]> {
    if core::mem::size_of::<W>() == 4 {
        // f32 is the only 4-byte FloatElem.
        let p = w.as_ptr().cast::<f32>();
        // SAFETY: W is f32 (the only FloatElem of size 4), so the cast is the identity.
        Some(unsafe { core::slice::from_raw_parts(p, w.len()) })
    } else {
        None
    }
}

/// `nb <= 4` dot products of `col` with consecutive rows of `rows` (`rl` each).
#[inline(always)]
fn dot4(col: &[f32], rows: &[f32], rl: usize, nb: usize) -> [f32; 4] {
    let mut acc = [f32x8::ZERO; 4];
    let chunks = rl / 8;
    let r = |j: usize| &rows[(j.min(nb - 1)) * rl..(j.min(nb - 1) + 1) * rl];
    let (r0, r1, r2, r3) = (r(0), r(1), r(2), r(3));
    for i in 0..chunks {
        let x = load8(&col[i * 8..]);
        acc[0] = x.mul_add(load8(&r0[i * 8..]), acc[0]);
        acc[1] = x.mul_add(load8(&r1[i * 8..]), acc[1]);
        acc[2] = x.mul_add(load8(&r2[i * 8..]), acc[2]);
        acc[3] = x.mul_add(load8(&r3[i * 8..]), acc[3]);
    }
    let mut out = [0.0f32; 4];
    let rows4 = [r0, r1, r2, r3];
    for j in 0..4 {
        let mut t = acc[j].reduce_add();
        for i in chunks * 8..rl {
            t += col[i] * rows4[j][i];
        }
        out[j] = t;
    }
    out
}

#[inline(always)]
fn load8(s: &[f32]) -> f32x8 {
    let a: [f32; 8] = s[..8].try_into().unwrap_or([0.0; 8]);
    f32x8::new(a)
}

/// What a q8 convolution writes.
pub enum QOut<'a> {
    /// int8 activations, requantized per output channel; ReLU clamps at 0.
    I8 {
        /// `oh * ow * cout`.
        out: &'a mut [i8],
        /// Apply ReLU.
        relu: bool,
    },
    /// int16 (GRU pre-activations, Q3.12), requantized per output channel.
    I16 {
        /// `oh * ow * cout`.
        out: &'a mut [i16],
    },
    /// Dequantized f32 (`acc * scale[co]`), for the heads whose outputs are
    /// coordinates or log-depth; added to `out` when `add`.
    F32 {
        /// `oh * ow * cout`.
        out: &'a mut [f32],
        /// Per output channel.
        scale: &'a [f32],
        /// Accumulate instead of store.
        add: bool,
    },
}

impl QOut<'_> {
    fn len(&self) -> usize {
        match self {
            QOut::I8 { out, .. } => out.len(),
            QOut::I16 { out } => out.len(),
            QOut::F32 { out, .. } => out.len(),
        }
    }

    #[inline(always)]
    fn store(&mut self, i: usize, co: usize, acc: i32, rq: &[Requant]) {
        match self {
            QOut::I8 { out, relu } => out[i] = rq[co].to_i8(acc, if *relu { 0 } else { -127 }),
            QOut::I16 { out } => out[i] = rq[co].to_i16(acc),
            QOut::F32 { out, scale, add } => {
                let v = acc as f32 * scale[co];
                if *add {
                    out[i] += v;
                } else {
                    out[i] = v;
                }
            }
        }
    }
}

/// q8 convolution: `acc = bias[co] + sum w * x` (int32, exact), then stored by
/// `out` with `requant[co]` ([`QOut`]). `requant` may be empty for [`QOut::F32`].
///
/// `scratch` (at least `row_len` int8) holds the gathered column for the SIMD kernel.
#[allow(clippy::too_many_arguments)]
pub fn conv_q8(
    kernel: Kernel,
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    weights: &[i8],
    bias: &[i32],
    requant: &[Requant],
    mut out: QOut<'_>,
    scratch: &mut [i8],
) -> Result<(), Error> {
    s.check(parts, weights.len(), out.len())?;
    check_len("conv bias", bias, s.cout)?;
    match &out {
        QOut::F32 { scale, .. } => check_len("conv output scales", scale, s.cout)?,
        _ => {
            check_len("conv requant", requant, s.cout)?;
            if requant.iter().any(|r| !r.is_valid()) {
                return Err(Error::BadParameter {
                    what: "requantization multiplier or shift out of range",
                });
            }
        }
    }
    let (oh, ow, rl) = (s.out_h(), s.out_w(), s.row_len());
    match kernel {
        Kernel::Scalar => {
            let (ph, pw) = (s.kh / 2, s.kw / 2);
            for oy in 0..oh {
                for ox in 0..ow {
                    for co in 0..s.cout {
                        let mut acc = bias[co];
                        for ky in 0..s.kh {
                            let iy = (oy * s.stride + ky) as isize - ph as isize;
                            if iy < 0 || iy as usize >= s.h {
                                continue;
                            }
                            for kx in 0..s.kw {
                                let ix = (ox * s.stride + kx) as isize - pw as isize;
                                if ix < 0 || ix as usize >= s.w {
                                    continue;
                                }
                                let pix = iy as usize * s.w + ix as usize;
                                let mut ci = ((co * s.kh + ky) * s.kw + kx) * s.cin;
                                for p in parts {
                                    for &x in &p.data[pix * p.c..(pix + 1) * p.c] {
                                        acc = acc.wrapping_add(x as i32 * weights[ci] as i32);
                                        ci += 1;
                                    }
                                }
                            }
                        }
                        out.store((oy * ow + ox) * s.cout + co, co, acc, requant);
                    }
                }
            }
        }
        Kernel::Simd => {
            if scratch.len() < rl {
                return Err(Error::BufferSize {
                    buffer: "conv scratch",
                    expected: rl,
                    got: scratch.len(),
                });
            }
            let col = &mut scratch[..rl];
            for oy in 0..oh {
                for ox in 0..ow {
                    s.gather(parts, oy, ox, col, 0, |v| v);
                    let base = (oy * ow + ox) * s.cout;
                    let mut co = 0;
                    while co < s.cout {
                        let nb = (s.cout - co).min(4);
                        let sums = dot4_i8(col, &weights[co * rl..(co + nb) * rl], rl, nb);
                        for j in 0..nb {
                            out.store(
                                base + co + j,
                                co + j,
                                sums[j].wrapping_add(bias[co + j]),
                                requant,
                            );
                        }
                        co += nb;
                    }
                }
            }
        }
    }
    Ok(())
}

/// `nb <= 4` exact int8 dot products of `col` with consecutive rows (`rl` each).
#[inline(always)]
pub(crate) fn dot4_i8(col: &[i8], rows: &[i8], rl: usize, nb: usize) -> [i32; 4] {
    let r = |j: usize| &rows[(j.min(nb - 1)) * rl..(j.min(nb - 1) + 1) * rl];
    let rows4 = [r(0), r(1), r(2), r(3)];
    dot4_i8_impl(col, rows4)
}

/// Portable scalar dot, the tail of every fast version.
#[inline(always)]
pub(crate) fn dot_i8_scalar(a: &[i8], b: &[i8]) -> i32 {
    let mut acc = 0i32;
    for (x, y) in a.iter().zip(b) {
        acc = acc.wrapping_add(*x as i32 * *y as i32);
    }
    acc
}

#[cfg(not(target_arch = "arm"))]
#[inline(always)]
fn dot4_i8_impl(col: &[i8], rows: [&[i8]; 4]) -> [i32; 4] {
    use wide::{i16x16, i32x8, i8x16};
    let n = col.len();
    let chunks = n / 16;
    let mut acc = [i32x8::ZERO; 4];
    let ld = |s: &[i8], i: usize| -> i16x16 {
        let a: [i8; 16] = s[i * 16..i * 16 + 16].try_into().unwrap_or([0; 16]);
        i16x16::from_i8x16(i8x16::new(a))
    };
    for i in 0..chunks {
        let x = ld(col, i);
        for j in 0..4 {
            acc[j] += x.dot(ld(rows[j], i));
        }
    }
    let mut out = [0i32; 4];
    for j in 0..4 {
        out[j] = acc[j]
            .to_array()
            .iter()
            .fold(0i32, |a, b| a.wrapping_add(*b))
            .wrapping_add(dot_i8_scalar(&col[chunks * 16..], &rows[j][chunks * 16..]));
    }
    out
}

/// Cortex-M4/M7: `SXTB16` splits four packed int8 into two pairs of int16 (bytes
/// 0, 2 and, after a rotate by 8, bytes 1, 3); `SMLAD` multiplies both pairs and
/// adds them to the accumulator: 4 MACs in 2 instructions per operand word.
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
#[inline(always)]
fn dot4_i8_impl(col: &[i8], rows: [&[i8]; 4]) -> [i32; 4] {
    let n = col.len();
    let words = n / 4;
    let word = |s: &[i8], i: usize| -> u32 {
        u32::from_le_bytes([
            s[4 * i] as u8,
            s[4 * i + 1] as u8,
            s[4 * i + 2] as u8,
            s[4 * i + 3] as u8,
        ])
    };
    let mut out = [0i32; 4];
    for j in 0..4 {
        let mut acc = 0i32;
        for i in 0..words {
            acc = smlad4(word(col, i), word(rows[j], i), acc);
        }
        out[j] = acc.wrapping_add(dot_i8_scalar(&col[words * 4..], &rows[j][words * 4..]));
    }
    out
}

/// `acc + sum_{i<4} a_i * b_i` over the four packed int8 of `a` and `b` (DSP).
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
#[inline(always)]
fn smlad4(a: u32, b: u32, acc: i32) -> i32 {
    let mut r = acc;
    // SAFETY: pure register arithmetic (SXTB16, SMLAD), no memory access, no flags
    // beyond Q (which nothing reads).
    unsafe {
        core::arch::asm!(
            "sxtb16 {a0}, {a}",
            "sxtb16 {b0}, {b}",
            "smlad {r}, {a0}, {b0}, {r}",
            "sxtb16 {a0}, {a}, ror #8",
            "sxtb16 {b0}, {b}, ror #8",
            "smlad {r}, {a0}, {b0}, {r}",
            a = in(reg) a,
            b = in(reg) b,
            a0 = out(reg) _,
            b0 = out(reg) _,
            r = inout(reg) r,
            options(pure, nomem, nostack),
        );
    }
    r
}

/// 32-bit Arm without DSP (Cortex-M0/M3): the portable loop.
#[cfg(all(target_arch = "arm", not(target_feature = "dsp")))]
#[inline(always)]
fn dot4_i8_impl(col: &[i8], rows: [&[i8]; 4]) -> [i32; 4] {
    rows.map(|r| dot_i8_scalar(col, r))
}
