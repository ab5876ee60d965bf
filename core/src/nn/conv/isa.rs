//! The seam between the q8 convolution's drivers (`q8`) and the instruction
//! sets (`portable`, `x86_64`, `aarch64`, `arm`): two traits, which every
//! instruction set's folder implements, and [`Q8Route`], the names of the routes
//! a test or a benchmark can ask for one by one.
//!
//! - A [`Block`] is a block kernel of the block driver: it gathers the columns of
//!   a block of output pixels and dots them with four output channels' weights.
//!   Integer sums are exact, so every block gives the scalar reference's bits.
//! - An [`Isa`] is what an instruction set brings to a convolution: its blocks
//!   (one for any input, one for inputs that are all `>= 0`), the dot product of
//!   the direct kernel, its weights widened once for it, and routes of its own
//!   that it tries first.
//!
//! The build's instruction set, [`Native`](super::native::Native), is chosen in
//! `native`, the one table of `#[cfg]` lines; the drivers name no target.
//!
//! A new instruction set (RISC-V Vector, Helium) is a folder beside the others
//! that implements these traits, one line in `native`, and a line in the route
//! table of the tests (`core/tests/nn.rs`, `q8_route_tests!`).

use super::rescale::HighBlock;
use super::shape::{ConvShape, Part};
use super::store::Conv;
use crate::error::Error;
use crate::kernel::DotProduct;
use crate::nn::quant::Requant;

/// The q8 convolution's routes, each of which gives the scalar reference's
/// bits: [`conv_q8_route`](super::conv_q8_route) runs the one named.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Q8Route {
    /// The nested loops ([`crate::kernel::Kernel::Scalar`]), every target.
    Scalar,
    /// One or two output channels dotted straight from the input rows, every
    /// target (on 32-bit Arm against weights widened once).
    Direct,
    /// The block driver on the portable block (`wide`'s 16-lane integers),
    /// every target.
    PortableBlocks,
    /// The block driver on the instruction set's own block: x86-64 AVX2
    /// `pmaddwd`, aarch64 `SMLAL` (or `SDOT` when given a dot product), 32-bit
    /// Arm `SMLAD` (the portable block elsewhere).
    Blocks,
    /// The block driver on the instruction set's block for inputs that are all
    /// `>= 0`: x86-64 AVX2 `pmaddubsw`. Only such inputs.
    UnsignedBlocks,
    /// x86-64 AVX2: each SIMD lane one output channel, taps broadcast from
    /// gathered columns (4-24 output channels, 32-bit rescales).
    Lanes,
    /// x86-64 AVX2: the lanes fed from a strip of input rows (the scratch of
    /// `conv_q8_strip_len`).
    Strip,
}

/// A block kernel of the q8 block driver: blocks of [`Block::PIXELS`] output
/// pixels by four output channels.
pub(crate) trait Block {
    /// Output pixels per block.
    const PIXELS: usize;
    /// A block's sums, `[pixel][channel]` for [`Block::PIXELS`] pixels.
    type Sums: Copy + AsRef<[[i32; 4]]>;
    /// A convolution's weights as the kernel reads them.
    type Weights<'a>;
    /// What the gather keeps from one block of a row to the next.
    type Row;

    /// Zero sums.
    fn zero_sums() -> Self::Sums;

    /// A fresh [`Block::Row`].
    fn new_row() -> Self::Row;

    /// Whether `cols` (the column scratch) suits the kernel: 32-bit Arm loads
    /// it by words, so it must be 4-byte aligned.
    #[inline(always)]
    fn check_columns(_cols: &[i16]) -> Result<(), Error> {
        Ok(())
    }

    /// The weights (`s.cout` rows of `s.row_len()`) of a convolution of
    /// `pixels` output pixels: as they are, or widened once into `spare`
    /// where that pays and fits (32-bit Arm). `dot`: the CPU's int8 dot-product
    /// instruction (aarch64 `SDOT`), for kernels that have one.
    fn weights<'a>(
        w: &'a [i8],
        s: &ConvShape,
        pixels: usize,
        spare: &'a mut [i16],
        dot: Option<DotProduct>,
    ) -> Self::Weights<'a>;

    /// Gathers the columns of the `np <= PIXELS` output pixels of `shape` from
    /// `at` (row, column) on into `cols`, which the driver zeroed once, so that
    /// a column's padding stays zero.
    fn gather(
        shape: &ConvShape,
        inputs: &[Part<'_, i8>],
        at: (usize, usize),
        np: usize,
        cols: &mut [i16],
        row: &mut Self::Row,
    );

    /// The sums of output channels `co .. co + nb` (`nb <= 4`) for the `np`
    /// pixels gathered in `cols`.
    fn dot(
        w: &Self::Weights<'_>,
        cols: &[i16],
        np: usize,
        channels: (usize, usize),
        sums: &mut Self::Sums,
    );

    /// Two pixels' four int8 outputs from their sums at once, where the
    /// instruction set rescales eight values in one register (x86-64 AVX2);
    /// `None` (the driver rescales them one by one) elsewhere or for other
    /// than two pixels.
    #[inline(always)]
    fn pair_i8(_block: &HighBlock, _sums: &[[i32; 4]], _lo: i8) -> Option<[[i8; 4]; 2]> {
        None
    }

    /// [`Block::pair_i8`] for int16 outputs.
    #[inline(always)]
    fn pair_i16(_block: &HighBlock, _sums: &[[i32; 4]]) -> Option<[[i16; 4]; 2]> {
        None
    }
}

/// What an instruction set brings to the q8 convolution.
pub(crate) trait Isa {
    /// The block for any input ([`Q8Route::Blocks`]).
    type Block: Block;
    /// The block for inputs that are all `>= 0` ([`Q8Route::UnsignedBlocks`]);
    /// taken where [`Isa::takes_unsigned`] says so.
    type Unsigned: Block;
    /// Kernel rows widened once for the direct kernel (32-bit Arm).
    type DirectWeights<'a>;

    /// Widest input (channels) that goes through the row band
    /// (`conv_q8_band_len`). 64 takes the upsampling fusions and the tiny
    /// spec's flow GRU; wider inputs gather part by part: the tiny depth GRU
    /// (80 channels in whole quads), whose band would take the tiny q8 arena
    /// past 512 KiB, and the paper spec's GRUs.
    const BAND_CHANNELS: usize = 64;

    /// Whether the [`Isa::Unsigned`] block takes the input `parts`.
    #[inline(always)]
    fn takes_unsigned(_parts: &[Part<'_, i8>]) -> bool {
        false
    }

    /// `sum a[i] b[i]` over the shorter of two int8 runs, exact (wrapping
    /// int32): the direct kernel's kernel rows.
    fn dot_i8(a: &[i8], b: &[i8]) -> i32;

    /// The direct kernel's weights (`kh` rows of `row_len` values per output
    /// channel) widened once into `scratch`, for a convolution of `pixels`
    /// output pixels; `None` where that does not pay or fit.
    fn direct_weights<'a>(
        w: &[i8],
        s: &ConvShape,
        pixels: usize,
        scratch: &'a mut [i16],
    ) -> Option<Self::DirectWeights<'a>>;

    /// `sum x[i] w[i]` of kernel row `ky` of output channel `co` against
    /// [`Isa::direct_weights`] (`x`: the row's `kw * cin` inputs).
    fn direct_row(wide: &Self::DirectWeights<'_>, co: usize, ky: usize, x: &[i8]) -> Option<i32>;

    /// The routes of the instruction set's own that the driver tries before
    /// the direct kernel and the blocks ([`Q8Route::Lanes`],
    /// [`Q8Route::Strip`]): the one that takes the convolution (arguments
    /// checked), or `None`. `scratch` is the caller's length.
    #[inline(always)]
    fn own_route(
        _s: &ConvShape,
        _parts: &[Part<'_, i8>],
        _requant: &[Requant],
        _float: bool,
        _scratch: usize,
    ) -> Option<Q8Route> {
        None
    }

    /// Runs [`Isa::own_route`]'s `route`; `Ok(false)` (nothing written) when
    /// the instruction set has no such route or it does not take the
    /// convolution.
    #[inline(always)]
    fn run_own(_route: Q8Route, _conv: Conv<'_, '_>) -> Result<bool, Error> {
        Ok(false)
    }
}
