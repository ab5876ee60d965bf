//! The q8 channel-lane kernel (x86-64 AVX2) for one-part inputs with a few output
//! channels (the encoders' and the upsampling's small layers): every SIMD lane
//! accumulates one output channel of one pixel, so a pixel's sums come out in
//! output order with no horizontal reductions, and are rescaled in the registers
//! that hold them.
//!
//! The weights are rearranged once per convolution into tap pairs by eight
//! channels ([`pack`]); each gathered int16 column's tap pair is broadcast to the
//! eight lanes (`vpbroadcastd`) and multiplied by eight channels' pairs
//! (`vpmaddwd`). Integer sums are exact, so the results are the scalar kernel's
//! bits. A function of its own, so that its loops do not share the register
//! allocation of the four-channel block driver.
//!
//! Convolutions whose weights and strip fit in the scratch take the same lanes
//! without the gathered columns: their taps are broadcast straight from a strip
//! of input rows (`strip`; what that gained per layer is in
//! docs/speed-history.md). The others (those whose strip does not fit) gather a
//! column per output pixel.

use super::super::band::{self, Band, TILE};
use super::super::portable::{widen_i8, PIXELS};
use super::super::shape::{padded, ConvShape, Part};
use super::super::store::{as_i8, QOut};
use super::{bytes, copy_i8, non_negative, rescale_lanes, Avx2};
use crate::nn::conv::isa::Isa;
use crate::nn::quant::Requant;
use core::arch::x86_64::{
    __m128i, __m256i, _mm256_add_epi32, _mm256_cvtepi8_epi16, _mm256_loadu_si256,
    _mm256_madd_epi16, _mm256_maddubs_epi16, _mm256_packs_epi16, _mm256_packs_epi32,
    _mm256_set1_epi16, _mm256_set1_epi32, _mm256_setzero_si256,
};

/// Output channels the kernel takes: at least 4 (below, most of the eight lanes
/// would multiply zeros; at 4 half of them do, and the kernel still beat the
/// four-channel block when measured, docs/speed-history.md), at most three
/// registers of eight.
const CHANNELS: core::ops::RangeInclusive<usize> = 4..=24;

/// int16 scratch the kernel needs for `s` with `parts` input parts: [`PIXELS`]
/// zero-padded columns, the row band of a multi-part input (rounded up to an even
/// length), and the rearranged weights (int8, `padded(row_len) / 2` tap pairs by
/// `ceil(cout / 8)` registers of 16 bytes).
const fn scratch_len(s: &ConvShape, parts: usize) -> usize {
    let rp = padded(s.row_len());
    PIXELS * rp + band_room(s, parts) + weights_len(rp, s.cout).div_ceil(2)
}

/// int16 scratch of the row band for `parts` input parts: the band's
/// rounded up to an even length, none for one part.
const fn band_room(s: &ConvShape, parts: usize) -> usize {
    match parts > 1 {
        true => band::len(s, Avx2::BAND_CHANNELS)
            .div_ceil(2)
            .next_multiple_of(2),
        false => 0,
    }
}

/// int8 values of the rearranged weights ([`pack`]).
const fn weights_len(rp: usize, cout: usize) -> usize {
    rp / 2 * cout.div_ceil(8) * 16
}

/// Whether the lanes take the convolution from gathered columns: 4-24 output
/// channels, one input part or several that go through the row band, int8 or
/// int16 outputs whose rescales all have the 32-bit form, and room in
/// `scratch` for the columns, the band and the rearranged weights.
pub(super) fn takes_gathered(
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    rq: &[Requant],
    float: bool,
    scratch: usize,
) -> bool {
    let high = rq.iter().all(|r| r.high_word().is_some());
    let banded = parts.len() == 1 || band::len(s, Avx2::BAND_CHANNELS) > 0;
    let room = scratch >= scratch_len(s, parts.len());
    banded && room && CHANNELS.contains(&s.cout) && !float && high
}

/// Eight output channels' biases and rescale terms in lane order (lanes past the
/// layer's channels hold zeros and are not stored).
pub(super) struct Rescale {
    bias: [i32; 8],
    m: [i32; 8],
    round: [i32; 8],
    shift: [i32; 8],
}

impl Rescale {
    /// Channels `8 g .. 8 g + 8` (those that exist) of `bias` and `rq`.
    pub(super) fn new(bias: &[i32], rq: &[Requant], g: usize) -> Rescale {
        let mut r = Rescale {
            bias: [0; 8],
            m: [0; 8],
            round: [0; 8],
            shift: [0; 8],
        };
        for l in 0..8 {
            let c = 8 * g + l;
            r.bias[l] = bias.get(c).copied().unwrap_or(0);
            if let Some(h) = rq.get(c).and_then(|q| q.high_word()) {
                let (m, round, shift) = h.terms();
                (r.m[l], r.round[l], r.shift[l]) = (m, round, shift as i32);
            }
        }
        r
    }

    /// The eight sums plus the biases, rescaled and saturated to `[lo, hi]`
    /// ([`rescale_lanes`]).
    #[inline(always)]
    fn apply(&self, sums: __m256i, lo: i32, hi: i32) -> __m256i {
        rescale_lanes(
            sums,
            [&self.bias, &self.m, &self.round, &self.shift],
            (lo, hi),
        )
    }
}

/// The rows of `w` (`cout` rows of `rl` values) for [`dot`]: for tap group `q`
/// (`TAPS` taps: 2 for int16 columns, 4 for unsigned int8 ones) and register
/// `r`, the `8 TAPS` bytes at `(q * regs + r) * 8 TAPS` hold channel `8 r + l`'s
/// taps `TAPS q ..` in bytes `TAPS l ..`; zero past the channels and the taps.
fn pack<const TAPS: usize>(w: &[i8], (rl, cout): (usize, usize), dst: &mut [i8]) {
    let regs = cout.div_ceil(8);
    let width = 8 * TAPS;
    for (i, v) in dst.iter_mut().enumerate() {
        let (q, r, lane, tap) = (
            i / (width * regs),
            i / width % regs,
            i % width / TAPS,
            i % TAPS,
        );
        let (c, t) = (8 * r + lane, TAPS * q + tap);
        *v = match c < cout && t < rl {
            true => w.get(c * rl + t).copied().unwrap_or(0),
            false => 0,
        };
    }
}

/// The sums of all `8 REGS` channels of the two columns of `rp` values at
/// `cols[..rp]` and `cols[rp..2 rp]`, int16 taps in pairs (`U` false: each pair
/// broadcast, `vpmaddwd` against eight channels' pairs widened from the packed
/// int8) or unsigned int8 taps in quads (`U`: `cols` read as bytes, each quad
/// broadcast, `vpmaddubsw` against eight channels' quads, then `vpmaddwd` by
/// ones; exact, since no int16 pair sum of inputs in `0..=127` reaches 2^15).
#[inline(always)]
fn dot<const REGS: usize, const U: bool>(
    cols: &[i16],
    rp: usize,
    lw: &[i8],
) -> [[__m256i; REGS]; 2] {
    // SAFETY: AVX2 (the module's cfg).
    let zero = unsafe { _mm256_setzero_si256() };
    let (mut a, mut b) = ([zero; REGS], [zero; REGS]);
    if U {
        let bytes = bytes(cols);
        let quad = |c: &[i8]| i32::from_le_bytes([c[0] as u8, c[1] as u8, c[2] as u8, c[3] as u8]);
        let (c0, c1) = (
            bytes.get(..rp).unwrap_or(&[]),
            bytes.get(rp..2 * rp).unwrap_or(&[]),
        );
        let x = c0.chunks_exact(4).zip(c1.chunks_exact(4));
        // SAFETY: AVX2 (above).
        let ones = unsafe { _mm256_set1_epi16(1) };
        for ((p0, p1), wq) in x.zip(lw.chunks_exact(32 * REGS)) {
            // SAFETY: AVX2 (above); each load reads the 32 bytes of
            // `wq[32 r..32 r + 32]` (a slice of exactly that length).
            unsafe {
                let (x0, x1) = (_mm256_set1_epi32(quad(p0)), _mm256_set1_epi32(quad(p1)));
                for r in 0..REGS {
                    let v = _mm256_loadu_si256(wq[32 * r..32 * r + 32].as_ptr().cast());
                    let (s0, s1) = (_mm256_maddubs_epi16(x0, v), _mm256_maddubs_epi16(x1, v));
                    a[r] = _mm256_add_epi32(a[r], _mm256_madd_epi16(s0, ones));
                    b[r] = _mm256_add_epi32(b[r], _mm256_madd_epi16(s1, ones));
                }
            }
        }
        return [a, b];
    }
    let pair = |c: &[i16]| (c[0] as u16 as u32 | (c[1] as u16 as u32) << 16) as i32;
    let (c0, c1) = (
        cols.get(..rp).unwrap_or(&[]),
        cols.get(rp..2 * rp).unwrap_or(&[]),
    );
    let x = c0.chunks_exact(2).zip(c1.chunks_exact(2));
    for ((p0, p1), wq) in x.zip(lw.chunks_exact(16 * REGS)) {
        // SAFETY: AVX2 (above); `[i8; 16]` and `__m128i` are both 16 plain bytes.
        unsafe {
            let (x0, x1) = (_mm256_set1_epi32(pair(p0)), _mm256_set1_epi32(pair(p1)));
            for r in 0..REGS {
                let v: [i8; 16] = wq[16 * r..16 * r + 16].try_into().unwrap_or([0; 16]);
                let v = _mm256_cvtepi8_epi16(core::mem::transmute::<[i8; 16], __m128i>(v));
                a[r] = _mm256_add_epi32(a[r], _mm256_madd_epi16(x0, v));
                b[r] = _mm256_add_epi32(b[r], _mm256_madd_epi16(x1, v));
            }
        }
    }
    [a, b]
}

/// The convolution (arguments checked by [`super::conv_q8`]) by `route`
/// (what [`takes_strip`] or [`takes_gathered`] said of it).
#[allow(clippy::too_many_arguments)]
pub(super) fn conv_q8_lanes(
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    weights: &[i8],
    bias: &[i32],
    requant: &[Requant],
    out: &mut QOut<'_>,
    scratch: &mut [i16],
) {
    // Unsigned int8 columns when every input is >= 0 (after a ReLU).
    let unsigned = parts.iter().all(|p| non_negative(p.data));
    let rl = s.row_len();
    let rp = padded(rl);
    let (cols, rest) = scratch.split_at_mut((PIXELS * rp).min(scratch.len()));
    cols.fill(0);
    let (band, rest) = rest.split_at_mut(band_room(s, parts.len()).min(rest.len()));
    let lw = as_i8(rest);
    let n = weights_len(rp, s.cout).min(lw.len());
    let lw = &mut lw[..n];
    match unsigned {
        true => pack::<4>(weights, (rl, s.cout), lw),
        false => pack::<2>(weights, (rl, s.cout), lw),
    }
    let band = Band::new(s, Avx2::BAND_CHANNELS, as_i8(band)).filter(|_| parts.len() > 1);
    let rescale = [0, 1, 2].map(|g| Rescale::new(bias, requant, g));
    let lanes = Lanes {
        s,
        lw,
        rescale,
        out,
        cols,
    };
    match (s.cout.div_ceil(8), unsigned) {
        (1, false) => lanes.run::<1, false>(parts, band),
        (2, false) => lanes.run::<2, false>(parts, band),
        (_, false) => lanes.run::<3, false>(parts, band),
        (1, true) => lanes.run::<1, true>(parts, band),
        (2, true) => lanes.run::<2, true>(parts, band),
        (_, true) => lanes.run::<3, true>(parts, band),
    }
}

/// One convolution's fixed arguments, its rearranged weights and columns.
struct Lanes<'a, 'o> {
    s: &'a ConvShape,
    lw: &'a [i8],
    rescale: [Rescale; 3],
    out: &'a mut QOut<'o>,
    cols: &'a mut [i16],
}

impl Lanes<'_, '_> {
    /// Every output pixel ([`each_row`]), `8 REGS` channels, unsigned
    /// int8 columns if `U` (else int16).
    #[inline(never)]
    fn run<const REGS: usize, const U: bool>(
        mut self,
        parts: &[Part<'_, i8>],
        band: Option<Band<'_>>,
    ) {
        each_row(self.s, parts, band, |shape, inputs, at, oy, x0, x1| {
            self.row::<REGS, U>(shape, inputs, at, oy, x0, x1)
        });
    }

    /// Output pixels `(oy, x0 .. x1)`, two at a time: gathered from `inputs` of
    /// `shape` at its pixel `at` and the next columns, dotted, rescaled, stored.
    #[inline(always)]
    fn row<const REGS: usize, const U: bool>(
        &mut self,
        shape: &ConvShape,
        inputs: &[Part<'_, i8>],
        at: (usize, usize),
        oy: usize,
        x0: usize,
        x1: usize,
    ) {
        let s = self.s;
        let (rl, rp) = (s.row_len(), padded(s.row_len()));
        let mut ox = x0;
        while ox < x1 {
            let np = (x1 - ox).min(PIXELS);
            for j in 0..np {
                let x = at.1 + ox - x0 + j;
                if U {
                    let c = &mut as_i8(self.cols)[j * rp..j * rp + rl];
                    shape.gather(inputs, at.0, x, c, 0i8, copy_i8);
                } else {
                    let c = &mut self.cols[j * rp..j * rp + rl];
                    shape.gather(inputs, at.0, x, c, 0i16, widen_i8);
                }
            }
            let sums = dot::<REGS, U>(self.cols, rp, self.lw);
            for (j, pixel) in sums.iter().enumerate().take(np) {
                let first = (oy * s.out_w() + ox + j) * s.cout;
                for (g, (&acc, rs)) in pixel.iter().zip(&self.rescale).enumerate() {
                    store(
                        self.out,
                        rs,
                        acc,
                        (first + 8 * g, 8 * g),
                        (s.cout - 8 * g).min(8),
                    );
                }
            }
            ox += np;
        }
    }
}

/// `n <= 8` outputs from `at` on, channels `c0 ..`: rescaled (int8, int16), or
/// dequantized (`(acc + bias) as f32 * scale`, added to `out` when asked, as
/// [`QOut`]'s scalar store does it).
#[inline(always)]
pub(super) fn store(
    out: &mut QOut<'_>,
    rs: &Rescale,
    acc: __m256i,
    (at, c0): (usize, usize),
    n: usize,
) {
    match out {
        QOut::I8 { out, relu } => {
            let y = rs.apply(acc, if *relu { 0 } else { -127 }, 127);
            // SAFETY: AVX2 (the module's cfg); the values are in [-127, 127],
            // which the saturating packs keep; bytes 0..4 and 16..20 hold lanes
            // 0..4 and 4..8.
            let b: [i8; 32] = unsafe {
                let p = _mm256_packs_epi32(y, y);
                core::mem::transmute(_mm256_packs_epi16(p, p))
            };
            let v = [b[0], b[1], b[2], b[3], b[16], b[17], b[18], b[19]];
            put(out, at, &v, n);
        }
        QOut::I16 { out } => {
            let y = rs.apply(acc, -32767, 32767);
            // SAFETY: as above; int16 lanes 0..4 and 8..12 hold lanes 0..4 and 4..8.
            let b: [i16; 16] = unsafe { core::mem::transmute(_mm256_packs_epi32(y, y)) };
            let v = [b[0], b[1], b[2], b[3], b[8], b[9], b[10], b[11]];
            put(out, at, &v, n);
        }
        QOut::F32 { out, scale, add } => {
            // SAFETY: AVX2; `__m256i` and `[i32; 8]` are both 32 plain bytes.
            let sums: [i32; 8] = unsafe { core::mem::transmute(acc) };
            let (Some(o), Some(k)) = (out.get_mut(at..at + n), scale.get(c0..c0 + n)) else {
                return;
            };
            for (((d, &a), &b), &k) in o.iter_mut().zip(&sums).zip(&rs.bias).zip(k) {
                let v = a.wrapping_add(b) as f32 * k;
                *d = if *add { *d + v } else { v };
            }
        }
    }
}

/// The first `n <= 8` of `v` into `out[at..]`: eight or four values as one move
/// of a constant size, others one by one (a copy of a variable length is a call
/// to `memcpy`, which costs more than the copy here).
#[inline(always)]
fn put<T: Copy>(out: &mut [T], at: usize, v: &[T; 8], n: usize) {
    match (n, out.get_mut(at..at + n)) {
        (8, Some(o)) => o.copy_from_slice(v),
        (4, Some(o)) => o.copy_from_slice(&v[..4]),
        (_, Some(o)) => {
            for (d, &x) in o.iter_mut().zip(v) {
                *d = x;
            }
        }
        (_, None) => {}
    }
}

/// Calls `row(shape, inputs, at, oy, x0, x1)` for the output pixels `(oy, x0 ..
/// x1)` of `s`, all of them: with a band, tile by tile, each output row's
/// receptive rows packed into it first (`shape` the band's, `inputs` its one part,
/// `at` the band's output pixel for `(oy, x0)`); without, whole rows of `parts`
/// (`shape` is `s`, `at` is `(oy, 0)`). The next pixels of a segment read the
/// next columns of `at`. (The block driver, `q8::blocks`, writes the same loop
/// out: through a function like this one its Cortex-M code took more
/// instructions; docs/speed-history.md.)
#[inline(always)]
fn each_row(
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    band: Option<Band<'_>>,
    mut row: impl FnMut(&ConvShape, &[Part<'_, i8>], (usize, usize), usize, usize, usize),
) {
    let (oh, ow) = (s.out_h(), s.out_w());
    match band {
        Some(mut band) => {
            let mut x0 = 0;
            while x0 < ow {
                let x1 = (x0 + TILE).min(ow);
                band.start_tile(x0);
                for oy in 0..oh {
                    band.pack(s, parts, oy);
                    let (r, bx) = band.pixel(x0);
                    row(&band.shape, &[band.part()], (r, bx), oy, x0, x1);
                }
                x0 = x1;
            }
        }
        None => {
            for oy in 0..oh {
                row(s, parts, (oy, 0), oy, 0, ow);
            }
        }
    }
}
