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
//! - [`Kernel::Scalar`](crate::Kernel::Scalar): the obvious nested loops, the reference.
//! - [`Kernel::Simd`](crate::Kernel::Simd): per output pixel, the receptive field is gathered once into
//!   a zero-padded column (`kh * kw * cin` values, im2col of one pixel) and dotted
//!   with four output channels' contiguous weight rows at a time: `wide::f32x8`
//!   FMAs for float (equal to the scalar kernel up to summation order), and for q8
//!   `i16x16` multiply-add pairs (`pmaddwd`) on x86-64, `SMLAL` on aarch64, and on
//!   32-bit Arm four pixels' columns interleaved so that two `LDM`s, two `SXTB16`
//!   and eight `SMLAD` do 16 MACs per weight word (DSP instructions on Cortex-M4/M7,
//!   `cfg(corrdepth_dsp)`, set by the build script for `thumbv7em-*`; a portable
//!   version elsewhere). Integer sums are exact, so q8 is bit-identical to the
//!   scalar kernel on every target. On x86-64 with AVX2, a convolution whose
//!   inputs are all `>= 0` (every layer after a ReLU) gathers its columns as int8
//!   instead and multiplies them unsigned-by-signed (`pmaddubsw`, 32 products per
//!   instruction; exact, since no int16 pair sum can reach 2^15 for inputs in
//!   `0..=127`): the same sums.
//! - [`Kernel::SimdDot`](crate::Kernel::SimdDot): [`Kernel::Simd`](crate::Kernel::Simd) with the q8 block's dot products on
//!   aarch64's `SDOT` (16 int8 products per instruction, no widening), for CPUs the
//!   caller found to have it; elsewhere exactly [`Kernel::Simd`](crate::Kernel::Simd).
//!
//! # Modules
//! - this module: the shapes, the scratch sizes, the input gathering;
//! - `direct`: the q8 kernel for one or two output channels (the heads' last
//!   layers), dot products straight from the input rows, no gather;
//! - `lanes` (x86-64 AVX2): the q8 kernel for up to 24 output channels a pass whose
//!   rescales have the 32-bit form, where the scratch has room for the weights
//!   rearranged by tap pairs: each SIMD lane accumulates one output channel (a
//!   column's tap pair broadcast against eight channels' pairs), no horizontal
//!   sums, the rescale in the same registers;
//! - `strip` (x86-64 AVX2): the channel-lane kernel's taps broadcast straight
//!   from a ring of packed input rows (no column gathered per pixel), for most
//!   layers whose rearranged weights and strip fit the scratch, at any stride, in
//!   passes of up to 24 output channels;
//! - `band`: a multi-part q8 input packed into one part, a kernel's height of
//!   rows by a tile of columns at a time, so that the gather copies contiguous runs;
//! - [`float`]: the float kernels (scalar reference and `wide::f32x8`);
//! - [`q8`]: the q8 driver, its output stores and the scalar reference;
//! - `x86` (x86-64, and every target without a module of its own): the
//!   `i16x16` multiply-add dot products of the q8 SIMD kernel, and on AVX2 the
//!   unsigned-input block;
//! - `aarch64`: the same block on NEON `SMLAL`, and on `SDOT` for
//!   [`Kernel::SimdDot`](crate::Kernel::SimdDot);
//! - `cortex_m` (32-bit Arm): the interleaved four-pixel columns and the
//!   `SXTB16`/`SMLAD` dot products (portable versions without the DSP extension).

#[cfg(target_arch = "aarch64")]
mod aarch64;
mod band;
#[cfg(target_arch = "arm")]
mod cortex_m;
mod direct;
pub mod float;
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
mod lanes;
pub mod q8;
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
mod strip;
#[cfg(not(any(target_arch = "arm", target_arch = "aarch64")))]
mod x86;

pub(crate) use float::as_f32;
pub use float::{conv_float, conv_float_add, FloatElem};
pub use q8::{conv_q8, QOut};
pub(crate) use q8::{dot_i8_scalar, dot_rows_i8};

use crate::error::{check_len, Error};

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
    /// (`row_len` values, OHWI order without the O), zeros outside the input;
    /// `copy(dst, src)` converts one contiguous run of input values (equal lengths).
    #[inline]
    fn gather<T: Copy, U: Copy>(
        &self,
        parts: &[Part<'_, T>],
        oy: usize,
        ox: usize,
        col: &mut [U],
        zero: U,
        copy: impl Fn(&mut [U], &[T]),
    ) {
        let (ph, pw) = (self.kh / 2, self.kw / 2);
        let x0 = (ox * self.stride) as isize - pw as isize;
        // Valid kernel columns: input x = x0 + kx in [0, w).
        let kx0 = (-x0).max(0) as usize;
        let kx1 = ((self.w as isize - x0).max(0) as usize).min(self.kw);
        let y0 = (oy * self.stride) as isize - ph as isize;
        let inside = kx0 == 0 && kx1 == self.kw && y0 >= 0 && y0 as usize + self.kh <= self.h;
        if let ([p], true) = (parts, inside) {
            // An interior pixel of a one-part input (most of them): kernel row `ky`
            // is the run of `kw * cin` values at input row `y0 + ky`, column `x0`;
            // no per-row bounds, fills or offsets to work out.
            let (run, stride) = (self.kw * self.cin, self.w * self.cin);
            let src = (y0 as usize * self.w + x0 as usize) * self.cin;
            for (ky, row) in col[..self.kh * run].chunks_exact_mut(run).enumerate() {
                let at = src + ky * stride;
                copy(row, &p.data[at..at + run]);
            }
            return;
        }
        for ky in 0..self.kh {
            let iy = (oy * self.stride + ky) as isize - ph as isize;
            let row = &mut col[ky * self.kw * self.cin..(ky + 1) * self.kw * self.cin];
            if iy < 0 || iy as usize >= self.h || kx0 >= kx1 {
                row.fill(zero);
                continue;
            }
            // (Not a call to `fill` for the interior pixels, where both are empty.)
            if kx0 > 0 {
                row[..kx0 * self.cin].fill(zero);
            }
            if kx1 < self.kw {
                row[kx1 * self.cin..].fill(zero);
            }
            let pix0 = iy as usize * self.w + (x0 + kx0 as isize) as usize;
            if let [p] = parts {
                // One part: the valid columns are contiguous in the input row.
                copy(
                    &mut row[kx0 * p.c..kx1 * p.c],
                    &p.data[pix0 * p.c..(pix0 + kx1 - kx0) * p.c],
                );
                continue;
            }
            for kx in kx0..kx1 {
                let pix = pix0 + kx - kx0;
                let dst = &mut row[kx * self.cin..(kx + 1) * self.cin];
                let mut off = 0;
                for p in parts {
                    copy(
                        &mut dst[off..off + p.c],
                        &p.data[pix * p.c..(pix + 1) * p.c],
                    );
                    off += p.c;
                }
            }
        }
    }
}

/// Pixels per step of the SIMD kernels (each weight chunk is loaded once for them).
pub const PIXELS: usize = 2;

/// `n` rounded up to a multiple of 16 (the padded column length).
pub const fn padded(n: usize) -> usize {
    n.div_ceil(16) * 16
}

/// `dst[i] = src[i] as i16` over the shorter of the two, 16 values per step; a
/// run of 16 or more ends on one more step over its last 16 values (overlapping
/// the one before) instead of a value at a time (the q8 gather's conversion of a
/// run of int8 inputs; x86-64, aarch64).
#[cfg(not(target_arch = "arm"))]
#[inline(always)]
fn widen_i8(dst: &mut [i16], src: &[i8]) {
    let n = dst.len().min(src.len());
    let step = |d: &mut [i16], s: &[i8], i: usize| {
        let a: [i8; 16] = s[i..i + 16].try_into().unwrap_or([0; 16]);
        d[i..i + 16].copy_from_slice(&wide::i16x16::from_i8x16(wide::i8x16::new(a)).to_array());
    };
    if n < 16 {
        for (d, &s) in dst.iter_mut().zip(src) {
            *d = s as i16;
        }
        return;
    }
    let mut i = 0;
    while i + 16 <= n {
        step(dst, src, i);
        i += 16;
    }
    if i < n {
        step(dst, src, n - 16);
    }
}

/// `dst.copy_from_slice(src)` over the shorter of the two: the q8 gather of int8
/// columns (x86-64 AVX2). A run is a few dozen bytes, where a call to `memcpy`
/// costs more than the copy, so runs up to 64 bytes are two overlapping moves of
/// the largest size that fits (no loop: LLVM turns a loop of moves into a
/// `memcpy` call).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
fn copy_i8(dst: &mut [i8], src: &[i8]) {
    let n = dst.len().min(src.len());
    let (dst, src) = (&mut dst[..n], &src[..n]);
    /// The first and the last `K` values (overlapping where `n < 2 K`).
    #[inline(always)]
    fn ends<const K: usize>(dst: &mut [i8], src: &[i8]) {
        let n = dst.len();
        let head: [i8; K] = src[..K].try_into().unwrap_or([0; K]);
        let tail: [i8; K] = src[n - K..].try_into().unwrap_or([0; K]);
        dst[..K].copy_from_slice(&head);
        dst[n - K..].copy_from_slice(&tail);
    }
    match n {
        32..=64 => ends::<32>(dst, src),
        16..=31 => ends::<16>(dst, src),
        8..=15 => ends::<8>(dst, src),
        4..=7 => ends::<4>(dst, src),
        0..=3 => {
            for (d, &s) in dst.iter_mut().zip(src) {
                *d = s;
            }
        }
        _ => dst.copy_from_slice(src),
    }
}

/// The 16 values of `s` from `off`, zero (`T::default()`) past its end: the
/// SIMD blocks' loads of a chunk that may run past a slice (x86-64, aarch64).
#[cfg(not(target_arch = "arm"))]
#[inline(always)]
fn chunk16<T: Copy + Default>(s: &[T], off: usize) -> [T; 16] {
    match s.get(off..off + 16) {
        Some(v) => v.try_into().unwrap_or([T::default(); 16]),
        None => {
            let mut a = [T::default(); 16];
            if off < s.len() {
                let n = (s.len() - off).min(16);
                a[..n].copy_from_slice(&s[off..off + n]);
            }
            a
        }
    }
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

/// int16 scratch the q8 SIMD kernel needs for a one-part input: [`Q8_PIXELS`]
/// zero-padded columns, widened once per pixel (the weights are widened as they
/// are loaded). An input of several parts needs [`conv_q8_band_len`] more.
pub const fn conv_q8_scratch_len(shape: &ConvShape) -> usize {
    Q8_PIXELS * padded(shape.row_len())
}

/// int16 scratch, after [`conv_q8_scratch_len`], that the q8 SIMD kernel needs
/// for an input of several parts at stride 1 with at most
/// 64 channels (`band::MAX_CHANNELS`): the row
/// band that packs them into one part (`kh` rows of `TILE + kw - 1` = 10 pixels
/// for 3x3, `cin` int8 values each); 0 for other shapes, which gather part by
/// part.
pub const fn conv_q8_band_len(shape: &ConvShape) -> usize {
    band::len(shape).div_ceil(2)
}

/// int16 scratch, after [`conv_q8_scratch_len`] and the band
/// ([`conv_q8_band_len`] rounded up to even, for an input of several parts), that
/// lets the 32-bit Arm q8 kernel widen the weights once per convolution: every
/// weight row zero-padded to a multiple of 8 values, as int16. Optional: with
/// less scratch the kernel widens each weight word as it loads it. (Other
/// targets do not use it.)
pub const fn conv_q8_wide_len(shape: &ConvShape) -> usize {
    wide_rows_len(shape.row_len(), shape.cout)
}

/// int16 scratch with which the x86-64 q8 kernel takes a convolution through its
/// strip of input rows (`nn::conv::strip`: odd kernels, maps of 64 output pixels
/// or more, passes of up to 24 output channels, 1-3 only over at most 8 input
/// channels): the channel-lane kernel's rearranged weights for one pass and a
/// strip of 8 output pixels' receptive rows, the larger of the byte and int16
/// forms. 0 for shapes that do not go through it, and on other targets. More
/// scratch makes wider strips (16, 32 pixels).
pub const fn conv_q8_strip_len(shape: &ConvShape) -> usize {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    return strip::scratch_len(shape);
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    {
        let _ = shape;
        0
    }
}

/// int16 values of `cout` weight rows of `rl` values widened, each zero-padded to
/// a multiple of 8 ([`conv_q8_wide_len`]).
pub(crate) const fn wide_rows_len(rl: usize, cout: usize) -> usize {
    rl.next_multiple_of(8) * cout
}
