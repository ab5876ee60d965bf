//! The q8 block on aarch64, in two versions of the same sums:
//! - [`block_sums_neon`] (every aarch64 CPU, [`crate::kernel::Kernel::Simd`]): the int8
//!   weights widened to int16 (`SXTL`) and multiplied into int32 lanes with
//!   `SMLAL`/`SMLAL2`, four products per instruction;
//! - [`block_sums_sdot`] (Armv8.2 FEAT_DotProd, [`crate::kernel::Kernel::SimdDot`]): `SDOT`
//!   multiplies 16 int8 pairs and adds them in fours into four int32 lanes, with
//!   no widening.
//!
//! Integer sums are exact (and wrap as the scalar reference's `wrapping_add`
//! does), so both give the scalar kernel's bits. The gathered columns are int16
//! (the layout every target's gather writes) holding int8 values; the `SDOT`
//! block narrows them back to int8 (`UZP1`, the low bytes) as it loads them.
//! `./scripts/aarch64-kernel-loops` counts the instructions of both inner loops.

use super::isa::{Block, Isa};
use super::portable::{chunk16, no_direct_weights, rows_block, Rows, PIXELS};
use super::shape::padded;
use crate::kernel::DotProduct;

// Every helper below calls NEON intrinsics in `unsafe` blocks on this ground: NEON
// is part of every aarch64 target's baseline, so the instructions exist on any
// CPU the core runs on (a build without it stops here).
#[cfg(not(target_feature = "neon"))]
compile_error!("the aarch64 q8 kernels need NEON (the aarch64 baseline)");
use core::arch::aarch64::{
    int16x8_t, int32x4_t, int8x16_t, vaddvq_s32, vdupq_n_s32, vget_low_s16, vget_low_s8, vld1q_s16,
    vld1q_s8, vmlal_high_s16, vmlal_s16, vmovl_high_s8, vmovl_s8, vreinterpretq_s8_s16, vuzp1q_s8,
};

/// The q8 block: the `np <= PIXELS` gathered columns of `cols` (zero padded to
/// `rp` values each) against the weight rows `w0 + j ws`, `j < nb`, into
/// `out[pixel][channel]`: [`block_sums_sdot`] with `dot`, else
/// [`block_sums_neon`].
#[inline(always)]
fn dot_block_i8(
    cols: &[i16],
    shape: (usize, usize),
    w: &[i8],
    rows: (usize, usize, usize),
    out: &mut [[i32; 4]; PIXELS],
    dot: Option<DotProduct>,
) {
    *out = match dot {
        // SAFETY: a `DotProduct` exists only where its maker vouched (through
        // `DotProduct::assume_present`) that the CPU implements FEAT_DotProd.
        Some(_) => unsafe { block_sums_sdot(cols, shape, w, rows) },
        None => block_sums_neon(cols, shape, w, rows),
    };
}

/// The aarch64 instruction set: [`NeonBlock`] for every input, the portable
/// direct kernel, no routes of its own.
pub(crate) struct Neon;

impl Isa for Neon {
    type Block = NeonBlock;
    type Unsigned = NeonBlock;
    no_direct_weights!();

    #[inline(always)]
    fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
        super::portable::dot_i8_scalar(a, b)
    }
}

/// The aarch64 block: the portable gather, [`dot_block_i8`]'s sums.
pub(crate) struct NeonBlock;

impl Block for NeonBlock {
    rows_block!(gather_i16);

    #[inline(always)]
    fn dot(w: &Rows<'_>, cols: &[i16], np: usize, (co, nb): (usize, usize), sums: &mut Self::Sums) {
        let (rl, rp) = (w.row_len, padded(w.row_len));
        dot_block_i8(cols, (rp, np), w.w, (co * rl, rl, nb), sums, w.dot);
    }
}

/// Four output channels' int32 lanes for each of the [`PIXELS`] columns.
type Lanes = [[int32x4_t; 4]; PIXELS];

/// Walks the block: for every chunk of 16 values, `step(lanes, [column of each
/// pixel], [weights of each of the four rows])`; returns the lanes' sums as
/// `out[pixel][channel]`. Arguments as [`block_sums_neon`]'s.
#[inline(always)]
fn walk(
    cols: &[i16],
    (rp, np): (usize, usize),
    w: &[i8],
    (w0, ws, nb): (usize, usize, usize),
    mut step: impl FnMut(&mut Lanes, [&[i16; 16]; PIXELS], [&[i8; 16]; 4]),
) -> [[i32; 4]; PIXELS] {
    let row = |j: usize| w0 + j.min(nb.max(1) - 1) * ws;
    let rows = [row(0), row(1), row(2), row(3)];
    let c1 = if np > 1 { rp } else { 0 };
    if c1 + rp > cols.len() || rows[3] > w.len() {
        return [[0; 4]; PIXELS];
    }
    // SAFETY: NEON (see the top of the module).
    let mut lanes = [[unsafe { vdupq_n_s32(0) }; 4]; PIXELS];
    // Every row loads its chunks straight from the weights up to `whole` (a row's
    // last chunk may run on into the next row, against the columns' zero
    // padding); past it, only the layer's last rows are short, and take
    // zero-padded copies.
    let whole = (w.len() - rows[3]).min(rp) / 16 * 16;
    let (x0s, x1s) = (&cols[..whole], &cols[c1..c1 + whole]);
    let ws = rows.map(|r| &w[r..r + whole]);
    let chunks = x0s.as_chunks::<16>().0.iter().zip(x1s.as_chunks::<16>().0);
    let weights = ws[0]
        .as_chunks::<16>()
        .0
        .iter()
        .zip(ws[1].as_chunks::<16>().0);
    let weights = weights.zip(
        ws[2]
            .as_chunks::<16>()
            .0
            .iter()
            .zip(ws[3].as_chunks::<16>().0),
    );
    for ((c0, c1), ((w0, w1), (w2, w3))) in chunks.zip(weights) {
        step(&mut lanes, [c0, c1], [w0, w1, w2, w3]);
    }
    let mut i = whole;
    while i + 16 <= rp {
        let (x0, x1) = (chunk16(cols, i), chunk16(cols, c1 + i));
        let wj = rows.map(|r| chunk16(w, r + i));
        step(&mut lanes, [&x0, &x1], [&wj[0], &wj[1], &wj[2], &wj[3]]);
        i += 16;
    }
    // SAFETY: NEON.
    lanes.map(|p| p.map(|v| unsafe { vaddvq_s32(v) }))
}

/// 16 int16 as two 8-lane vectors.
#[inline(always)]
fn load_i16(c: &[i16; 16]) -> [int16x8_t; 2] {
    // SAFETY: NEON; `c` holds 16 int16, so both 8-lane loads stay inside it.
    unsafe { [vld1q_s16(c.as_ptr()), vld1q_s16(c.as_ptr().add(8))] }
}

/// 16 int8.
#[inline(always)]
fn load_i8(w: &[i8; 16]) -> int8x16_t {
    // SAFETY: NEON; `w` holds 16 int8.
    unsafe { vld1q_s8(w.as_ptr()) }
}

/// The sums of the `np <= PIXELS` gathered columns of `cols` (zero padded to
/// `rp`, a multiple of 16, values each) against the weight rows `w0 + j ws`,
/// `j < nb`: `out[pixel][channel]`, with NEON `SMLAL`. Out-of-range arguments
/// give zeros (the callers check them first).
#[inline(always)]
fn block_sums_neon(
    cols: &[i16],
    shape: (usize, usize),
    w: &[i8],
    rows: (usize, usize, usize),
) -> [[i32; 4]; PIXELS] {
    walk(cols, shape, w, rows, |lanes, columns, weights| {
        let x = columns.map(load_i16);
        for (j, wj) in weights.into_iter().enumerate() {
            let wv = widen(load_i8(wj));
            for (lane, xp) in lanes.iter_mut().zip(&x) {
                lane[j] = mla(mla(lane[j], xp[0], wv[0]), xp[1], wv[1]);
            }
        }
    })
}

/// 16 int8 widened to two 8-lane int16 vectors (`SXTL`, `SXTL2`).
#[inline(always)]
fn widen(w: int8x16_t) -> [int16x8_t; 2] {
    // SAFETY: NEON.
    unsafe { [vmovl_s8(vget_low_s8(w)), vmovl_high_s8(w)] }
}

/// `acc + ` the products of `x` and `w` in pairs of lanes (`SMLAL`, `SMLAL2`).
#[inline(always)]
fn mla(acc: int32x4_t, x: int16x8_t, w: int16x8_t) -> int32x4_t {
    // SAFETY: NEON.
    unsafe { vmlal_high_s16(vmlal_s16(acc, vget_low_s16(x), vget_low_s16(w)), x, w) }
}

/// 16 int8 values stored as int16, narrowed to int8.
#[inline(always)]
fn narrow16(c: &[i16; 16]) -> int8x16_t {
    let [lo, hi] = load_i16(c);
    // SAFETY: NEON.
    unsafe { vuzp1q_s8(vreinterpretq_s8_s16(lo), vreinterpretq_s8_s16(hi)) }
}

/// `acc + ` the four-way int8 dot products of `a` and `b` (`SDOT`).
#[inline]
#[target_feature(enable = "neon,dotprod")]
fn sdot(mut acc: int32x4_t, a: int8x16_t, b: int8x16_t) -> int32x4_t {
    // SAFETY: `SDOT` only reads and writes these registers; the function's
    // target features (vouched for by the caller of `block_sums_sdot`) include it.
    unsafe {
        core::arch::asm!(
            "sdot {acc:v}.4s, {a:v}.16b, {b:v}.16b",
            acc = inout(vreg) acc,
            a = in(vreg) a,
            b = in(vreg) b,
            options(pure, nomem, nostack),
        );
    }
    acc
}

/// [`block_sums_neon`]'s sums with `SDOT`.
///
/// # Safety
///
/// The CPU implements FEAT_DotProd (a [`crate::kernel::DotProduct`] exists).
#[target_feature(enable = "neon,dotprod")]
unsafe fn block_sums_sdot(
    cols: &[i16],
    shape: (usize, usize),
    w: &[i8],
    rows: (usize, usize, usize),
) -> [[i32; 4]; PIXELS] {
    walk(cols, shape, w, rows, |lanes, columns, weights| {
        let x = columns.map(narrow16);
        for (j, wj) in weights.into_iter().enumerate() {
            let wv = load_i8(wj);
            for (lane, xp) in lanes.iter_mut().zip(&x) {
                lane[j] = sdot(lane[j], *xp, wv);
            }
        }
    })
}
