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
//! - [`Kernel::Scalar`](crate::kernel::Kernel::Scalar): the obvious nested loops, the reference.
//! - [`Kernel::Simd`](crate::kernel::Kernel::Simd): per output pixel, the receptive field is gathered once into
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
//! - [`Kernel::SimdDot`](crate::kernel::Kernel::SimdDot): [`Kernel::Simd`](crate::kernel::Kernel::Simd) with the q8 block's dot products on
//!   aarch64's `SDOT` (16 int8 products per instruction, no widening), for CPUs the
//!   caller found to have it; elsewhere exactly [`Kernel::Simd`](crate::kernel::Kernel::Simd).
//!
//! # Modules
//! - `shape`: the shapes, the input gathering; `scratch`: the scratch sizes;
//! - [`float`]: the float kernels (scalar reference and `wide::f32x8`);
//! - `q8`: the q8 entry point [`conv_q8`], its routes by name
//!   ([`conv_q8_route`]), the scalar reference and the drivers (the block
//!   driver, and `direct` for one or two output channels, dotted straight from
//!   the input rows);
//! - `store`: what a q8 convolution writes ([`QOut`]); `rescale`: four
//!   channels' rescales as a block store reads them; `band`: a multi-part q8 input packed into one part, a kernel's
//!   height of rows by a tile of columns at a time;
//! - `isa`: the seam, two traits (a block kernel, an instruction set) and the
//!   route names ([`Q8Route`]); `native`: the one table that picks this
//!   build's instruction set;
//! - one folder per instruction set, each implementing `isa`'s traits:
//!   `portable` (every target: the `wide` block, the scalar dot product; the
//!   instruction set of targets without a folder), `x86_64` (AVX2: `pmaddwd`
//!   and `pmaddubsw` blocks, the channel-lane kernel and its strip), `aarch64`
//!   (NEON `SMLAL`, `SDOT`), `arm` (32-bit: interleaved columns and `SMLAD`,
//!   weights widened once).

#[cfg(target_arch = "aarch64")]
mod aarch64;
#[cfg(target_arch = "arm")]
mod arm;
mod band;
pub mod float;
mod isa;
mod native;
mod portable;
mod q8;
mod rescale;
mod scratch;
mod shape;
mod store;
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
mod x86_64;

pub(crate) use float::as_f32;
pub use float::{conv_float, conv_float_add, FloatElem};
pub use isa::Q8Route;
pub(crate) use portable::dot_i8_scalar;
pub(crate) use q8::dot_rows_i8;
pub use q8::{conv_q8, conv_q8_route};
pub use scratch::{
    conv_q8_band_len, conv_q8_scratch_len, conv_q8_strip_len, conv_q8_wide_len, conv_scratch_len,
    PIXELS, Q8_PIXELS,
};
pub use shape::{padded, ConvShape, Part};
pub use store::QOut;
