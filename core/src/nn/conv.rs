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
//!   DSP instructions `SXTB16` + `SMLAD` on Cortex-M4/M7 (`cfg(corrdepth_dsp)`, set
//!   by the build script for `thumbv7em-*`). Integer sums are exact, so q8 is bit-identical to the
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
        if self.kh == 0 || self.kw == 0 || self.kh.is_multiple_of(2) || self.kw.is_multiple_of(2) {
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

    /// The scalar kernels' loop: calls `f(x, wi)` for every input value `x` of
    /// output pixel `(oy, ox)` inside the input (zero padding contributes
    /// nothing), in OHWI order, with `wi` the index of its weight for channel `co`.
    #[inline(always)]
    fn each_input<T: Copy>(
        &self,
        parts: &[Part<'_, T>],
        oy: usize,
        ox: usize,
        co: usize,
        mut f: impl FnMut(T, usize),
    ) {
        let (ph, pw) = (self.kh / 2, self.kw / 2);
        for ky in 0..self.kh {
            let iy = (oy * self.stride + ky) as isize - ph as isize;
            if iy < 0 || iy as usize >= self.h {
                continue;
            }
            for kx in 0..self.kw {
                let ix = (ox * self.stride + kx) as isize - pw as isize;
                if ix < 0 || ix as usize >= self.w {
                    continue;
                }
                let pix = iy as usize * self.w + ix as usize;
                let mut wi = ((co * self.kh + ky) * self.kw + kx) * self.cin;
                for p in parts {
                    for &x in &p.data[pix * p.c..(pix + 1) * p.c] {
                        f(x, wi);
                        wi += 1;
                    }
                }
            }
        }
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
        let x0 = (ox * self.stride) as isize - pw as isize;
        // Valid kernel columns: input x = x0 + kx in [0, w).
        let kx0 = (-x0).max(0) as usize;
        let kx1 = ((self.w as isize - x0).max(0) as usize).min(self.kw);
        for ky in 0..self.kh {
            let iy = (oy * self.stride + ky) as isize - ph as isize;
            let row = &mut col[ky * self.kw * self.cin..(ky + 1) * self.kw * self.cin];
            if iy < 0 || iy as usize >= self.h || kx0 >= kx1 {
                row.fill(zero);
                continue;
            }
            row[..kx0 * self.cin].fill(zero);
            row[kx1 * self.cin..].fill(zero);
            let pix0 = iy as usize * self.w + (x0 + kx0 as isize) as usize;
            if let [p] = parts {
                // One part: the valid columns are contiguous in the input row.
                let src = &p.data[pix0 * p.c..(pix0 + kx1 - kx0) * p.c];
                for (d, s) in row[kx0 * p.c..kx1 * p.c].iter_mut().zip(src) {
                    *d = conv(*s);
                }
                continue;
            }
            for kx in kx0..kx1 {
                let pix = pix0 + kx - kx0;
                let dst = &mut row[kx * self.cin..(kx + 1) * self.cin];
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

/// Pixels per step of the SIMD kernels (each weight chunk is loaded once for them).
pub const PIXELS: usize = 2;

/// `n` rounded up to a multiple of 16 (the padded column length).
pub const fn padded(n: usize) -> usize {
    n.div_ceil(16) * 16
}

/// f32 scratch values the float SIMD kernel needs: [`PIXELS`] zero-padded
/// gathered columns plus, for f16 weights, four widened weight rows:
/// `(PIXELS + 4) * padded(row_len)`.
pub const fn conv_scratch_len(shape: &ConvShape) -> usize {
    (PIXELS + 4) * padded(shape.row_len())
}

/// int16 scratch the q8 SIMD kernel needs: [`PIXELS`] zero-padded columns,
/// widened once per pixel (the weights are widened as they are loaded).
pub const fn conv_q8_scratch_len(shape: &ConvShape) -> usize {
    PIXELS * padded(shape.row_len())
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
        Kernel::Simd => {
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
                            |v| v.to_f32(),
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
/// `scratch` (at least [`conv_q8_scratch_len`] int16) holds the gathered columns
/// for the SIMD kernel.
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
            for oy in 0..oh {
                for ox in 0..ow {
                    for co in 0..s.cout {
                        let mut acc = bias[co];
                        s.each_input(parts, oy, ox, co, |x, wi| {
                            acc = acc.wrapping_add(x as i32 * weights[wi] as i32);
                        });
                        out.store((oy * ow + ox) * s.cout + co, co, acc, requant);
                    }
                }
            }
        }
        Kernel::Simd => {
            if scratch.len() < conv_q8_scratch_len(s) {
                return Err(Error::BufferSize {
                    buffer: "conv scratch",
                    expected: conv_q8_scratch_len(s),
                    got: scratch.len(),
                });
            }
            let rp = padded(rl);
            let cols = &mut scratch[..PIXELS * rp];
            cols.fill(0);
            for oy in 0..oh {
                let mut ox = 0;
                while ox < ow {
                    let np = (ow - ox).min(PIXELS);
                    for j in 0..np {
                        let c = &mut cols[j * rp..j * rp + rl];
                        s.gather(parts, oy, ox + j, c, 0i16, |v| v as i16);
                        #[cfg(target_arch = "arm")]
                        {
                            // The last quad may straddle `rl`: re-zero the padding
                            // (an earlier swap moved data into it), then swap.
                            cols[j * rp + rl..(j + 1) * rp].fill(0);
                            swap_quads(&mut cols[j * rp..(j + 1) * rp]);
                        }
                    }
                    let mut co = 0;
                    while co < s.cout {
                        let nb = (s.cout - co).min(4);
                        let sums = dot_block_i8(cols, rp, np, weights, co * rl, rl, nb);
                        for (px, row) in sums.iter().enumerate().take(np) {
                            let base = (oy * ow + ox + px) * s.cout;
                            for j in 0..nb {
                                out.store(
                                    base + co + j,
                                    co + j,
                                    row[j].wrapping_add(bias[co + j]),
                                    requant,
                                );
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

/// `nb <= 4` exact int8 dot products of `col` with consecutive rows (`rl` each)
/// (`col.len() == rl`; used by the q8 pyramid build).
#[inline(always)]
pub(crate) fn dot4_i8(col: &[i8], rows: &[i8], rl: usize, nb: usize) -> [i32; 4] {
    let mut out = [0i32; 4];
    for (j, o) in out.iter_mut().enumerate().take(nb) {
        *o = dot_i8(col, &rows[j * rl..(j + 1) * rl]);
    }
    out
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

/// 16 int8 from `w[off..]` widened to i16, zero padded past the end of `w`.
#[cfg(not(target_arch = "arm"))]
#[inline(always)]
fn ld_i8(w: &[i8], off: usize) -> wide::i16x16 {
    use wide::{i16x16, i8x16};
    let a: [i8; 16] = if off + 16 <= w.len() {
        w[off..off + 16].try_into().unwrap_or([0; 16])
    } else {
        let mut a = [0i8; 16];
        if off < w.len() {
            let n = (w.len() - off).min(16);
            a[..n].copy_from_slice(&w[off..off + n]);
        }
        a
    };
    i16x16::from_i8x16(i8x16::new(a))
}

/// 16 int8 at `s[i..]` (in bounds by the caller's check) widened to i16.
#[cfg(not(target_arch = "arm"))]
#[inline(always)]
fn ld16(s: &[i8], i: usize) -> wide::i16x16 {
    let a: [i8; 16] = s[i..i + 16].try_into().unwrap_or([0; 16]);
    wide::i16x16::from_i8x16(wide::i8x16::new(a))
}

/// 16 int16 at `s[i..]`, zero padded past the end.
#[cfg(not(target_arch = "arm"))]
#[inline(always)]
fn ld_i16(s: &[i16], i: usize) -> wide::i16x16 {
    let a: [i16; 16] = match s.get(i..i + 16) {
        Some(v) => v.try_into().unwrap_or([0; 16]),
        None => {
            let mut a = [0i16; 16];
            if i < s.len() {
                let n = (s.len() - i).min(16);
                a[..n].copy_from_slice(&s[i..i + n]);
            }
            a
        }
    };
    wide::i16x16::new(a)
}

/// Exact dot product of two equal-length int8 slices.
#[cfg(not(target_arch = "arm"))]
#[inline(always)]
fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
    use wide::i32x8;
    let n = a.len().min(b.len());
    let chunks = n / 16;
    let mut acc = i32x8::ZERO;
    for i in 0..chunks {
        acc += ld_i8(a, i * 16).dot(ld_i8(b, i * 16));
    }
    acc.reduce_add()
        .wrapping_add(dot_i8_scalar(&a[chunks * 16..n], &b[chunks * 16..n]))
}

/// The q8 block of [`dot_block`]: `i16x16` multiply-add pairs (`pmaddwd` /
/// NEON `smlal`), i32 lanes, exact.
#[cfg(not(target_arch = "arm"))]
#[inline(always)]
fn dot_block_i8(
    cols: &[i16],
    rp: usize,
    np: usize,
    w: &[i8],
    w0: usize,
    ws: usize,
    nb: usize,
) -> [[i32; 4]; PIXELS] {
    use wide::i32x8;
    let row = |j: usize| w0 + j.min(nb - 1) * ws;
    let (r0, r1, r2, r3) = (row(0), row(1), row(2), row(3));
    let c1 = if np > 1 { rp } else { 0 };
    let (mut a0, mut a1, mut a2, mut a3) = (i32x8::ZERO, i32x8::ZERO, i32x8::ZERO, i32x8::ZERO);
    let (mut b0, mut b1, mut b2, mut b3) = (i32x8::ZERO, i32x8::ZERO, i32x8::ZERO, i32x8::ZERO);
    if r3 + rp > w.len() || c1 + rp > cols.len() {
        // The layer's last rows: loads may pass the end of the weights (padded copies).
        let mut i = 0;
        while i < rp {
            let (x0, x1) = (ld_i16(cols, i), ld_i16(cols, c1 + i));
            let ws_ = [
                ld_i8(w, r0 + i),
                ld_i8(w, r1 + i),
                ld_i8(w, r2 + i),
                ld_i8(w, r3 + i),
            ];
            a0 += x0.dot(ws_[0]);
            a1 += x0.dot(ws_[1]);
            a2 += x0.dot(ws_[2]);
            a3 += x0.dot(ws_[3]);
            b0 += x1.dot(ws_[0]);
            b1 += x1.dot(ws_[1]);
            b2 += x1.dot(ws_[2]);
            b3 += x1.dot(ws_[3]);
            i += 16;
        }
        return [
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
        ];
    }
    let (c0s, c1s) = (&cols[..rp], &cols[c1..c1 + rp]);
    let (w0s, w1s, w2s, w3s) = (
        &w[r0..r0 + rp],
        &w[r1..r1 + rp],
        &w[r2..r2 + rp],
        &w[r3..r3 + rp],
    );
    let mut i = 0;
    while i < rp {
        let x0 = ld_i16(c0s, i);
        let x1 = ld_i16(c1s, i);
        let w_0 = ld16(w0s, i);
        a0 += x0.dot(w_0);
        b0 += x1.dot(w_0);
        let w_1 = ld16(w1s, i);
        a1 += x0.dot(w_1);
        b1 += x1.dot(w_1);
        let w_2 = ld16(w2s, i);
        a2 += x0.dot(w_2);
        b2 += x1.dot(w_2);
        let w_3 = ld16(w3s, i);
        a3 += x0.dot(w_3);
        b3 += x1.dot(w_3);
        i += 16;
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

/// On 32-bit Arm the int16 columns are stored with the middle two of every four
/// values swapped (`c0 c2 c1 c3`), so that one 32-bit word holds the pair
/// `(c0, c2)` and the next `(c1, c3)`, the pairs `SXTB16` extracts from four packed
/// int8 weights (bytes 0, 2 and, rotated by 8, bytes 1, 3).
#[cfg(target_arch = "arm")]
#[inline(always)]
fn swap_quads(c: &mut [i16]) {
    for q in c.chunks_exact_mut(4) {
        q.swap(1, 2);
    }
}

/// Cortex-M4/M7: per four weights, two `SXTB16` (shared by both pixels) and one
/// `SMLAD` per pixel and pair: 4 MACs per 2 `SMLAD`.
#[cfg(target_arch = "arm")]
#[inline(always)]
fn dot_block_i8(
    cols: &[i16],
    rp: usize,
    np: usize,
    w: &[i8],
    w0: usize,
    ws: usize,
    nb: usize,
) -> [[i32; 4]; PIXELS] {
    let mut out = [[0i32; 4]; PIXELS];
    let word = |s: &[i8], i: usize| -> u32 {
        let b = |k: usize| s.get(i + k).copied().unwrap_or(0) as u8;
        u32::from_le_bytes([b(0), b(1), b(2), b(3)])
    };
    let pair = |s: &[i16], i: usize| -> u32 {
        let lo = s.get(i).copied().unwrap_or(0) as u16 as u32;
        let hi = s.get(i + 1).copied().unwrap_or(0) as u16 as u32;
        lo | (hi << 16)
    };
    let c1 = if np > 1 { rp } else { 0 };
    // Fast path: both columns as 32-bit words (pairs of int16; each column starts
    // on a 4-byte boundary since `rp` is a multiple of 16 and the scratch is
    // aligned) and the weight rows in bounds; two output channels at a time.
    let mut start = 0;
    if let (Some(xa), Some(xb)) = (words(cols, 0, rp), words(cols, c1, rp)) {
        while start < nb {
            let j = start;
            let (r0, r1) = (w0 + j * ws, w0 + (j + 1).min(nb - 1) * ws);
            // Only the row's own weights (`ws` = row length, rounded up to whole
            // words): the columns are zero past it, and the layer's last row stays
            // in bounds.
            let n = ws.next_multiple_of(4).min(rp);
            let (Some(wa), Some(wb)) = (w.get(r0..r0 + n), w.get(r1..r1 + n)) else {
                break;
            };
            let (mut a0, mut a1, mut b0, mut b1) = (0i32, 0i32, 0i32, 0i32);
            for (((qa, qb), pa), pb) in wa
                .chunks_exact(4)
                .zip(wb.chunks_exact(4))
                .zip(xa.chunks_exact(2))
                .zip(xb.chunks_exact(2))
            {
                // Rows start anywhere (row length x channel): unaligned word loads,
                // which ARMv7-M performs in one LDR.
                let (va, vb) = (load_u32(qa), load_u32(qb));
                // One weight word at a time keeps the live registers within the
                // 13 a Cortex-M offers (no accumulator spills).
                let (x0, x1, y0, y1) = (pa[0], pa[1], pb[0], pb[1]);
                let (t02, t13) = (sxtb16(va), sxtb16_ror8(va));
                a0 = smlad(x1, t13, smlad(x0, t02, a0));
                a1 = smlad(y1, t13, smlad(y0, t02, a1));
                let (t02, t13) = (sxtb16(vb), sxtb16_ror8(vb));
                b0 = smlad(x1, t13, smlad(x0, t02, b0));
                b1 = smlad(y1, t13, smlad(y0, t02, b1));
            }
            out[0][j] = a0;
            out[1][j] = a1;
            if j + 1 < nb {
                out[0][j + 1] = b0;
                out[1][j + 1] = b1;
            }
            start += 2;
        }
    }
    for j in start.min(nb)..nb {
        let r = w0 + j * ws;
        let (mut a0, mut a1) = (0i32, 0i32);
        for i in (0..rp).step_by(4) {
            let wv = word(w, r + i);
            let (w02, w13) = (sxtb16(wv), sxtb16(wv.rotate_right(8)));
            a0 = smlad(pair(cols, i), w02, a0);
            a0 = smlad(pair(cols, i + 2), w13, a0);
            if np > 1 {
                a1 = smlad(pair(cols, c1 + i), w02, a1);
                a1 = smlad(pair(cols, c1 + i + 2), w13, a1);
            }
        }
        out[0][j] = a0;
        out[1][j] = a1;
    }
    out
}

/// `n` int16 of `s` from `at` as `n / 2` little-endian words (`None` when out of
/// bounds or not 4-byte aligned).
#[cfg(target_arch = "arm")]
#[inline(always)]
fn words(s: &[i16], at: usize, n: usize) -> Option<&[u32]> {
    let v = s.get(at..at + n)?;
    if v.as_ptr() as usize % 4 != 0 || n % 2 != 0 {
        return None;
    }
    // SAFETY: aligned for u32, `n` int16 = `n / 2` u32 in bounds, any bits valid;
    // the target is little-endian, so word k holds (v[2k], v[2k + 1]).
    Some(unsafe { core::slice::from_raw_parts(v.as_ptr().cast::<u32>(), n / 2) })
}

/// The first four int8 of `q` as a little-endian word (one unaligned LDR).
#[cfg(target_arch = "arm")]
#[inline(always)]
fn load_u32(q: &[i8]) -> u32 {
    if q.len() < 4 {
        return 0;
    }
    // SAFETY: at least 4 readable bytes; `read_unaligned` has no alignment
    // requirement, and any bits are a valid u32.
    unsafe { q.as_ptr().cast::<u32>().read_unaligned() }
}

/// `SXTB16`: bytes 0 and 2 of `x`, sign-extended into the two halfwords.
#[cfg(all(target_arch = "arm", corrdepth_dsp))]
#[inline(always)]
fn sxtb16(x: u32) -> u32 {
    let r: u32;
    // SAFETY: register-only arithmetic.
    unsafe {
        core::arch::asm!("sxtb16 {r}, {x}", x = in(reg) x, r = lateout(reg) r, options(pure, nomem, nostack));
    }
    r
}

/// `SXTB16 ..., ROR #8`: bytes 1 and 3 of `x`, sign-extended.
#[cfg(all(target_arch = "arm", corrdepth_dsp))]
#[inline(always)]
fn sxtb16_ror8(x: u32) -> u32 {
    let r: u32;
    // SAFETY: register-only arithmetic.
    unsafe {
        core::arch::asm!("sxtb16 {r}, {x}, ror #8", x = in(reg) x, r = lateout(reg) r, options(pure, nomem, nostack));
    }
    r
}

/// Portable `SXTB16 ..., ROR #8`.
#[cfg(all(target_arch = "arm", not(corrdepth_dsp)))]
#[inline(always)]
fn sxtb16_ror8(x: u32) -> u32 {
    sxtb16(x.rotate_right(8))
}

/// `SMLAD`: `acc + lo(a) lo(b) + hi(a) hi(b)` over signed halfwords (may set Q,
/// which nothing reads; the q8 sums never overflow i32).
#[cfg(all(target_arch = "arm", corrdepth_dsp))]
#[inline(always)]
fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    let r: i32;
    // SAFETY: register-only arithmetic.
    unsafe {
        core::arch::asm!(
            "smlad {r}, {a}, {b}, {c}",
            a = in(reg) a,
            b = in(reg) b,
            c = in(reg) acc,
            r = lateout(reg) r,
            options(pure, nomem, nostack),
        );
    }
    r
}

/// Portable `SXTB16` (Cortex-M0/M3 and other Arm cores without DSP).
#[cfg(all(target_arch = "arm", not(corrdepth_dsp)))]
#[inline(always)]
fn sxtb16(x: u32) -> u32 {
    let lo = (x as u8 as i8 as i16) as u16 as u32;
    let hi = ((x >> 16) as u8 as i8 as i16) as u16 as u32;
    lo | (hi << 16)
}

/// Portable `SMLAD`.
#[cfg(all(target_arch = "arm", not(corrdepth_dsp)))]
#[inline(always)]
fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    let p = |x: u32, y: u32| (x as u16 as i16 as i32) * (y as u16 as i16 as i32);
    acc.wrapping_add(p(a, b)).wrapping_add(p(a >> 16, b >> 16))
}

/// `acc + sum_{i<4} a_i * b_i` over four packed int8 (the pyramid build's dot).
#[cfg(target_arch = "arm")]
#[inline(always)]
fn mac4(a: u32, b: u32, acc: i32) -> i32 {
    let acc = smlad(sxtb16(a), sxtb16(b), acc);
    smlad(sxtb16(a.rotate_right(8)), sxtb16(b.rotate_right(8)), acc)
}

/// Exact dot product of two equal-length int8 slices (Arm).
#[cfg(target_arch = "arm")]
#[inline(always)]
fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
    let n = a.len().min(b.len());
    let words = n / 4;
    let mut acc = 0i32;
    for i in 0..words {
        let x = u32::from_le_bytes([
            a[4 * i] as u8,
            a[4 * i + 1] as u8,
            a[4 * i + 2] as u8,
            a[4 * i + 3] as u8,
        ]);
        let y = u32::from_le_bytes([
            b[4 * i] as u8,
            b[4 * i + 1] as u8,
            b[4 * i + 2] as u8,
            b[4 * i + 3] as u8,
        ]);
        acc = mac4(x, y, acc);
    }
    acc.wrapping_add(dot_i8_scalar(&a[words * 4..n], &b[words * 4..n]))
}
