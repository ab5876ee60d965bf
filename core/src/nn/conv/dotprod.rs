//! The q8 block on aarch64's int8 dot-product instruction (`SDOT`, Armv8.2
//! FEAT_DotProd), for [`crate::Kernel::SimdDot`]: each `SDOT` multiplies 16 int8
//! pairs and adds them in fours into four int32 lanes, where the portable NEON
//! block ([`super::x86_neon`]) widens both operands to int16 first and takes
//! several instructions for the same 16 products. Integer sums are exact (and
//! wrap as the scalar reference's `wrapping_add` does), so the bits are the same.
//!
//! The gathered columns are int16 (the layout every target's gather writes) holding
//! int8 values; the block narrows them back to int8 (`UZP1`, the low bytes) as it
//! loads them.

use super::PIXELS;
use core::arch::aarch64::{
    int32x4_t, int8x16_t, vaddvq_s32, vdupq_n_s32, vld1q_s16, vld1q_s8, vreinterpretq_s8_s16,
    vuzp1q_s8,
};

/// 16 int8 of `w` from `off`, zero padded past its end.
#[inline(always)]
fn weights16(w: &[i8], off: usize) -> [i8; 16] {
    match w.get(off..off + 16) {
        Some(v) => v.try_into().unwrap_or([0; 16]),
        None => {
            let mut a = [0i8; 16];
            if off < w.len() {
                let n = (w.len() - off).min(16);
                a[..n].copy_from_slice(&w[off..off + n]);
            }
            a
        }
    }
}

/// 16 gathered values of `c` from `i` (int8 values stored as int16; the caller
/// checked `i + 16 <= c.len()`), narrowed to int8.
#[inline]
#[target_feature(enable = "neon")]
fn columns16(c: &[i16], i: usize) -> int8x16_t {
    let a: [i16; 16] = c
        .get(i..i + 16)
        .and_then(|v| v.try_into().ok())
        .unwrap_or([0; 16]);
    // SAFETY: `a` holds 16 int16, so both 8-lane loads stay inside it.
    let (lo, hi) = unsafe { (vld1q_s16(a.as_ptr()), vld1q_s16(a.as_ptr().add(8))) };
    vuzp1q_s8(vreinterpretq_s8_s16(lo), vreinterpretq_s8_s16(hi))
}

/// `acc + ` the four-way int8 dot products of `a` and `b` (`SDOT`).
#[inline]
#[target_feature(enable = "neon,dotprod")]
fn sdot(mut acc: int32x4_t, a: int8x16_t, b: int8x16_t) -> int32x4_t {
    // SAFETY: `SDOT` only reads and writes these registers; the function's
    // target features (vouched for by the caller of `block_sums`) include it.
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

/// The sums of the `np <= PIXELS` gathered columns of `cols` (zero padded to
/// `rp`, a multiple of 16, values each) against the weight rows `w0 + j ws`,
/// `j < nb`: `out[pixel][channel]`, as [`super::x86_neon`]'s block. Out-of-range
/// arguments give zeros (the callers check them first).
///
/// # Safety
///
/// The CPU implements FEAT_DotProd (a [`crate::DotProduct`] exists).
#[target_feature(enable = "neon,dotprod")]
pub(super) unsafe fn block_sums(
    cols: &[i16],
    (rp, np): (usize, usize),
    w: &[i8],
    (w0, ws, nb): (usize, usize, usize),
) -> [[i32; 4]; PIXELS] {
    let row = |j: usize| w0 + j.min(nb.max(1) - 1) * ws;
    let rows = [row(0), row(1), row(2), row(3)];
    let c1 = if np > 1 { rp } else { 0 };
    if c1 + rp > cols.len() || rows[3] > w.len() {
        return [[0; 4]; PIXELS];
    }
    let mut a = [vdupq_n_s32(0); 4];
    let mut b = [vdupq_n_s32(0); 4];
    let mut i = 0;
    while i + 16 <= rp {
        let (x0, x1) = (columns16(cols, i), columns16(cols, c1 + i));
        for j in 0..4 {
            let wv = weights16(w, rows[j] + i);
            // SAFETY: `wv` holds 16 int8.
            let wv = unsafe { vld1q_s8(wv.as_ptr()) };
            a[j] = sdot(a[j], x0, wv);
            b[j] = sdot(b[j], x1, wv);
        }
        i += 16;
    }
    [a.map(|v| vaddvq_s32(v)), b.map(|v| vaddvq_s32(v))]
}
