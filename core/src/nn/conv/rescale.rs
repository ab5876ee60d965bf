//! Four output channels' biases and rescales in the 32-bit form
//! ([`HighBlock`]): what the block driver's stores read once per block, and
//! what an instruction set rescales in its registers.

use crate::nn::quant::{HighWord, Requant};

/// Four output channels' biases and rescales in the 32-bit form
/// ([`HighWord`]), read once per block of pixels.
pub(crate) struct HighBlock {
    /// The channels' biases.
    pub(crate) bias: [i32; 4],
    /// The channels' rescales.
    pub(crate) rescale: [HighWord; 4],
}

impl HighBlock {
    /// `None` unless there are four channels and each rescale has the 32-bit form.
    #[inline(always)]
    pub(crate) fn new(bias: &[i32], rq: &[Requant]) -> Option<HighBlock> {
        let (bias, rq): (&[i32; 4], &[Requant; 4]) = (bias.try_into().ok()?, rq.try_into().ok()?);
        Some(HighBlock {
            bias: *bias,
            rescale: [
                rq[0].high_word()?,
                rq[1].high_word()?,
                rq[2].high_word()?,
                rq[3].high_word()?,
            ],
        })
    }

    /// One pixel's four int8 outputs from its sums (as [`Requant::to_i8`]).
    #[inline(always)]
    pub(crate) fn store_i8(&self, sums: &[i32; 4], out: &mut [i8], lo: i8) {
        for ((d, &a), (&b, r)) in out
            .iter_mut()
            .zip(sums)
            .zip(self.bias.iter().zip(&self.rescale))
        {
            *d = r.to_i8(a.wrapping_add(b), lo);
        }
    }

    /// One pixel's four int16 outputs from its sums (as [`Requant::to_i16`]).
    #[inline(always)]
    pub(crate) fn store_i16(&self, sums: &[i32; 4], out: &mut [i16]) {
        for ((d, &a), (&b, r)) in out
            .iter_mut()
            .zip(sums)
            .zip(self.bias.iter().zip(&self.rescale))
        {
            *d = r.to_i16(a.wrapping_add(b));
        }
    }
}
