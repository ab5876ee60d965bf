//! The portable q8 kernels, for every target, the reference the instruction
//! sets' own are tested against besides the scalar loops:
//! - [`dot_i8_scalar`], the exact int8 dot product;
//! - [`PortableBlock`], the block driver's block on `wide`'s 16-lane integers
//!   (int8 widened to `i16x16`, multiplied and added in pairs), two pixels by
//!   four output channels, whose algorithm ([`block_sums`]) x86-64 runs with
//!   faster loads and sums of its own ([`Lanes`]);
//! - [`Portable`], the instruction set of targets without a folder of their
//!   own (RISC-V, WebAssembly, x86-64 without AVX2): that block, the scalar
//!   dot product, no routes of its own.

use super::isa::{Block, Isa};
use super::shape::{padded, ConvShape, Part};
use crate::kernel::DotProduct;

/// Pixels per block of [`PortableBlock`] (and of the x86-64 and aarch64 blocks).
pub(crate) const PIXELS: usize = 2;

/// Portable scalar dot, the tail of every fast version.
#[inline(always)]
pub(crate) fn dot_i8_scalar(a: &[i8], b: &[i8]) -> i32 {
    let mut acc = 0i32;
    for (x, y) in a.iter().zip(b) {
        acc = acc.wrapping_add(*x as i32 * *y as i32);
    }
    acc
}

/// How [`block_sums`] loads the last weight chunk of a layer and adds up its
/// lanes: [`Plain`] here, `pshufb` and `vphaddd` on x86-64 AVX2.
pub(crate) trait Lanes {
    /// The 16 values of `w` from `off`, zero past its end.
    fn tail16(w: &[i8], off: usize) -> [i8; 16];
    /// The eight horizontal sums of two pixels' four channel accumulators,
    /// `[pixel][channel]`.
    fn sums8(a: [wide::i32x8; 4], b: [wide::i32x8; 4]) -> [[i32; 4]; PIXELS];
}

/// [`Lanes`] in portable code.
pub(crate) struct Plain;

impl Lanes for Plain {
    #[inline(always)]
    fn tail16(w: &[i8], off: usize) -> [i8; 16] {
        chunk16(w, off)
    }

    #[inline(always)]
    fn sums8(a: [wide::i32x8; 4], b: [wide::i32x8; 4]) -> [[i32; 4]; PIXELS] {
        let r = |x: [wide::i32x8; 4]| x.map(|v| v.reduce_add());
        [r(a), r(b)]
    }
}

/// Gathers `np` int16 columns of `shape` from `at` on into `cols`, one slot of
/// `padded(row_len)` values per pixel: the gather of [`PortableBlock`] and of
/// the x86-64 and aarch64 blocks.
#[inline(always)]
pub(crate) fn gather_i16(
    shape: &ConvShape,
    inputs: &[Part<'_, i8>],
    at: (usize, usize),
    np: usize,
    cols: &mut [i16],
) {
    let rl = shape.row_len();
    let rp = padded(rl);
    for j in 0..np {
        let c = &mut cols[j * rp..j * rp + rl];
        shape.gather(inputs, at.0, at.1 + j, c, 0i16, widen_i8);
    }
}

/// A convolution's weights as they are, with their row length and the CPU's
/// int8 dot-product instruction if the caller has one (aarch64 `SDOT`).
pub(crate) struct Rows<'a> {
    /// `cout` rows of `row_len` values.
    pub(crate) w: &'a [i8],
    /// Values per row (`kh * kw * cin`).
    pub(crate) row_len: usize,
    /// The dot-product instruction, for the blocks that use it (aarch64's;
    /// unread elsewhere).
    #[allow(dead_code)]
    pub(crate) dot: Option<DotProduct>,
}

/// The items of a [`Block`] of [`PIXELS`] pixels whose weights are [`Rows`]
/// and whose gather keeps nothing from one block to the next: the portable,
/// x86-64 and aarch64 blocks, which differ in their dot product (and the
/// unsigned block in its gather). `rows_block!(gather_i16)` adds the int16
/// gather ([`gather_i16`]).
macro_rules! rows_block {
    (gather_i16) => {
        $crate::nn::conv::portable::rows_block!();

        #[inline(always)]
        fn gather(
            shape: &$crate::nn::conv::shape::ConvShape,
            inputs: &[$crate::nn::conv::shape::Part<'_, i8>],
            at: (usize, usize),
            np: usize,
            cols: &mut [i16],
            _: &mut (),
        ) {
            $crate::nn::conv::portable::gather_i16(shape, inputs, at, np, cols);
        }
    };
    () => {
        const PIXELS: usize = $crate::nn::conv::portable::PIXELS;
        type Sums = [[i32; 4]; $crate::nn::conv::portable::PIXELS];
        type Weights<'a> = $crate::nn::conv::portable::Rows<'a>;
        type Row = ();

        #[inline(always)]
        fn zero_sums() -> Self::Sums {
            [[0; 4]; $crate::nn::conv::portable::PIXELS]
        }

        #[inline(always)]
        fn new_row() {}

        #[inline(always)]
        fn weights<'a>(
            w: &'a [i8],
            s: &$crate::nn::conv::shape::ConvShape,
            _: usize,
            _: &'a mut [i16],
            dot: Option<$crate::kernel::DotProduct>,
        ) -> $crate::nn::conv::portable::Rows<'a> {
            let row_len = s.row_len();
            $crate::nn::conv::portable::Rows { w, row_len, dot }
        }
    };
}
// Named by the x86-64 and aarch64 folders (unused where they are not built).
#[allow(unused_imports)]
pub(crate) use rows_block;

/// The items of an [`Isa`] without weights widened for the direct kernel.
macro_rules! no_direct_weights {
    () => {
        type DirectWeights<'a> = ();

        #[inline(always)]
        fn direct_weights(
            _: &[i8],
            _: &$crate::nn::conv::shape::ConvShape,
            _: usize,
            _: &mut [i16],
        ) -> Option<()> {
            None
        }

        #[inline(always)]
        fn direct_row(_: &(), _: usize, _: usize, _: &[i8]) -> Option<i32> {
            None
        }
    };
}
// Named by the x86-64 and aarch64 folders (unused where they are not built).
#[allow(unused_imports)]
pub(crate) use no_direct_weights;

/// The portable block: [`gather_i16`] and [`block_sums`] on [`Plain`].
pub(crate) struct PortableBlock;

impl Block for PortableBlock {
    rows_block!(gather_i16);

    #[inline(always)]
    fn dot(w: &Rows<'_>, cols: &[i16], np: usize, (co, nb): (usize, usize), sums: &mut Self::Sums) {
        let (rl, rp) = (w.row_len, padded(w.row_len));
        *sums = block_sums::<Plain>(cols, rp, np, w.w, co * rl, rl, nb);
    }
}

/// The instruction set of targets without a folder of their own (unused, so
/// allowed to be dead, where the target has one).
#[allow(dead_code)]
pub(crate) struct Portable;

impl Isa for Portable {
    type Block = PortableBlock;
    type Unsigned = PortableBlock;
    no_direct_weights!();

    #[inline(always)]
    fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
        dot_i8_scalar(a, b)
    }
}

/// The q8 block: the `np <= PIXELS` gathered int16 columns of `cols` (zero
/// padded to `rp` values each) against the weight rows `w0 + j ws`, `j < nb`,
/// as `[pixel][channel]`: `i16x16` multiply-add pairs (`pmaddwd` on x86-64),
/// i32 lanes, exact. `H` loads a weight chunk that runs past the weights and
/// adds up the lanes ([`Lanes`]).
#[inline(always)]
pub(crate) fn block_sums<H: Lanes>(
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
    if c1 + rp > cols.len() || r3 > w.len() {
        return [[0; 4]; PIXELS];
    }
    // Chunks of 16 inside every row's weights load straight from them (a row's
    // last chunk may run on into the next row, against the columns' zero
    // padding); only the layer's last rows, whose chunks would pass the end of
    // the weights, take zero-padded copies for their last chunks.
    let whole = (w.len() - r3).min(rp) / 16 * 16;
    let mut i = whole;
    while i < rp {
        let (x0, x1) = (ld_i16(cols, i), ld_i16(cols, c1 + i));
        let ws_ = [
            ld_i8::<H>(w, r0 + i),
            ld_i8::<H>(w, r1 + i),
            ld_i8::<H>(w, r2 + i),
            ld_i8::<H>(w, r3 + i),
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
    let rp = whole;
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
    H::sums8([a0, a1, a2, a3], [b0, b1, b2, b3])
}

/// 16 int8 from `w[off..]` widened to i16, zero padded past the end of `w`.
#[inline(always)]
fn ld_i8<H: Lanes>(w: &[i8], off: usize) -> wide::i16x16 {
    wide::i16x16::from_i8x16(wide::i8x16::new(H::tail16(w, off)))
}

/// 16 int8 at `s[i..]` (in bounds by the caller's check) widened to i16.
#[inline(always)]
fn ld16(s: &[i8], i: usize) -> wide::i16x16 {
    let a: [i8; 16] = s[i..i + 16].try_into().unwrap_or([0; 16]);
    wide::i16x16::from_i8x16(wide::i8x16::new(a))
}

/// 16 int16 at `s[i..]`, zero padded past the end.
#[inline(always)]
fn ld_i16(s: &[i16], i: usize) -> wide::i16x16 {
    wide::i16x16::new(chunk16(s, i))
}

/// `dst[i] = src[i] as i16` over the shorter of the two, 16 values per step; a
/// run of 16 or more ends on one more step over its last 16 values (overlapping
/// the one before) instead of a value at a time (the q8 gather's conversion of a
/// run of int8 inputs).
#[inline(always)]
pub(crate) fn widen_i8(dst: &mut [i16], src: &[i8]) {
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

/// The 16 values of `s` from `off`, zero (`T::default()`) past its end: the
/// SIMD blocks' loads of a chunk that may run past a slice.
#[inline(always)]
pub(crate) fn chunk16<T: Copy + Default>(s: &[T], off: usize) -> [T; 16] {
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
