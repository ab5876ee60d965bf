//! The channel-lane kernel's strip feed (x86-64 AVX2): convolutions take their
//! taps straight from a strip of input rows, with no column gathered per output
//! pixel.
//!
//! A strip holds the receptive field of `t` consecutive output pixels of one row:
//! `kh` input rows of `(t - 1) * stride + kw` pixels, the parts' channels
//! concatenated, zero pixels outside the map (the convolution's padding), and a
//! few values more at the end of each row. Signed inputs are held as int16,
//! inputs that are all `>= 0` as bytes. The rows are a ring of `kh` slots, input
//! row `iy` in slot `iy mod kh`, so moving down an output row packs only the rows
//! not yet held. Output pixel `x0 + j`'s kernel row `ky` is then the contiguous
//! run of `kw * cin` values from strip pixel `j * stride` of the slot of input row
//! `oy * stride + ky - kh / 2`, read in tap groups (2 int16 or 4 bytes; the last
//! group of a run reaches past it, into values its weights, zero there, ignore);
//! each tap group of it is broadcast to the
//! eight lanes and multiplied against eight channels' weights, as in
//! [`super::lanes`], `P` output pixels per weight load. Integer sums are exact, so
//! the results are the scalar kernel's bits.
//!
//! Against the gathered columns this saves the per-pixel gather (a call, border
//! tests and a copy of every tap), which cost more than the multiply-adds on the
//! few-channel full-resolution layers.

use super::super::portable::widen_i8;
use super::super::shape::{ConvShape, Part};
use super::super::store::{as_i8, QOut};
use super::bytes;
use super::lanes::{store, Rescale};
use crate::nn::quant::Requant;
use core::arch::x86_64::{
    __m128i, __m256i, _mm256_add_epi32, _mm256_cvtepi8_epi16, _mm256_loadu_si256,
    _mm256_madd_epi16, _mm256_maddubs_epi16, _mm256_set1_epi16, _mm256_set1_epi32,
    _mm256_setzero_si256,
};

/// Strip widths (output pixels) tried, widest first: the widest whose strip fits
/// in the scratch beside the weights.
const WIDTHS: [usize; 3] = [32, 16, 8];

/// Fewest output pixels per call that the strip takes ([`scratch_len`]).
const MIN_PIXELS: usize = 64;

/// Tallest kernel the ring of slots takes.
const MAX_KH: usize = 7;

/// Taps per group: an int16 pair, or a byte quad when `unsigned`.
const fn taps(unsigned: bool) -> usize {
    if unsigned {
        4
    } else {
        2
    }
}

/// Tap groups per kernel row: its `kw * cin` taps, the last group zero padded.
const fn groups(s: &ConvShape, unsigned: bool) -> usize {
    (s.kw * s.cin).div_ceil(taps(unsigned))
}

/// Values a strip row holds past its pixels: room for the last group's reach.
const TAIL: usize = 4;

/// int8 values of the rearranged weights: `kh * groups` tap groups by `ceil(cout
/// / 8)` registers of `8 taps` bytes.
pub(super) const fn weights_len(s: &ConvShape, unsigned: bool) -> usize {
    s.kh * groups(s, unsigned) * s.cout.div_ceil(8) * 8 * taps(unsigned)
}

/// int16 scratch of the rearranged weights and a strip of width `t`, in the
/// byte form (`unsigned`) or the int16 form.
const fn room(s: &ConvShape, t: usize, unsigned: bool) -> usize {
    let per = if unsigned { 1 } else { 2 };
    let strip = s.kh * (((t - 1) * s.stride + s.kw) * s.cin + TAIL) * per;
    weights_len(s, unsigned).div_ceil(2) + strip.div_ceil(2)
}

/// int16 scratch with which the strip feed takes `s` in either form, at its
/// narrowest width, for its passes of at most 24 output channels ([`pass`]): 0
/// when it does not take `s`: fewer than [`MIN_PIXELS`] output pixels, fewer
/// than 4 output channels over more than 8 input channels (the heads' last layers at 1/8,
/// whose rows [`super::direct`] dots in few long chunks, while the lanes would
/// idle), an empty map, a stride of 0, or a kernel taller than [`MAX_KH`] or of
/// even size.
pub(crate) const fn scratch_len(s: &ConvShape) -> usize {
    let odd = !s.kh.is_multiple_of(2) && !s.kw.is_multiple_of(2);
    let empty = s.h == 0 || s.w == 0 || s.cin == 0 || s.cout == 0;
    // Checked before the output size, which divides by the stride.
    if empty || s.stride == 0 || s.kh > MAX_KH || !odd {
        return 0;
    }
    let idle = s.cout < 4 && s.cin > 8;
    // The weights are rearranged on every call: a call of one row of pixels (the
    // motion and correlation encoders' 1x1, 20 pixels a call) spent more on that
    // than the strip saves (the lookups 1.3 -> 4.1 ms).
    let few = s.out_h() * s.out_w() < MIN_PIXELS;
    if idle || few {
        return 0;
    }
    let s = &ConvShape {
        cout: pass(s.cout),
        ..*s
    };
    let t = WIDTHS[WIDTHS.len() - 1];
    let (a, b) = (room(s, t, false), room(s, t, true));
    if a > b {
        a
    } else {
        b
    }
}

/// The weights `w` (`cout` rows of `kh` kernel rows of `kw * cin`) rearranged
/// for [`dot`]: group `g` of kernel row `ky` (`groups` per row, `TAPS` taps each)
/// is group `q = ky groups + g`, register `r` at bytes `(q * regs + r) * 8 TAPS
/// ..`, lane `l` (channel `8 r + l`) at `TAPS l ..` of them; zero past each kernel
/// row's taps and past `cout`.
fn pack<const TAPS: usize>(w: &[i8], s: &ConvShape, groups: usize, dst: &mut [i8]) {
    dst.fill(0);
    let regs = s.cout.div_ceil(8);
    let (rl, run) = (s.row_len(), s.kw * s.cin);
    for (c, row) in w.chunks_exact(rl).take(s.cout).enumerate() {
        let (r, lane) = (c / 8, c % 8);
        for (ky, taps) in row.chunks_exact(run).enumerate() {
            for (t, &v) in taps.iter().enumerate() {
                let q = ky * groups + t / TAPS;
                let at = (q * regs + r) * 8 * TAPS + lane * TAPS + t % TAPS;
                if let Some(d) = dst.get_mut(at) {
                    *d = v;
                }
            }
        }
    }
}

/// Output channels per pass over the input: all of them up to 24 (three
/// registers of eight lanes), else as even a split into passes of at most 24 as
/// whole registers allow (32: two of 16; 64: 24, 24 and 16). Each pass packs its
/// own strips and weights.
const fn pass(cout: usize) -> usize {
    if cout <= 24 {
        return cout;
    }
    let n = cout.div_ceil(cout.div_ceil(24)).next_multiple_of(8);
    if n > 24 {
        24
    } else {
        n
    }
}

/// The widest strip for `s` whose weights and strip fit in `scratch` int16.
fn width(s: &ConvShape, unsigned: bool, scratch: usize) -> Option<usize> {
    WIDTHS
        .into_iter()
        .find(|&t| room(s, t, unsigned) <= scratch)
}

/// Whether the strip takes the convolution: `s` goes through it
/// ([`scratch_len`]: kernel, map size, passes of up to 24 output channels, few
/// input channels below 4 outputs), `scratch` has room for it, and the outputs
/// are floats or rescales of the 32-bit form.
pub(super) fn takes_strip(s: &ConvShape, rq: &[Requant], float: bool, scratch: usize) -> bool {
    let high = rq.iter().all(|r| r.high_word().is_some());
    let strip = scratch_len(s);
    strip > 0 && scratch >= strip && (float || high)
}

/// The convolution through a strip (arguments checked by [`super::conv_q8`]),
/// in passes of [`pass`] output channels: `unsigned` when every input value is
/// `>= 0`, `scratch` at least [`scratch_len`]. Returns false, having written
/// nothing, when `s` does not go through the strip or the scratch is too short.
#[allow(clippy::too_many_arguments)]
pub(super) fn conv_q8_strip(
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    weights: &[i8],
    (bias, requant): (&[i32], &[Requant]),
    unsigned: bool,
    out: &mut QOut<'_>,
    scratch: &mut [i16],
) -> bool {
    if scratch_len(s) == 0 || scratch.len() < scratch_len(s) {
        return false;
    }
    let (n, rl) = (pass(s.cout), s.row_len());
    let mut c0 = 0;
    while c0 < s.cout {
        let cout = n.min(s.cout - c0);
        let shape = ConvShape { cout, ..*s };
        let w = &weights[c0 * rl..(c0 + cout) * rl];
        let (b, rq) = (
            &bias[c0..c0 + cout],
            requant.get(c0..c0 + cout).unwrap_or(&[]),
        );
        let rescale = [0, 1, 2].map(|g| Rescale::new(b, rq, g));
        let channels = (c0, s.cout);
        one_pass(
            &shape,
            parts,
            w,
            (&rescale, channels),
            unsigned,
            out,
            scratch,
        );
        c0 += cout;
    }
    true
}

/// One pass of [`conv_q8_strip`]: the `s.cout <= 24` output channels from `c0`
/// of the convolution's `cout` (`channels`) whose weights are `weights`.
#[allow(clippy::too_many_arguments)]
fn one_pass(
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    weights: &[i8],
    (rescale, (c0, cout)): (&[Rescale; 3], (usize, usize)),
    unsigned: bool,
    out: &mut QOut<'_>,
    scratch: &mut [i16],
) {
    let Some(t) = width(s, unsigned, scratch.len()) else {
        return;
    };
    let (lw, buf) = scratch.split_at_mut(weights_len(s, unsigned).div_ceil(2));
    let groups = groups(s, unsigned);
    let lw = &mut as_i8(lw)[..weights_len(s, unsigned)];
    let strip = Strip {
        s,
        t,
        groups,
        c0,
        cout,
    };
    match unsigned {
        true => pack::<4>(weights, s, groups, lw),
        false => pack::<2>(weights, s, groups, lw),
    }
    let lw = &*lw;
    match (s.cout.div_ceil(8), unsigned) {
        (1, false) => strip.run::<1, 8, false>(parts, lw, rescale, out, buf),
        (2, false) => strip.run::<2, 4, false>(parts, lw, rescale, out, buf),
        (_, false) => strip.run::<3, 2, false>(parts, lw, rescale, out, buf),
        (1, true) => strip.run::<1, 8, true>(parts, lw, rescale, out, buf),
        (2, true) => strip.run::<2, 4, true>(parts, lw, rescale, out, buf),
        (_, true) => strip.run::<3, 2, true>(parts, lw, rescale, out, buf),
    }
}

/// One convolution's strip geometry.
struct Strip<'a> {
    s: &'a ConvShape,
    /// Output pixels per strip.
    t: usize,
    /// Tap groups per kernel row ([`groups`]).
    groups: usize,
    /// The pass's first output channel (`s.cout` of them in this pass).
    c0: usize,
    /// The whole convolution's output channels (the output's pixel stride).
    cout: usize,
}

impl Strip<'_> {
    /// Values per ring slot (one input row of the strip), bytes or int16.
    fn slot_len(&self) -> usize {
        self.pixels_per_row() * self.s.cin + TAIL
    }

    /// Input pixels per strip row: the receptive field of `t` output pixels.
    fn pixels_per_row(&self) -> usize {
        (self.t - 1) * self.s.stride + self.s.kw
    }

    /// Every output pixel, strip by strip and row by row: `8 REGS` channels,
    /// `P` pixels per weight load, byte taps if `U` (else int16).
    #[inline(never)]
    fn run<const REGS: usize, const P: usize, const U: bool>(
        &self,
        parts: &[Part<'_, i8>],
        lw: &[i8],
        rescale: &[Rescale; 3],
        out: &mut QOut<'_>,
        buf: &mut [i16],
    ) {
        let s = self.s;
        let (oh, ow) = (s.out_h(), s.out_w());
        let ph = (s.kh / 2) as isize;
        let slot = self.slot_len();
        let mut x0 = 0;
        while x0 < ow {
            let np = (ow - x0).min(self.t);
            let xs = (x0 * s.stride) as isize - (s.kw / 2) as isize;
            // The ring holds the input rows from `packed - kh` up to `packed`.
            let mut packed = -ph;
            for oy in 0..oh {
                let top = (oy * s.stride) as isize - ph;
                packed = packed.max(top);
                while packed < top + s.kh as isize {
                    let at = packed.rem_euclid(s.kh as isize) as usize * slot;
                    match U {
                        true => {
                            let dst = &mut as_i8(buf)[at..at + slot];
                            self.pack_row(parts, (packed, xs), dst, |d, v| d.copy_from_slice(v));
                        }
                        false => {
                            let dst = &mut buf[at..at + slot];
                            self.pack_row(parts, (packed, xs), dst, widen_i8);
                        }
                    }
                    packed += 1;
                }
                let mut slots = [0usize; MAX_KH];
                for (ky, o) in slots.iter_mut().enumerate().take(s.kh) {
                    *o = (top + ky as isize).rem_euclid(s.kh as isize) as usize * slot;
                }
                let base = oy * ow + x0;
                let mut j = 0;
                while j + P <= np {
                    let sums = self.dot::<REGS, P, U>(buf, &slots, lw, j);
                    self.store(out, rescale, &sums, base + j);
                    j += P;
                }
                while j < np {
                    let sums = self.dot::<REGS, 1, U>(buf, &slots, lw, j);
                    self.store(out, rescale, &sums, base + j);
                    j += 1;
                }
            }
            x0 += np;
        }
    }

    /// Input row `iy`, pixels `xs ..` (the slot's width), into the slot `dst`
    /// (`slot_len` values of type `T`, `copy(dst, src)` converting a run of int8):
    /// each pixel's parts' channels, zero pixels
    /// outside the map.
    fn pack_row<T: Copy + Default>(
        &self,
        parts: &[Part<'_, i8>],
        (iy, xs): (isize, isize),
        dst: &mut [T],
        copy: impl Fn(&mut [T], &[i8]),
    ) {
        let s = self.s;
        dst.fill(T::default());
        if iy < 0 || iy as usize >= s.h {
            return;
        }
        let inside = |x: isize| x.clamp(0, s.w as isize) as usize;
        let (lo, hi) = (inside(xs), inside(xs + self.pixels_per_row() as isize));
        // Pixels `lo .. hi` of the row are in the map: from strip pixel `first`.
        let first = (lo as isize - xs) as usize;
        let row = iy as usize * s.w;
        let dst = &mut dst[first * s.cin..];
        match parts {
            [p] => {
                let src = &p.data[(row + lo) * p.c..(row + hi) * p.c];
                copy(&mut dst[..src.len()], src);
            }
            _ => self.pixels(parts, row, (lo, hi), dst, copy),
        }
    }

    /// Input pixels `lo .. hi` of the row starting at pixel `row`, part by part,
    /// into consecutive strip pixels of `dst` (`copy(dst, src)` converts a run).
    fn pixels<T>(
        &self,
        parts: &[Part<'_, i8>],
        row: usize,
        (lo, hi): (usize, usize),
        dst: &mut [T],
        copy: impl Fn(&mut [T], &[i8]),
    ) {
        for (x, d) in (lo..hi).zip(dst.chunks_exact_mut(self.s.cin)) {
            let mut off = 0;
            for p in parts {
                let pix = row + x;
                copy(&mut d[off..off + p.c], &p.data[pix * p.c..(pix + 1) * p.c]);
                off += p.c;
            }
        }
    }

    /// The sums of strip pixels `j .. j + P`, `8 REGS` channels each: kernel row
    /// by kernel row, each tap group broadcast from the ring slot of its row and
    /// multiplied against the group's weights (`vpmaddwd` on int16 pairs, or
    /// `vpmaddubsw` on byte quads then `vpmaddwd` by ones: exact, as in
    /// [`super::lanes`]). A row's runs are checked to lie in `buf` once, before
    /// its loop.
    #[inline(always)]
    fn dot<const REGS: usize, const P: usize, const U: bool>(
        &self,
        buf: &[i16],
        slots: &[usize; MAX_KH],
        lw: &[i8],
        j: usize,
    ) -> [[__m256i; REGS]; P] {
        let s = self.s;
        let (taps, size) = if U { (4, 1) } else { (2, 2) };
        let (run, step) = (self.groups * taps, s.stride * s.cin);
        let groups = run / taps;
        let group_bytes = 8 * taps * REGS;
        let bytes = bytes(buf);
        // SAFETY: AVX2 (the module's cfg).
        let (zero, ones) = unsafe { (_mm256_setzero_si256(), _mm256_set1_epi16(1)) };
        let mut acc = [[zero; REGS]; P];
        for (ky, &slot) in slots.iter().enumerate().take(s.kh) {
            let start = (slot + j * step) * size;
            let len = ((P - 1) * step + run) * size;
            let (Some(src), Some(wk)) = (
                bytes.get(start..start + len),
                lw.get(ky * groups * group_bytes..(ky + 1) * groups * group_bytes),
            ) else {
                continue;
            };
            for (g, wg) in wk.chunks_exact(group_bytes).enumerate() {
                let mut w = [zero; REGS];
                for (r, w) in w.iter_mut().enumerate() {
                    // SAFETY: AVX2; `wg` has `REGS * 8 taps` bytes: 32 from `32 r`
                    // (bytes) or 16 from `16 r` (int16 pairs), in bounds.
                    *w = unsafe {
                        match U {
                            true => _mm256_loadu_si256(wg.as_ptr().add(32 * r).cast()),
                            false => _mm256_cvtepi8_epi16(core::ptr::read_unaligned(
                                wg.as_ptr().add(16 * r).cast::<__m128i>(),
                            )),
                        }
                    };
                }
                for (p, acc) in acc.iter_mut().enumerate() {
                    let at = (p * step + g * taps) * size;
                    // SAFETY: AVX2; `at + 4 <= ((P - 1) step + run) size = len`,
                    // since `g * taps + taps <= run`: four bytes of `src`.
                    let x = unsafe {
                        _mm256_set1_epi32(core::ptr::read_unaligned(
                            src.as_ptr().add(at).cast::<i32>(),
                        ))
                    };
                    for (a, &w) in acc.iter_mut().zip(&w) {
                        // SAFETY: AVX2.
                        *a = unsafe {
                            match U {
                                true => _mm256_add_epi32(
                                    *a,
                                    _mm256_madd_epi16(_mm256_maddubs_epi16(x, w), ones),
                                ),
                                false => _mm256_add_epi32(*a, _mm256_madd_epi16(x, w)),
                            }
                        };
                    }
                }
            }
        }
        acc
    }

    /// Rescales and stores the sums of `P` consecutive output pixels from output
    /// pixel `first` on.
    #[inline(always)]
    fn store<const REGS: usize, const P: usize>(
        &self,
        out: &mut QOut<'_>,
        rescale: &[Rescale; 3],
        sums: &[[__m256i; REGS]; P],
        first: usize,
    ) {
        let n = self.s.cout;
        for (p, pixel) in sums.iter().enumerate() {
            for (g, (&acc, rs)) in pixel.iter().zip(rescale).enumerate() {
                let c = self.c0 + 8 * g;
                let at = (first + p) * self.cout + c;
                store(out, rs, acc, (at, c), (n - 8 * g).min(8));
            }
        }
    }
}
