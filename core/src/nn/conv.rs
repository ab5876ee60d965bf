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
//!   `i16x16` multiply-add pairs (`pmaddwd` / NEON) on x86-64 and aarch64, and on
//!   32-bit Arm four pixels' columns interleaved so that two `LDM`s, two `SXTB16`
//!   and eight `SMLAD` do 16 MACs per weight word (DSP instructions on Cortex-M4/M7,
//!   `cfg(corrdepth_dsp)`, set by the build script for `thumbv7em-*`; a portable
//!   version elsewhere). Integer sums are exact, so q8 is bit-identical to the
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

/// Pixels per step of the q8 SIMD kernel: 4 on 32-bit Arm (the `LDM`/`SMLAD`
/// kernel, one weight word feeds four pixels), else [`PIXELS`].
#[cfg(target_arch = "arm")]
pub const Q8_PIXELS: usize = 4;
/// Pixels per step of the q8 SIMD kernel: 4 on 32-bit Arm (the `LDM`/`SMLAD`
/// kernel, one weight word feeds four pixels), else [`PIXELS`].
#[cfg(not(target_arch = "arm"))]
pub const Q8_PIXELS: usize = PIXELS;

/// int16 scratch the q8 SIMD kernel needs: [`Q8_PIXELS`] zero-padded columns,
/// widened once per pixel (the weights are widened as they are loaded).
pub const fn conv_q8_scratch_len(shape: &ConvShape) -> usize {
    Q8_PIXELS * padded(shape.row_len())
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

    /// Stores a block of sums: `sums[px][j]` (plus `bias[co + j]`) goes to
    /// `base + px * stride + j`, for `j < nb`. The variant is matched once per
    /// block, not per value.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn store_block(
        &mut self,
        base: usize,
        stride: usize,
        co: usize,
        sums: &[[i32; 4]],
        nb: usize,
        bias: &[i32],
        rq: &[Requant],
    ) {
        let (Some(b), nb) = (bias.get(co..co + nb), nb.min(4)) else {
            return;
        };
        let rq = rq.get(co..co + nb).unwrap_or(&[]);
        match self {
            QOut::I8 { out, relu } => {
                let lo = if *relu { 0 } else { -127 };
                for (px, row) in sums.iter().enumerate() {
                    let o = &mut out[base + px * stride..base + px * stride + nb];
                    for (((d, &a), &bb), r) in o.iter_mut().zip(row).zip(b).zip(rq) {
                        *d = r.to_i8(a.wrapping_add(bb), lo);
                    }
                }
            }
            QOut::I16 { out } => {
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
            #[cfg(target_arch = "arm")]
            if !(scratch.as_ptr() as usize).is_multiple_of(4) {
                return Err(Error::BadParameter {
                    what: "q8 convolution scratch not 4-byte aligned (the Arm kernel loads words)",
                });
            }
            let rp = padded(rl);
            let cols = &mut scratch[..Q8_PIXELS * rp];
            cols.fill(0);
            for oy in 0..oh {
                let mut ox = 0;
                while ox < ow {
                    let np = (ow - ox).min(Q8_PIXELS);
                    for j in 0..np {
                        #[cfg(not(target_arch = "arm"))]
                        {
                            let c = &mut cols[j * rp..j * rp + rl];
                            s.gather(parts, oy, ox + j, c, 0i16, |v| v as i16);
                        }
                        // Interleaved slots (see `gather_slot`); when `np < 4` the
                        // unused slots keep stale values whose sums are not stored.
                        #[cfg(target_arch = "arm")]
                        gather_slot(s, parts, oy, ox + j, j, cols);
                    }
                    let mut co = 0;
                    while co < s.cout {
                        let nb = (s.cout - co).min(4);
                        let sums = dot_block_i8(cols, rp, np, weights, co * rl, rl, nb);
                        let base = (oy * ow + ox) * s.cout + co;
                        out.store_block(base, s.cout, co, &sums[..np], nb, bias, requant);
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

/// 32-bit Arm column layout: the [`Q8_PIXELS`] = 4 pixels' int16 columns are
/// interleaved by quads of four row values. Quad `q` (row values `4q..4q+4`)
/// occupies words `8q..8q+8` of the scratch: for pixel `j`, word `8q + 2j` holds
/// `(c0, c2)` and word `8q + 2j + 1` holds `(c1, c3)` — the pairs `SXTB16` extracts
/// from four packed int8 weights (bytes 0, 2 and, rotated by 8, bytes 1, 3) — so
/// two `LDM` load all four pixels' operands for one weight word. Values past the
/// row length stay zero.
#[cfg(target_arch = "arm")]
const SWAP: [usize; 4] = [0, 2, 1, 3];

/// The int16 columns as little-endian words (word k = `(cols[2k], cols[2k+1])`);
/// `None` unless 4-byte aligned (which [`conv_q8`] checks up front).
#[cfg(target_arch = "arm")]
#[inline(always)]
fn words(cols: &[i16]) -> Option<&[u32]> {
    if !(cols.as_ptr() as usize).is_multiple_of(4) {
        return None;
    }
    // SAFETY: aligned for u32, `len / 2` words lie inside `cols`, any bits are valid.
    Some(unsafe { core::slice::from_raw_parts(cols.as_ptr().cast::<u32>(), cols.len() / 2) })
}

/// Mutable [`words`].
#[cfg(target_arch = "arm")]
#[inline(always)]
fn words_mut(cols: &mut [i16]) -> Option<&mut [u32]> {
    if !(cols.as_ptr() as usize).is_multiple_of(4) {
        return None;
    }
    // SAFETY: as in `words`, and the borrow of `cols` is exclusive for the result's life.
    Some(unsafe {
        core::slice::from_raw_parts_mut(cols.as_mut_ptr().cast::<u32>(), cols.len() / 2)
    })
}

/// Gathers the receptive field of output pixel `(oy, ox)` into slot `j` of the
/// interleaved columns (layout above); zeros outside the input. Parts whose
/// channels come in whole quads are widened four at a time (one word load, two
/// `SXTB16`); other parts value by value. `cols` must be 4-byte aligned (checked
/// by [`conv_q8`]; otherwise nothing is written).
#[cfg(target_arch = "arm")]
fn gather_slot(
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    oy: usize,
    ox: usize,
    j: usize,
    cols: &mut [i16],
) {
    let Some(words) = words_mut(cols) else {
        return;
    };
    if j >= Q8_PIXELS {
        return;
    }
    let put = |words: &mut [u32], i: usize, v: i16| {
        let idx = (i / 4) * 16 + 4 * j + SWAP[i % 4];
        let w = &mut words[idx / 2];
        *w = if idx.is_multiple_of(2) {
            (*w & 0xFFFF_0000) | (v as u16 as u32)
        } else {
            (*w & 0x0000_FFFF) | ((v as u16 as u32) << 16)
        };
    };
    let (ph, pw) = (s.kh / 2, s.kw / 2);
    let mut i = 0;
    for ky in 0..s.kh {
        let iy = (oy * s.stride + ky) as isize - ph as isize;
        for kx in 0..s.kw {
            let ix = (ox * s.stride + kx) as isize - pw as isize;
            let inside = iy >= 0 && (iy as usize) < s.h && ix >= 0 && (ix as usize) < s.w;
            let pix = if inside {
                iy as usize * s.w + ix as usize
            } else {
                0
            };
            for p in parts {
                let quads = i % 4 == 0 && p.c % 4 == 0;
                match (inside, quads) {
                    (false, true) => {
                        for d in words[i * 2..(i + p.c) * 2].chunks_exact_mut(8) {
                            d[2 * j] = 0;
                            d[2 * j + 1] = 0;
                        }
                    }
                    (false, false) => {
                        for k in i..i + p.c {
                            put(words, k, 0);
                        }
                    }
                    (true, true) => {
                        let src = &p.data[pix * p.c..(pix + 1) * p.c];
                        let dst = words[i * 2..(i + p.c) * 2].chunks_exact_mut(8);
                        for (d, q4) in dst.zip(src.chunks_exact(4)) {
                            let v = load_u32(q4);
                            d[2 * j] = sxtb16(v);
                            d[2 * j + 1] = sxtb16_ror8(v);
                        }
                    }
                    (true, false) => {
                        let src = &p.data[pix * p.c..(pix + 1) * p.c];
                        for (k, &v) in src.iter().enumerate() {
                            put(words, i + k, v as i16);
                        }
                    }
                }
                i += p.c;
            }
        }
    }
}

/// The four pixels' dot products with one weight row `w` over the interleaved
/// columns as words (`words.len() >= 8 * ceil(w.len() / 4)`).
#[cfg(target_arch = "arm")]
#[inline(always)]
fn dot_slots(words: &[u32], w: &[i8]) -> [i32; 4] {
    let quads = w.len().div_ceil(4);
    if words.len() < quads * 8 {
        return [0; 4];
    }
    let oct = w.len() / 8;
    let mut acc = dot_octets(&words[..oct * 16], &w[..oct * 8]);
    for q in 2 * oct..quads {
        // The row's tail: at most 7 values, the word zero-padded past the row.
        let v = {
            let g = |k: usize| w.get(4 * q + k).copied().unwrap_or(0) as u8;
            u32::from_le_bytes([g(0), g(1), g(2), g(3)])
        };
        let (t02, t13) = (sxtb16(v), sxtb16_ror8(v));
        for (j, a) in acc.iter_mut().enumerate() {
            let x = &words[8 * q + 2 * j..8 * q + 2 * j + 2];
            *a = smlad(x[1], t13, smlad(x[0], t02, *a));
        }
    }
    acc
}

/// Sums over whole octets (8 row values: two quads, 16 column words, 2 weight
/// words): `words.len() == 16 n`, `w.len() == 8 n`. Cortex-M4/M7, per octet: two
/// weight `LDR`, four `SXTB16`, four `LDM` (two per quad: pixels 0-1, 2-3), 16
/// `SMLAD`; then reload the end from the stack, compare and branch: 29
/// instructions for 32 MACs. (Twelve registers hold the loop; the end pointer
/// lives on the stack because Rust reserves r6, r7 / r11, sp and pc; a target that
/// also reserves r9 (RWPI) would need the portable version.)
#[cfg(all(target_arch = "arm", corrdepth_dsp))]
#[inline(always)]
fn dot_octets(words: &[u32], w: &[i8]) -> [i32; 4] {
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    if words.is_empty() || words.len() != 2 * w.len() || !w.len().is_multiple_of(8) {
        return [0; 4];
    }
    let mut c = words.as_ptr();
    let mut wp = w.as_ptr();
    // SAFETY: the loop reads `words.len()` words from `c` and `w.len()` bytes from
    // `wp` (unaligned word loads, which ARMv7 performs in one LDR), both in bounds,
    // `w.len() / 8 >= 1` times round; `end` is one past the columns and is kept in
    // an 8-byte slot pushed below sp and popped before the block ends. Registers
    // r0-r3 are declared clobbered; no memory is written other than that slot.
    unsafe {
        let end = c.add(words.len());
        core::arch::asm!(
            "str {t}, [sp, #-8]!",
            "2:",
            "ldr {v}, [{w}], #4",
            "sxtb16 {t}, {v}, ror #8",
            "sxtb16 {v}, {v}",
            "ldm {c}!, {{r0, r1, r2, r3}}",
            "smlad {a0}, r0, {v}, {a0}",
            "smlad {a1}, r2, {v}, {a1}",
            "smlad {a0}, r1, {t}, {a0}",
            "smlad {a1}, r3, {t}, {a1}",
            "ldm {c}!, {{r0, r1, r2, r3}}",
            "smlad {a2}, r0, {v}, {a2}",
            "smlad {a3}, r2, {v}, {a3}",
            "smlad {a2}, r1, {t}, {a2}",
            "smlad {a3}, r3, {t}, {a3}",
            "ldr {v}, [{w}], #4",
            "sxtb16 {t}, {v}, ror #8",
            "sxtb16 {v}, {v}",
            "ldm {c}!, {{r0, r1, r2, r3}}",
            "smlad {a0}, r0, {v}, {a0}",
            "smlad {a1}, r2, {v}, {a1}",
            "smlad {a0}, r1, {t}, {a0}",
            "smlad {a1}, r3, {t}, {a1}",
            "ldm {c}!, {{r0, r1, r2, r3}}",
            "smlad {a2}, r0, {v}, {a2}",
            "smlad {a3}, r2, {v}, {a3}",
            "smlad {a2}, r1, {t}, {a2}",
            "smlad {a3}, r3, {t}, {a3}",
            "ldr {t}, [sp]",
            "cmp {c}, {t}",
            "bne 2b",
            "add sp, sp, #8",
            c = inout(reg) c,
            w = inout(reg) wp,
            t = inout(reg) end => _,
            v = out(reg) _,
            a0 = inout(reg) a0,
            a1 = inout(reg) a1,
            a2 = inout(reg) a2,
            a3 = inout(reg) a3,
            out("r0") _,
            out("r1") _,
            out("r2") _,
            out("r3") _,
            options(readonly),
        );
    }
    let _ = (c, wp);
    [a0, a1, a2, a3]
}

/// Portable version of the octet loop (Arm cores without DSP instructions).
#[cfg(all(target_arch = "arm", not(corrdepth_dsp)))]
#[inline(always)]
fn dot_octets(words: &[u32], w: &[i8]) -> [i32; 4] {
    let mut acc = [0i32; 4];
    for (x, q) in words.chunks_exact(8).zip(w.chunks_exact(4)) {
        let v = load_u32(q);
        let (t02, t13) = (sxtb16(v), sxtb16_ror8(v));
        for (j, a) in acc.iter_mut().enumerate() {
            *a = smlad(x[2 * j + 1], t13, smlad(x[2 * j], t02, *a));
        }
    }
    acc
}

/// Cortex-M4/M7: one output channel at a time for all four pixels ([`dot_slots`]).
#[cfg(target_arch = "arm")]
#[inline(always)]
fn dot_block_i8(
    cols: &[i16],
    _rp: usize,
    _np: usize,
    w: &[i8],
    w0: usize,
    ws: usize,
    nb: usize,
) -> [[i32; 4]; Q8_PIXELS] {
    let mut out = [[0i32; 4]; Q8_PIXELS];
    let Some(words) = words(cols) else {
        return out;
    };
    for j in 0..nb {
        if let Some(row) = w.get(w0 + j * ws..w0 + (j + 1) * ws) {
            for (px, a) in dot_slots(words, row).into_iter().enumerate() {
                out[px][j] = a;
            }
        }
    }
    out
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
