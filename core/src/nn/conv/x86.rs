//! The q8 SIMD dot products of x86-64 (and of every target without a module of
//! its own, in `wide`'s portable form): int8 widened to `wide::i16x16`,
//! multiplied and added in pairs (`pmaddwd`), four output channels per gathered
//! column.

use super::{chunk16, PIXELS};
use crate::kernel::DotProduct;

/// 16 int8 from `w[off..]` widened to i16, zero padded past the end of `w`.
#[inline(always)]
fn ld_i8(w: &[i8], off: usize) -> wide::i16x16 {
    wide::i16x16::from_i8x16(wide::i8x16::new(chunk16(w, off)))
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

/// The q8 block: the `np <= PIXELS` gathered columns of `cols` (zero padded to
/// `rp` values each) against the weight rows `w0 + j ws`, `j < nb`, into
/// `out[pixel][channel]`: `i16x16` multiply-add pairs (`pmaddwd`), i32 lanes,
/// exact. `dot` selects nothing here (there is no int8 dot product to use).
#[inline(always)]
pub(super) fn dot_block_i8(
    cols: &[i16],
    (rp, np): (usize, usize),
    w: &[i8],
    (w0, ws, nb): (usize, usize, usize),
    out: &mut [[i32; 4]; PIXELS],
    _dot: Option<DotProduct>,
) {
    *out = block_sums(cols, rp, np, w, w0, ws, nb);
}

/// [`dot_block_i8`]'s sums, returned.
#[inline(always)]
fn block_sums(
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
            ld_i8(w, r0 + i),
            ld_i8(w, r1 + i),
            ld_i8(w, r2 + i),
            ld_i8(w, r3 + i),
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
    sums8([a0, a1, a2, a3], [b0, b1, b2, b3])
}

/// The eight horizontal sums of two pixels' four channel accumulators,
/// `[pixel][channel]`: on AVX2 a `vphaddd` tree and one cross-lane add (10
/// instructions instead of eight separate reductions, about 50). Integer
/// additions in another order: the same wrapping sums, bit for bit.
#[inline(always)]
fn sums8(a: [wide::i32x8; 4], b: [wide::i32x8; 4]) -> [[i32; 4]; PIXELS] {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    {
        use core::arch::x86_64::{
            __m256i, _mm256_add_epi32, _mm256_hadd_epi32, _mm256_permute2x128_si256,
        };
        // SAFETY (all three): `i32x8`, `__m256i` and `[[i32; 4]; 2]` are 32 plain
        // bytes each (every bit pattern valid), and AVX2 is enabled for this build
        // (the cfg above).
        let v = |x: wide::i32x8| -> __m256i { unsafe { core::mem::transmute(x) } };
        let s: __m256i = unsafe {
            // Per 128-bit lane: [sum a0, sum a1, sum a2, sum a3] of that lane's halves.
            let pa = _mm256_hadd_epi32(
                _mm256_hadd_epi32(v(a[0]), v(a[1])),
                _mm256_hadd_epi32(v(a[2]), v(a[3])),
            );
            let pb = _mm256_hadd_epi32(
                _mm256_hadd_epi32(v(b[0]), v(b[1])),
                _mm256_hadd_epi32(v(b[2]), v(b[3])),
            );
            // [a low lane | b low lane] + [a high lane | b high lane].
            _mm256_add_epi32(
                _mm256_permute2x128_si256(pa, pb, 0x20),
                _mm256_permute2x128_si256(pa, pb, 0x31),
            )
        };
        unsafe { core::mem::transmute::<__m256i, [[i32; 4]; PIXELS]>(s) }
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    {
        let r = |x: [wide::i32x8; 4]| x.map(|v| v.reduce_add());
        [r(a), r(b)]
    }
}
