//! What a q8 convolution writes ([`QOut`]), the arguments of one convolution
//! ([`Conv`]), and the int16 scratch as bytes: what the drivers and every instruction set share.

use super::shape::{ConvShape, Part};
use crate::nn::quant::Requant;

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
    pub(crate) fn len(&self) -> usize {
        match self {
            QOut::I8 { out, .. } => out.len(),
            QOut::I16 { out } => out.len(),
            QOut::F32 { out, .. } => out.len(),
        }
    }

    /// Stores output value `i` (channel `co`) from its sum `acc`.
    #[inline(always)]
    pub(crate) fn store(&mut self, i: usize, co: usize, acc: i32, rq: &[Requant]) {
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

/// One q8 convolution's arguments, checked by [`conv_q8`](super::conv_q8):
/// what a driver or an instruction set's own route runs on.
pub(crate) struct Conv<'c, 'o> {
    /// The shape.
    pub(crate) s: &'c ConvShape,
    /// The input parts.
    pub(crate) parts: &'c [Part<'c, i8>],
    /// OHWI weights.
    pub(crate) weights: &'c [i8],
    /// Per output channel.
    pub(crate) bias: &'c [i32],
    /// Per output channel (empty for [`QOut::F32`]).
    pub(crate) requant: &'c [Requant],
    /// The output.
    pub(crate) out: &'c mut QOut<'o>,
    /// The caller's scratch.
    pub(crate) scratch: &'c mut [i16],
}

impl<'c, 'o> Conv<'c, 'o> {
    /// The arguments as one value.
    pub(crate) fn new(
        s: &'c ConvShape,
        parts: &'c [Part<'c, i8>],
        weights: &'c [i8],
        (bias, requant): (&'c [i32], &'c [Requant]),
        out: &'c mut QOut<'o>,
        scratch: &'c mut [i16],
    ) -> Self {
        Conv {
            s,
            parts,
            weights,
            bias,
            requant,
            out,
            scratch,
        }
    }
}

/// The int16 scratch as int8 values (twice as many).
pub(crate) fn as_i8(v: &mut [i16]) -> &mut [i8] {
    // SAFETY: i8 has no alignment requirement, `2 len` i8 cover exactly the same
    // bytes, any bits are valid for both, and the borrow is exclusive.
    unsafe { core::slice::from_raw_parts_mut(v.as_mut_ptr().cast::<i8>(), 2 * v.len()) }
}
