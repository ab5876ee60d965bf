//! The q8 SIMD dot products of x86-64 (and of every target without a module of
//! its own, in `wide`'s portable form): int8 widened to `wide::i16x16`,
//! multiplied and added in pairs (`pmaddwd`), four output channels per gathered
//! column. With AVX2, inputs that are all `>= 0` take [`dot_block_u8`] instead:
//! int8 columns times int8 weights, unsigned by signed (`pmaddubsw`), no
//! widening.

use super::{chunk16, PIXELS};
use crate::kernel::DotProduct;

/// 16 int8 from `w[off..]` widened to i16, zero padded past the end of `w`.
#[inline(always)]
fn ld_i8(w: &[i8], off: usize) -> wide::i16x16 {
    wide::i16x16::from_i8x16(wide::i8x16::new(tail16(w, off)))
}

/// Byte shuffles that move the last `n` of 16 bytes to the front and zero the
/// rest: `SHIFT[16 - n..32 - n]` (`pshufb` zeroes a lane whose index has its top
/// bit set).
#[cfg(all(target_arch = "x86_64", target_feature = "ssse3"))]
static SHIFT: [i8; 32] = [
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, -128, -128, -128, -128, -128, -128, -128,
    -128, -128, -128, -128, -128, -128, -128, -128, -128,
];

/// [`chunk16`] of int8: the 16 values of `w` from `off`, zero past its end. A
/// chunk that runs past the end (a layer's last weight row) is the slice's last
/// 16 bytes shifted by one `pshufb` on x86-64, where a copy into a zeroed array
/// stalls the load that reads it back (store forwarding; 4 % of a tiny q8
/// inference was that stall).
#[inline(always)]
fn tail16(w: &[i8], off: usize) -> [i8; 16] {
    #[cfg(all(target_arch = "x86_64", target_feature = "ssse3"))]
    if w.get(off..off + 16).is_none() && off <= w.len() && w.len() >= 16 {
        // `n < 16` values left: lane `j < n` takes byte `16 - n + j` of the last 16.
        let n = w.len() - off;
        let last = &w[w.len() - 16..];
        let mask = &SHIFT[16 - n..32 - n];
        use core::arch::x86_64::{__m128i, _mm_loadu_si128, _mm_shuffle_epi8};
        // SAFETY: `last` and `mask` are 16 readable bytes each (unaligned loads),
        // SSSE3 is enabled for this build (the cfg), and every bit pattern is a
        // valid `[i8; 16]`.
        return unsafe {
            let v = _mm_loadu_si128(last.as_ptr().cast::<__m128i>());
            let m = _mm_loadu_si128(mask.as_ptr().cast::<__m128i>());
            core::mem::transmute::<__m128i, [i8; 16]>(_mm_shuffle_epi8(v, m))
        };
    }
    chunk16(w, off)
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

/// Values per chunk of the unsigned block ([`dot_block_u8`]): one 256-bit
/// register of int8.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
pub(super) const U8_CHUNK: usize = 32;

/// Whether every value of `data` is `>= 0` (the condition of
/// [`dot_block_u8`]): the sign bits of all values OR-ed together.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
pub(super) fn non_negative(data: &[i8]) -> bool {
    let mut any = 0u8;
    for chunk in data.chunks(64) {
        any |= chunk.iter().fold(0u8, |m, &v| m | v as u8);
    }
    any & 0x80 == 0
}

/// [`dot_block_i8`] for columns of int8 values in `0..=127` (`cols` as bytes,
/// each column zero padded to `rp`, a multiple of [`U8_CHUNK`]): `vpmaddubsw`
/// multiplies 32 unsigned column bytes by 32 signed weights and adds them in
/// pairs to int16, `vpmaddwd` by ones adds those pairs to int32. The int16 pair
/// sums cannot saturate: `|x w + x' w'| <= 2 * 127 * 128 = 32,512 < 2^15` for
/// `0 <= x <= 127` and any int8 `w`, so the sums are exact, the scalar kernel's
/// bits (integer additions in another order). No widening of the columns or the
/// weights, half the bytes gathered, 32 products per multiply instead of 16.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
pub(super) fn dot_block_u8(
    cols: &[i8],
    (rp, np): (usize, usize),
    w: &[i8],
    (w0, ws, nb): (usize, usize, usize),
    out: &mut [[i32; 4]; PIXELS],
) {
    use core::arch::x86_64::{
        __m256i, _mm256_add_epi32, _mm256_loadu_si256, _mm256_madd_epi16, _mm256_maddubs_epi16,
        _mm256_set1_epi16, _mm256_setzero_si256,
    };
    let row = |j: usize| w0 + j.min(nb - 1) * ws;
    let rows = [row(0), row(1), row(2), row(3)];
    let c1 = if np > 1 { rp } else { 0 };
    if c1 + rp > cols.len() || rows[3] > w.len() || !rp.is_multiple_of(U8_CHUNK) {
        *out = [[0; 4]; PIXELS];
        return;
    }
    // SAFETY (every intrinsic below): AVX2 is enabled for this build (the cfg),
    // and each load reads the 32 bytes of the slice `s[at..at + 32]` (indexed,
    // so checked; in bounds by the loops' limits, `rp` a multiple of 32).
    let ld = |s: &[i8], at: usize| unsafe { _mm256_loadu_si256(s[at..at + 32].as_ptr().cast()) };
    let ones = unsafe { _mm256_set1_epi16(1) };
    let mac = |acc: __m256i, x: __m256i, wv: __m256i| unsafe {
        _mm256_add_epi32(acc, _mm256_madd_epi16(_mm256_maddubs_epi16(x, wv), ones))
    };
    let zero = unsafe { _mm256_setzero_si256() };
    let (mut a, mut b) = ([zero; 4], [zero; 4]);
    // Chunks whose 32 weights lie inside `w` for all four rows load from it (a
    // chunk may run on into the next row, against the columns' zero padding);
    // only the layer's last rows' last chunks come zero-padded (`tail32`).
    let whole = (w.len() - rows[3]).min(rp) / U8_CHUNK * U8_CHUNK;
    let (x0s, x1s) = (&cols[..rp], &cols[c1..c1 + rp]);
    let wr = |j: usize| &w[rows[j]..rows[j] + whole];
    // Zipped fixed-size chunks: no bounds checks inside the loop.
    fn chunks(s: &[i8]) -> core::slice::ChunksExact<'_, i8> {
        s.chunks_exact(U8_CHUNK)
    }
    let x = chunks(&x0s[..whole]).zip(chunks(&x1s[..whole]));
    let wv = chunks(wr(0))
        .zip(chunks(wr(1)))
        .zip(chunks(wr(2)).zip(chunks(wr(3))));
    for ((x0, x1), ((w0, w1), (w2, w3))) in x.zip(wv) {
        let (x0, x1) = (ld(x0, 0), ld(x1, 0));
        for (j, wj) in [w0, w1, w2, w3].into_iter().enumerate() {
            let wv = ld(wj, 0);
            a[j] = mac(a[j], x0, wv);
            b[j] = mac(b[j], x1, wv);
        }
    }
    let mut i = whole;
    while i < rp {
        let (x0, x1) = (ld(x0s, i), ld(x1s, i));
        for j in 0..4 {
            let wv = tail32(w, rows[j] + i);
            a[j] = mac(a[j], x0, wv);
            b[j] = mac(b[j], x1, wv);
        }
        i += U8_CHUNK;
    }
    // SAFETY: `__m256i` and `wide::i32x8` are both 32 plain bytes.
    let v = |x: __m256i| -> wide::i32x8 { unsafe { core::mem::transmute(x) } };
    *out = sums8(a.map(v), b.map(v));
}

/// The 32 int8 of `w` from `off`, zero past its end, as one register (two
/// [`tail16`] halves joined in registers, not through memory).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
fn tail32(w: &[i8], off: usize) -> core::arch::x86_64::__m256i {
    use core::arch::x86_64::{__m128i, _mm256_castsi128_si256, _mm256_inserti128_si256};
    // SAFETY: `[i8; 16]` and `__m128i` are both 16 plain bytes; AVX2 is enabled
    // for this build (the cfg).
    unsafe {
        let lo: __m128i = core::mem::transmute(tail16(w, off));
        let hi: __m128i = core::mem::transmute(tail16(w, off + 16));
        _mm256_inserti128_si256(_mm256_castsi128_si256(lo), hi, 1)
    }
}

/// Lane masks: `KEEP_LAST[k..k + 16]` keeps the last `k` of 16 bytes.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
static KEEP_LAST: [i8; 32] = [
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1,
    -1, -1, -1, -1,
];

/// `sum a[i] b[i]` over the shorter of two int8 slices, exact (wrapping int32, as
/// [`super::dot_i8_scalar`]): 16 values per `pmaddwd` step, and a last partial
/// chunk as the last 16 values of both with the ones already counted masked to
/// zero in `b` (no scalar tail). The direct kernel's kernel rows (24 values for
/// the 8-channel heads).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
pub(super) fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
    use wide::{i16x16, i32x8, i8x16};
    let n = a.len().min(b.len());
    if n < 16 {
        return super::dot_i8_scalar(a, b);
    }
    let (a, b) = (&a[..n], &b[..n]);
    let ld =
        |s: &[i8], at: usize| -> i8x16 { i8x16::new(s[at..at + 16].try_into().unwrap_or([0; 16])) };
    let mac = |x: i8x16, y: i8x16| i16x16::from_i8x16(x).dot(i16x16::from_i8x16(y));
    let mut acc = i32x8::ZERO;
    let mut i = 0;
    while i + 16 <= n {
        acc += mac(ld(a, i), ld(b, i));
        i += 16;
    }
    if i < n {
        let k = n - i;
        let keep = i8x16::new(KEEP_LAST[k..k + 16].try_into().unwrap_or([0; 16]));
        acc += mac(ld(a, n - 16), ld(b, n - 16) & keep);
    }
    acc.reduce_add()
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

#[cfg(test)]
mod tests {
    use super::{chunk16, tail16};

    /// The masked tail: every length up to 70 against the scalar sum, with
    /// extreme values (the int16 pair sums at their widest). `dot_i8` exists in
    /// AVX2 builds (this workspace's x86-64-v3; a default x86-64 build, such as the
    /// published crate's own, has only the scalar sum).
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    #[test]
    fn dot_i8_is_the_scalar_sum() {
        use super::dot_i8;
        let a: [i8; 70] = core::array::from_fn(|i| {
            if i % 3 == 0 {
                -128
            } else {
                (i as i8 * 53) ^ 77
            }
        });
        let b: [i8; 70] = core::array::from_fn(|i| {
            if i % 2 == 0 {
                -128
            } else {
                (i as i8 * 29) ^ -3
            }
        });
        for n in 0..=a.len() {
            let want: i32 = a[..n]
                .iter()
                .zip(&b[..n])
                .map(|(&x, &y)| x as i32 * y as i32)
                .sum();
            assert_eq!(dot_i8(&a[..n], &b[..n]), want, "n {n}");
            assert_eq!(dot_i8(&a[..n], &b), want, "n {n}, longer b");
        }
    }

    /// The shuffled tail is the zero-padded copy, for every offset of every
    /// length up to 40 (in, at and past the end).
    #[test]
    fn tail16_is_the_zero_padded_chunk() {
        let all: [i8; 40] = core::array::from_fn(|i| (i as i8 * 37) ^ -91);
        for len in 0..=all.len() {
            let w = &all[..len];
            for off in 0..len + 20 {
                assert_eq!(tail16(w, off), chunk16(w, off), "len {len} off {off}");
            }
        }
    }
}
