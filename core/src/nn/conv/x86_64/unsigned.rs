//! The unsigned block of x86-64 AVX2 ([`U8Block`]): for inputs that are all
//! `>= 0` (every layer after a ReLU), columns gathered as int8 and multiplied
//! unsigned by signed (`pmaddubsw`, 32 products per instruction), no widening.

use super::super::isa::Block;
use super::super::portable::{rows_block, Rows, PIXELS};
use super::super::rescale::HighBlock;
use super::super::shape::{ConvShape, Part};
use super::super::store::as_i8;
use super::{bytes, sums8, tail16, I16Block};

/// The unsigned block: columns gathered as int8, each zero padded to a
/// multiple of [`U8_CHUNK`] bytes, dotted by [`dot_block_u8`].
pub(crate) struct U8Block;

impl Block for U8Block {
    rows_block!();

    #[inline(always)]
    fn gather(
        shape: &ConvShape,
        inputs: &[Part<'_, i8>],
        at: (usize, usize),
        np: usize,
        cols: &mut [i16],
        _: &mut (),
    ) {
        let rl = shape.row_len();
        let rp = rl.next_multiple_of(U8_CHUNK);
        for j in 0..np {
            let c = &mut as_i8(cols)[j * rp..j * rp + rl];
            shape.gather(inputs, at.0, at.1 + j, c, 0i8, copy_i8);
        }
    }

    #[inline(always)]
    fn dot(w: &Rows<'_>, cols: &[i16], np: usize, (co, nb): (usize, usize), sums: &mut Self::Sums) {
        let rl = w.row_len;
        let rp = rl.next_multiple_of(U8_CHUNK);
        dot_block_u8(bytes(cols), (rp, np), w.w, (co * rl, rl, nb), sums);
    }

    #[inline(always)]
    fn pair_i8(block: &HighBlock, sums: &[[i32; 4]], lo: i8) -> Option<[[i8; 4]; 2]> {
        I16Block::pair_i8(block, sums, lo)
    }

    #[inline(always)]
    fn pair_i16(block: &HighBlock, sums: &[[i32; 4]]) -> Option<[[i16; 4]; 2]> {
        I16Block::pair_i16(block, sums)
    }
}

/// Values per chunk of the unsigned block ([`dot_block_u8`]): one 256-bit
/// register of int8.
pub(crate) const U8_CHUNK: usize = 32;

/// Whether every value of `data` is `>= 0` (the condition of
/// [`dot_block_u8`]): the sign bits of all values OR-ed together.
pub(crate) fn non_negative(data: &[i8]) -> bool {
    let mut any = 0u8;
    for chunk in data.chunks(64) {
        any |= chunk.iter().fold(0u8, |m, &v| m | v as u8);
    }
    any & 0x80 == 0
}

/// The q8 block ([`block_sums`](super::portable::block_sums)) for columns of int8 values in `0..=127` (`cols` as bytes,
/// each column zero padded to `rp`, a multiple of [`U8_CHUNK`]): `vpmaddubsw`
/// multiplies 32 unsigned column bytes by 32 signed weights and adds them in
/// pairs to int16, `vpmaddwd` by ones adds those pairs to int32. The int16 pair
/// sums cannot saturate: `|x w + x' w'| <= 2 * 127 * 128 = 32,512 < 2^15` for
/// `0 <= x <= 127` and any int8 `w`, so the sums are exact, the scalar kernel's
/// bits (integer additions in another order). No widening of the columns or the
/// weights, half the bytes gathered, 32 products per multiply instead of 16.
#[inline(always)]
fn dot_block_u8(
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

/// `dst.copy_from_slice(src)` over the shorter of the two: the q8 gather of int8
/// columns (x86-64 AVX2). A run is a few dozen bytes, where a call to `memcpy`
/// costs more than the copy, so runs up to 64 bytes are two overlapping moves of
/// the largest size that fits (no loop: LLVM turns a loop of moves into a
/// `memcpy` call).
#[inline(always)]
pub(crate) fn copy_i8(dst: &mut [i8], src: &[i8]) {
    let n = dst.len().min(src.len());
    let (dst, src) = (&mut dst[..n], &src[..n]);
    /// The first and the last `K` values (overlapping where `n < 2 K`).
    #[inline(always)]
    fn ends<const K: usize>(dst: &mut [i8], src: &[i8]) {
        let n = dst.len();
        let head: [i8; K] = src[..K].try_into().unwrap_or([0; K]);
        let tail: [i8; K] = src[n - K..].try_into().unwrap_or([0; K]);
        dst[..K].copy_from_slice(&head);
        dst[n - K..].copy_from_slice(&tail);
    }
    match n {
        32..=64 => ends::<32>(dst, src),
        16..=31 => ends::<16>(dst, src),
        8..=15 => ends::<8>(dst, src),
        4..=7 => ends::<4>(dst, src),
        0..=3 => {
            for (d, &s) in dst.iter_mut().zip(src) {
                *d = s;
            }
        }
        _ => dst.copy_from_slice(src),
    }
}
