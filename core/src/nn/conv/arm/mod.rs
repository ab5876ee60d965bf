//! The q8 kernels of 32-bit Arm (Cortex-M4/M7, and Armv7-A): four pixels'
//! columns interleaved ([`columns`]) so that two `LDM`s, two `SXTB16` and eight
//! `SMLAD` do 16 MACs per weight word ([`dot`]), the weights widened once where
//! the scratch has room ([`widened`]: 11 instructions per 16 MACs instead of 13),
//! and the direct kernel's rows four values per `SMLAD` pair. The DSP
//! instructions are under `cfg(corrdepth_dsp)`, which the build script sets for
//! `thumbv7em-*`; elsewhere (Armv7-A Linux, Cortex-M3) portable versions of the
//! same arithmetic. Integer sums are exact, so every kernel gives the scalar
//! reference's bits.

mod columns;
mod dot;
mod widened;
mod words;

use super::isa::{Block, Isa};
use super::shape::{ConvShape, Part};
use crate::error::Error;
use crate::kernel::DotProduct;
use columns::{gather_block, gather_slot, Field};
use widened::WideRows;

/// Pixels per block: one weight word feeds four pixels.
pub(crate) const PIXELS: usize = 4;

/// The 32-bit Arm instruction set.
pub(crate) struct Arm;

impl Isa for Arm {
    type Block = ArmBlock;
    type Unsigned = ArmBlock;
    type DirectWeights<'a> = WideRows<'a>;

    #[inline(always)]
    fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
        dot_i8(a, b)
    }

    /// Kernel rows of whole quads widened once, when `scratch` has room.
    #[inline(always)]
    fn direct_weights<'a>(
        w: &[i8],
        s: &ConvShape,
        pixels: usize,
        scratch: &'a mut [i16],
    ) -> Option<WideRows<'a>> {
        let row_len = s.kw * s.cin;
        match row_len.is_multiple_of(4) {
            true => WideRows::new(w, (s.kh * row_len, s.cout), pixels, scratch),
            false => None,
        }
    }

    #[inline(always)]
    fn direct_row(wide: &WideRows<'_>, co: usize, ky: usize, x: &[i8]) -> Option<i32> {
        let row_len = x.len();
        let w = wide.row_part(co, ky * row_len / 2, row_len / 2)?;
        Some(widened::dot_quads_wide(x, w))
    }
}

/// The 32-bit Arm block: interleaved columns, against the weights widened once
/// where there was room for them, else widened as they are loaded.
pub(crate) struct ArmBlock;

/// [`ArmBlock`]'s weights: as they are, and widened once if they could be.
pub(crate) struct ArmRows<'a> {
    w: &'a [i8],
    row_len: usize,
    wide: Option<WideRows<'a>>,
}

impl Block for ArmBlock {
    const PIXELS: usize = PIXELS;
    type Sums = [[i32; 4]; PIXELS];
    type Weights<'a> = ArmRows<'a>;
    type Row = Field;

    #[inline(always)]
    fn zero_sums() -> Self::Sums {
        [[0; 4]; PIXELS]
    }

    #[inline(always)]
    fn new_row() -> Field {
        Field::new()
    }

    #[inline(always)]
    fn check_columns(cols: &[i16]) -> Result<(), Error> {
        match (cols.as_ptr() as usize).is_multiple_of(4) {
            true => Ok(()),
            false => Err(Error::BadParameter {
                what: "q8 convolution scratch not 4-byte aligned (the Arm kernel loads words)",
            }),
        }
    }

    #[inline(always)]
    fn weights<'a>(
        w: &'a [i8],
        s: &ConvShape,
        pixels: usize,
        spare: &'a mut [i16],
        _: Option<DotProduct>,
    ) -> ArmRows<'a> {
        let row_len = s.row_len();
        let wide = WideRows::new(w, (row_len, s.cout), pixels, spare);
        ArmRows { w, row_len, wide }
    }

    /// All four pixels at once where the shape allows, else slot by slot
    /// (when `np < 4` the unused slots keep stale values whose sums are not
    /// stored).
    #[inline(always)]
    fn gather(
        shape: &ConvShape,
        inputs: &[Part<'_, i8>],
        (row, x): (usize, usize),
        np: usize,
        cols: &mut [i16],
        field: &mut Field,
    ) {
        let whole = np == PIXELS && gather_block(shape, inputs, (row, x), cols);
        for j in (0..np).filter(|_| !whole) {
            gather_slot(shape, inputs, (row, x + j), j, cols, field);
        }
    }

    #[inline(always)]
    fn dot(
        w: &ArmRows<'_>,
        cols: &[i16],
        _: usize,
        (co, nb): (usize, usize),
        sums: &mut Self::Sums,
    ) {
        if let Some(wide) = &w.wide {
            return widened::dot_block_wide(cols, wide, (co, nb), sums);
        }
        let rl = w.row_len;
        dot::dot_block_i8(cols, (0, 0), w.w, (co * rl, rl, nb), sums);
    }
}

/// `sum a[i] b[i]` over int8: with the DSP extension four values per step (one
/// word of each, two `SXTB16` each, two `SMLAD`), the rest one by one.
#[cfg(corrdepth_dsp)]
#[inline(always)]
fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
    use crate::nn::dsp::{smlad, sxtb16, sxtb16_ror8};
    use words::load_u32 as word;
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
    acc.wrapping_add(super::portable::dot_i8_scalar(ra, rb))
}

/// `sum a[i] b[i]` over int8 (Arm cores without DSP instructions).
#[cfg(not(corrdepth_dsp))]
#[inline(always)]
fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
    super::portable::dot_i8_scalar(a, b)
}
