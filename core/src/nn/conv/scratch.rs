//! How much scratch each convolution kernel needs, per shape, on this build's
//! instruction set: `const fn`s, so that firmware can size static buffers.

use super::isa::{Block, Isa};
use super::native::{self, Native};
use super::shape::{padded, wide_rows_len, ConvShape};

/// Pixels per step of the SIMD kernels (each weight chunk is loaded once for them).
pub const PIXELS: usize = 2;

/// f32 scratch values the float SIMD kernel needs: [`PIXELS`] zero-padded
/// gathered columns plus, for f16 weights, four widened weight rows:
/// `(PIXELS + 4) * padded(row_len)`.
pub const fn conv_scratch_len(shape: &ConvShape) -> usize {
    (PIXELS + 4) * padded(shape.row_len())
}

/// Pixels per block of the q8 SIMD kernel on this build's instruction set: 4
/// on 32-bit Arm (the `LDM`/`SMLAD` kernel, one weight word feeds four pixels),
/// else [`PIXELS`].
pub const Q8_PIXELS: usize = <<Native as Isa>::Block as Block>::PIXELS;

/// int16 scratch the q8 SIMD kernel needs for a one-part input: [`Q8_PIXELS`]
/// zero-padded columns, widened once per pixel (the weights are widened as they
/// are loaded). An input of several parts needs [`conv_q8_band_len`] more.
pub const fn conv_q8_scratch_len(shape: &ConvShape) -> usize {
    Q8_PIXELS * padded(shape.row_len())
}

/// int16 scratch, after [`conv_q8_scratch_len`], that the q8 SIMD kernel needs
/// for an input of several parts at stride 1 with at most
/// 64 channels (96 on x86-64): the row
/// band that packs them into one part (`kh` rows of `TILE + kw - 1` = 10 pixels
/// for 3x3, `cin` int8 values each); 0 for other shapes, which gather part by
/// part.
pub const fn conv_q8_band_len(shape: &ConvShape) -> usize {
    super::band::len(shape, <Native as Isa>::BAND_CHANNELS).div_ceil(2)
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
/// strip of input rows (`x86_64::strip`: odd kernels, maps of 64 output pixels
/// or more, passes of up to 24 output channels, 1-3 only over at most 8 input
/// channels): the channel-lane kernel's rearranged weights for one pass and a
/// strip of 8 output pixels' receptive rows, the larger of the byte and int16
/// forms. 0 for shapes that do not go through it, and on other targets. More
/// scratch makes wider strips (16, 32 pixels).
pub const fn conv_q8_strip_len(shape: &ConvShape) -> usize {
    native::strip_len(shape)
}
