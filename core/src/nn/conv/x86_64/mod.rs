//! The q8 kernels of x86-64 with AVX2 (this workspace builds for x86-64-v3):
//! - [`I16Block`]: the portable block's algorithm
//!   ([`block_sums`](super::portable::block_sums)) with a `pshufb` for the
//!   layer's last weight chunk and a `vphaddd` tree for the sums, and two
//!   pixels' outputs rescaled in one register ([`rescale_lanes`]);
//! - [`U8Block`]: for inputs that are all `>= 0` (every layer after a ReLU),
//!   int8 columns times int8 weights, unsigned by signed (`pmaddubsw`), no
//!   widening;
//! - `lanes`: each SIMD lane one output channel (4-24 channels), and `strip`,
//!   the same lanes fed from a strip of input rows: [`Avx2`]'s own routes;
//! - the direct kernel's dot product with a masked last chunk.
//!
//! Integer sums are exact, so every kernel gives the scalar reference's bits.

mod lanes;
mod strip;
mod unsigned;

pub(crate) use strip::scratch_len as strip_len;
use unsigned::{copy_i8, non_negative, U8Block};

use super::isa::{Block, Isa, Q8Route};
use super::portable::{no_direct_weights, rows_block, Lanes, Rows, PIXELS};
use super::rescale::HighBlock;
use super::shape::{padded, ConvShape, Part};
use super::store::Conv;
use crate::error::Error;
use crate::nn::quant::Requant;
use core::arch::x86_64::__m256i;

/// The x86-64 AVX2 instruction set.
pub(crate) struct Avx2;

impl Isa for Avx2 {
    type Block = I16Block;
    type Unsigned = U8Block;
    no_direct_weights!();

    /// The scratch is larger on x86-64 anyway (the strip's,
    /// `engine::conv_scratch::max_strip`) and holds the band of the tiny depth GRU's 80
    /// channels without growing.
    const BAND_CHANNELS: usize = 96;

    #[inline(always)]
    fn takes_unsigned(parts: &[Part<'_, i8>]) -> bool {
        parts.iter().all(|p| non_negative(p.data))
    }

    #[inline(always)]
    fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
        dot_i8(a, b)
    }

    #[inline(always)]
    fn own_route(
        s: &ConvShape,
        parts: &[Part<'_, i8>],
        requant: &[Requant],
        float: bool,
        scratch: usize,
    ) -> Option<Q8Route> {
        if strip::takes_strip(s, requant, float, scratch) {
            return Some(Q8Route::Strip);
        }
        lanes::takes_gathered(s, parts, requant, float, scratch).then_some(Q8Route::Lanes)
    }

    fn run_own(route: Q8Route, c: Conv<'_, '_>) -> Result<bool, Error> {
        let float = matches!(c.out, super::store::QOut::F32 { .. });
        let (s, parts, rq, n) = (c.s, c.parts, c.requant, c.scratch.len());
        let (w, b) = (c.weights, c.bias);
        match route {
            Q8Route::Strip if strip::takes_strip(s, rq, float, n) => {
                let unsigned = Self::takes_unsigned(parts);
                Ok(strip::conv_q8_strip(
                    s,
                    parts,
                    w,
                    (b, rq),
                    unsigned,
                    c.out,
                    c.scratch,
                ))
            }
            Q8Route::Lanes if lanes::takes_gathered(s, parts, rq, float, n) => {
                lanes::conv_q8_lanes(s, parts, w, b, rq, c.out, c.scratch);
                Ok(true)
            }
            _ => Ok(false),
        }
    }
}

/// The int16 block: the portable block with [`Avx2Lanes`], and two pixels'
/// outputs rescaled at once.
pub(crate) struct I16Block;

impl Block for I16Block {
    rows_block!(gather_i16);

    #[inline(always)]
    fn dot(w: &Rows<'_>, cols: &[i16], np: usize, (co, nb): (usize, usize), sums: &mut Self::Sums) {
        let (rl, rp) = (w.row_len, padded(w.row_len));
        *sums = super::portable::block_sums::<Avx2Lanes>(cols, rp, np, w.w, co * rl, rl, nb);
    }

    #[inline(always)]
    fn pair_i8(block: &HighBlock, sums: &[[i32; 4]], lo: i8) -> Option<[[i8; 4]; 2]> {
        match sums {
            [s0, s1] => Some(i8_pair(block, [*s0, *s1], lo)),
            _ => None,
        }
    }

    #[inline(always)]
    fn pair_i16(block: &HighBlock, sums: &[[i32; 4]]) -> Option<[[i16; 4]; 2]> {
        match sums {
            [s0, s1] => Some(i16_pair(block, [*s0, *s1])),
            _ => None,
        }
    }
}

/// The int16 scratch read as int8 values (twice as many).
pub(crate) fn bytes(v: &[i16]) -> &[i8] {
    // SAFETY: i8 has no alignment requirement, `2 len` i8 cover exactly the
    // same bytes, and any bits are valid for both.
    unsafe { core::slice::from_raw_parts(v.as_ptr().cast::<i8>(), 2 * v.len()) }
}

/// [`Lanes`] on AVX2: the last chunk by `pshufb` ([`tail16`]), the sums by
/// `vphaddd` ([`sums8`]).
pub(crate) struct Avx2Lanes;

impl Lanes for Avx2Lanes {
    #[inline(always)]
    fn tail16(w: &[i8], off: usize) -> [i8; 16] {
        tail16(w, off)
    }

    #[inline(always)]
    fn sums8(a: [wide::i32x8; 4], b: [wide::i32x8; 4]) -> [[i32; 4]; PIXELS] {
        sums8(a, b)
    }
}

/// Byte shuffles that move the last `n` of 16 bytes to the front and zero the
/// rest: `SHIFT[16 - n..32 - n]` (`pshufb` zeroes a lane whose index has its top
/// bit set).
static SHIFT: [i8; 32] = [
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, -128, -128, -128, -128, -128, -128, -128,
    -128, -128, -128, -128, -128, -128, -128, -128, -128,
];

/// [`chunk16`](super::portable::chunk16) of int8: the 16 values of `w` from `off`, zero past its end. A
/// chunk that runs past the end (a layer's last weight row) is the slice's last
/// 16 bytes shifted by one `pshufb` on x86-64, where a copy into a zeroed array
/// stalls the load that reads it back (store forwarding).
#[inline(always)]
fn tail16(w: &[i8], off: usize) -> [i8; 16] {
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
    super::portable::chunk16(w, off)
}

/// Lane masks: `KEEP_LAST[k..k + 16]` keeps the last `k` of 16 bytes.
static KEEP_LAST: [i8; 32] = [
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1,
    -1, -1, -1, -1,
];

/// `sum a[i] b[i]` over the shorter of two int8 slices, exact (wrapping int32, as
/// [`dot_i8_scalar`](super::portable::dot_i8_scalar)): 16 values per `pmaddwd` step, and a last partial
/// chunk as the last 16 values of both with the ones already counted masked to
/// zero in `b` (no scalar tail). The direct kernel's kernel rows (24 values for
/// the 8-channel heads).
#[inline(always)]
fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
    use wide::{i16x16, i32x8, i8x16};
    let n = a.len().min(b.len());
    if n < 16 {
        return super::portable::dot_i8_scalar(a, b);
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

/// Eight int32 sums plus their biases, rescaled in the lanes of one AVX2 register
/// ([`HighWord::apply`]: `vpmuldq` on the even and the odd lanes for the high
/// words, `vpsravd` for the per-lane shifts) and saturated to `[lo, hi]`: the
/// scalar form's integers, lane by lane. `terms` are the lanes' biases,
/// multipliers, roundings and shifts. Shared by the four-channel block's stores
/// (two pixels' four channels) and the channel-lane kernel (eight channels).
#[inline(always)]
pub(crate) fn rescale_lanes(
    sums: core::arch::x86_64::__m256i,
    terms: [&[i32; 8]; 4],
    (lo, hi): (i32, i32),
) -> core::arch::x86_64::__m256i {
    use core::arch::x86_64::*;
    let [bias, m, round, shift] = terms;
    // SAFETY: AVX2 is enabled for this build (the cfg above); the unaligned
    // loads read eight i32 from eight-element arrays.
    unsafe {
        let ld = |v: &[i32; 8]| _mm256_loadu_si256(v.as_ptr().cast());
        let x = _mm256_add_epi32(sums, ld(bias));
        let m = ld(m);
        let even = _mm256_mul_epi32(x, m);
        let odd = _mm256_mul_epi32(_mm256_srli_epi64(x, 32), _mm256_srli_epi64(m, 32));
        // High words: the even lanes' moved down, the odd lanes' in place.
        let h = _mm256_blend_epi32(_mm256_srli_epi64(even, 32), odd, 0b1010_1010);
        let y = _mm256_srav_epi32(_mm256_add_epi32(h, ld(round)), ld(shift));
        _mm256_min_epi32(
            _mm256_max_epi32(y, _mm256_set1_epi32(lo)),
            _mm256_set1_epi32(hi),
        )
    }
}
/// Two pixels' sums rescaled at once in the eight lanes of an AVX2 register
/// (bias added, [`HighWord::apply`]: `vpmuldq` on the even and the odd
/// lanes for the high words, `vpsravd` for the per-channel shifts) and
/// saturated to `[lo, hi]`: the same integers as the scalar form, lane by lane.
#[inline(always)]
fn rescale_pair(block: &HighBlock, sums: [[i32; 4]; 2], lo: i32, hi: i32) -> __m256i {
    use core::arch::x86_64::*;
    let t = block.rescale.map(|r| r.terms());
    let [s0, s1] = sums;
    let sums = [s0[0], s0[1], s0[2], s0[3], s1[0], s1[1], s1[2], s1[3]];
    let b = block.bias;
    let b = [b[0], b[1], b[2], b[3], b[0], b[1], b[2], b[3]];
    let m = [
        t[0].0, t[1].0, t[2].0, t[3].0, t[0].0, t[1].0, t[2].0, t[3].0,
    ];
    let round = [
        t[0].1, t[1].1, t[2].1, t[3].1, t[0].1, t[1].1, t[2].1, t[3].1,
    ];
    let shift = t.map(|v| v.2 as i32);
    let shift = [
        shift[0], shift[1], shift[2], shift[3], shift[0], shift[1], shift[2], shift[3],
    ];
    // SAFETY: AVX2 is enabled for this build (the cfg above); the unaligned
    // load reads eight i32 from an eight-element array.
    let sums = unsafe { _mm256_loadu_si256(sums.as_ptr().cast()) };
    rescale_lanes(sums, [&b, &m, &round, &shift], (lo, hi))
}

/// Two pixels' four int8 outputs (as the scalar stores).
#[inline(always)]
fn i8_pair(block: &HighBlock, sums: [[i32; 4]; 2], lo: i8) -> [[i8; 4]; 2] {
    use core::arch::x86_64::*;
    let y = rescale_pair(block, sums, lo as i32, 127);
    // SAFETY: AVX2 (above). The values are in [-127, 127]: the saturating
    // packs keep them; each 128-bit lane's first four bytes are its pixel's.
    unsafe {
        let p = _mm256_packs_epi16(_mm256_packs_epi32(y, y), _mm256_setzero_si256());
        let (a, b) = (_mm256_extract_epi32(p, 0), _mm256_extract_epi32(p, 4));
        [
            a.to_le_bytes().map(|v| v as i8),
            b.to_le_bytes().map(|v| v as i8),
        ]
    }
}

/// Two pixels' four int16 outputs (as the scalar stores).
#[inline(always)]
fn i16_pair(block: &HighBlock, sums: [[i32; 4]; 2]) -> [[i16; 4]; 2] {
    use core::arch::x86_64::*;
    let y = rescale_pair(block, sums, -32767, 32767);
    // SAFETY: AVX2 (above); the values fit i16, so the saturating pack keeps them.
    unsafe {
        let p = _mm256_packs_epi32(y, y);
        let (a, b) = (_mm256_extract_epi64(p, 0), _mm256_extract_epi64(p, 2));
        let q = |v: i64| {
            let u = v as u64;
            [0, 1, 2, 3].map(|k| (u >> (16 * k)) as u16 as i16)
        };
        [q(a), q(b)]
    }
}

#[cfg(test)]
mod tests {
    use super::super::portable::chunk16;
    use super::tail16;

    /// The masked tail: every length up to 70 against the scalar sum, with
    /// extreme values (the int16 pair sums at their widest).
    #[test]
    fn dot_i8_is_the_scalar_sum() {
        use super::dot_i8;
        let a: [i8; 70] = core::array::from_fn(|i| {
            if i % 3 == 0 {
                -128
            } else {
                (i as i8).wrapping_mul(53) ^ 77
            }
        });
        let b: [i8; 70] = core::array::from_fn(|i| {
            if i % 2 == 0 {
                -128
            } else {
                (i as i8).wrapping_mul(29) ^ -3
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
        let all: [i8; 40] = core::array::from_fn(|i| (i as i8).wrapping_mul(37) ^ -91);
        for len in 0..=all.len() {
            let w = &all[..len];
            for off in 0..len + 20 {
                assert_eq!(tail16(w, off), chunk16(w, off), "len {len} off {off}");
            }
        }
    }
}
