//! The interleaved columns of the 32-bit Arm block: four pixels' receptive
//! fields, widened to int16 and interleaved by quads, so that two `LDM`s load
//! the four pixels' operands of one weight word ([`gather_slot`],
//! [`gather_block`]).

use super::super::shape::{ConvShape, Part};
use super::words::{load_u32, words_mut};
use super::PIXELS;
use crate::nn::dsp::{sxtb16, sxtb16_ror8};

/// 32-bit Arm column layout: the [`PIXELS`] = 4 pixels' int16 columns are
/// interleaved by quads of four row values. Quad `q` (row values `4q..4q+4`)
/// occupies words `8q..8q+8` of the scratch: for pixel `j`, word `8q + 2j` holds
/// `(c0, c2)` and word `8q + 2j + 1` holds `(c1, c3)` — the pairs `SXTB16` extracts
/// from four packed int8 weights (bytes 0, 2 and, rotated by 8, bytes 1, 3) — so
/// two `LDM` load all four pixels' operands for one weight word. Values past the
/// row length stay zero.
///
/// `swap(r)`: the halfword (0..4) of a quad's value `r` within its pixel's two
/// words.
const fn swap(r: usize) -> usize {
    // 0, 2, 1, 3: pairs (c0, c2) then (c1, c3).
    ((r & 1) << 1) | (r >> 1)
}

/// Gathers the receptive field of output pixel `(oy, ox)` into slot `j` of the
/// interleaved columns (layout above); zeros outside the input. Parts whose
/// channels come in whole quads are widened four at a time (one word load, two
/// `SXTB16`); so are the whole quads of the column inside a part of 8 or more
/// channels at another position, and inside a whole kernel row of a one-part
/// input (contiguous in the input row: the 3-channel stems), with their up to
/// three values before and after them one by one ([`put_run`]), like every value
/// of a smaller part. `cols` must be 4-byte aligned (checked by [`conv_q8`];
/// otherwise nothing is written). `field` is the packing buffer of
/// [`packed_field`], the caller's, so that it is not zeroed for every pixel.
pub(super) fn gather_slot(
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    (oy, ox): (usize, usize),
    j: usize,
    cols: &mut [i16],
    field: &mut Field,
) {
    let Some(words) = words_mut(cols) else {
        return;
    };
    if j >= PIXELS {
        return;
    }
    let put = |words: &mut [u32], i: usize, v: i16| put_value(words, i, j, v);
    let (ph, pw) = (s.kh / 2, s.kw / 2);
    let mut i = 0;
    // With one part, a kernel row inside the input is one run of the input row.
    let x0 = (ox * s.stride) as isize - pw as isize;
    let row_inside = parts.len() == 1 && x0 >= 0 && x0 as usize + s.kw <= s.w;
    if let ([p], true, true) = (parts, row_inside, packs_field(s)) {
        if stem_rows(s, p, (oy * s.stride, x0 as usize), j, words) {
            return;
        }
        if let Some(values) = packed_field(s, p, oy * s.stride, x0 as usize, &mut field.0) {
            put_run(words, 0, j, values);
            return;
        }
    }
    if let ([p], true) = (parts, row_inside) {
        if (s.kw * p.c).is_multiple_of(4) && quad_rows(s, p, (oy, x0 as usize), j, words) {
            return;
        }
    }
    for ky in 0..s.kh {
        let iy = (oy * s.stride + ky) as isize - ph as isize;
        if let ([p], true, true) = (parts, row_inside, iy >= 0 && (iy as usize) < s.h) {
            let start = (iy as usize * s.w + x0 as usize) * p.c;
            put_run(words, i, j, &p.data[start..start + s.kw * p.c]);
            i += s.kw * p.c;
            continue;
        }
        for kx in 0..s.kw {
            let ix = (ox * s.stride + kx) as isize - pw as isize;
            let inside = iy >= 0 && (iy as usize) < s.h && ix >= 0 && (ix as usize) < s.w;
            let pix = if inside {
                iy as usize * s.w + ix as usize
            } else {
                0
            };
            for p in parts {
                let quads = i % 4 == 0 && p.c % 4 == 0;
                match (inside, quads) {
                    (false, true) => {
                        for d in words[i * 2..(i + p.c) * 2].chunks_exact_mut(8) {
                            d[2 * j] = 0;
                            d[2 * j + 1] = 0;
                        }
                    }
                    (false, false) => {
                        for k in i..i + p.c {
                            put(words, k, 0);
                        }
                    }
                    (true, true) => {
                        if let Some(dst) = words.get_mut(i * 2 + 2 * j..(i + p.c) * 2) {
                            widen_quads(dst, &p.data[pix * p.c..(pix + 1) * p.c]);
                        }
                    }
                    (true, false) if p.c >= 8 => {
                        put_run(words, i, j, &p.data[pix * p.c..(pix + 1) * p.c]);
                    }
                    (true, false) => {
                        let src = &p.data[pix * p.c..(pix + 1) * p.c];
                        for (k, &v) in src.iter().enumerate() {
                            put(words, i + k, v as i16);
                        }
                    }
                }
                i += p.c;
            }
        }
    }
}

/// All four slots at once, for a one-part input at stride 1 with a 3-wide kernel
/// and whole quads of channels (`cin` a multiple of 4) whose four pixels' fields
/// lie inside the input's columns: output pixels `(oy, ox .. ox + 4)` read input
/// columns `ox - 1 .. ox + 5` of each kernel row, and each of those six pixels'
/// quads is loaded and widened once and stored into the up to three slots that
/// use it (6 loads and 12 `SXTB16` per kernel row and channel quad, where
/// [`gather_slot`] takes 12 and 24). Kernel rows outside the input zero all four
/// slots. False (nothing written) for other shapes, at the input's left and
/// right ends, or when a slice would not fit.
pub(super) fn gather_block(
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    (oy, ox): (usize, usize),
    cols: &mut [i16],
) -> bool {
    let ([p], 3, 1) = (parts, s.kw, s.stride) else {
        return false;
    };
    let c = p.c;
    let Some(words) = words_mut(cols) else {
        return false;
    };
    let row_quads = 3 * c / 4;
    let inside = ox >= 1 && ox + 5 <= s.w;
    if !inside || !c.is_multiple_of(4) || c == 0 || words.len() < 8 * s.kh * row_quads {
        return false;
    }
    for ky in 0..s.kh {
        let dst = &mut words[8 * ky * row_quads..8 * (ky + 1) * row_quads];
        let iy = (oy + ky).checked_sub(s.kh / 2).filter(|&y| y < s.h);
        let src = iy.and_then(|y| p.data.get((y * s.w + ox - 1) * c..(y * s.w + ox + 5) * c));
        let Some(src) = src else {
            dst.fill(0);
            continue;
        };
        spread_quads(src, c, dst);
    }
    true
}

/// [`gather_block`]'s kernel row: `src` is six input pixels of `c` int8 (`c` a
/// multiple of 4), `dst` the row's `3 c / 4` quads of all four slots (`24 c / 4`
/// words); for each channel quad, pixel `b`'s widened quad goes to slot `j` at
/// kernel column `kx = b - j` for every `0 <= kx < 3`, `0 <= j < 4`.
#[inline(always)]
fn spread_quads(src: &[i8], c: usize, dst: &mut [u32]) {
    if src.len() != 6 * c || dst.len() != 6 * c {
        return;
    }
    // Kernel column kx's quads start 2c words after kx - 1's.
    let (d0, rest) = dst.split_at_mut(2 * c);
    let (d1, d2) = rest.split_at_mut(2 * c);
    let pixels = [0, 1, 2, 3, 4, 5].map(|b| &src[b * c..(b + 1) * c]);
    for (cq, ((o0, o1), o2)) in d0
        .chunks_exact_mut(8)
        .zip(d1.chunks_exact_mut(8))
        .zip(d2.chunks_exact_mut(8))
        .enumerate()
    {
        let v = pixels.map(|px| {
            let w = load_u32(&px[4 * cq..]);
            [sxtb16(w), sxtb16_ror8(w)]
        });
        for j in 0..4 {
            o0[2 * j..2 * j + 2].copy_from_slice(&v[j]);
            o1[2 * j..2 * j + 2].copy_from_slice(&v[j + 1]);
            o2[2 * j..2 * j + 2].copy_from_slice(&v[j + 2]);
        }
    }
}

/// [`gather_slot`] for a one-part input whose kernel rows are whole quads
/// (`kw * c` a multiple of 4) and lie inside the input's columns (first column
/// `x0`): each kernel row is one [`widen_quads`] of its input row, or zeros above
/// and below the input. False (nothing written) if a slice would not fit.
#[inline(always)]
fn quad_rows(
    s: &ConvShape,
    p: &Part<'_, i8>,
    (oy, x0): (usize, usize),
    j: usize,
    words: &mut [u32],
) -> bool {
    let run = s.kw * p.c;
    let quads = run / 4;
    for ky in 0..s.kh {
        let iy = (oy * s.stride + ky)
            .checked_sub(s.kh / 2)
            .filter(|&y| y < s.h);
        let first = ky * quads * 8 + 2 * j;
        let Some(dst) = words.get_mut(first..first + 8 * quads - 2 * j) else {
            return false;
        };
        match iy {
            Some(iy) => {
                let start = (iy * s.w + x0) * p.c;
                let Some(src) = p.data.get(start..start + run) else {
                    return false;
                };
                widen_quads(dst, src);
            }
            None => {
                for d in dst.chunks_mut(8) {
                    d[0] = 0;
                    if let Some(v) = d.get_mut(1) {
                        *v = 0;
                    }
                }
            }
        }
    }
    true
}

/// [`gather_slot`] for a 3x3 kernel over 3 channels (the tiny stems) whose
/// receptive field lies inside the input: the field's 27 values (three kernel
/// rows of 9 bytes, `iy0` the centre row before the padding offset, `x0` the first
/// column) assembled word by word from unaligned loads of the three input rows and
/// widened as 7 quads, the 28th value zero. False (nothing written) where a row's
/// loads would pass the input's end (they read 12 bytes from each row's start).
#[inline(always)]
fn stem_rows(
    s: &ConvShape,
    p: &Part<'_, i8>,
    (iy0, x0): (usize, usize),
    j: usize,
    words: &mut [u32],
) -> bool {
    if s.kh != 3 || s.kw != 3 || p.c != 3 {
        return false;
    }
    let Some(top) = iy0.checked_sub(1).filter(|&t| t + 3 <= s.h) else {
        return false;
    };
    let row = |ky: usize| {
        let start = ((top + ky) * s.w + x0) * 3;
        p.data.get(start..start + 12)
    };
    let (Some(a), Some(b), Some(c)) = (row(0), row(1), row(2)) else {
        return false;
    };
    let at = |r: &[i8], k: usize| load_u32(&r[k..]);
    // Field bytes 4q..4q + 4 of quad q: a[0..9], then b[0..9] from byte 9, then c.
    let quads = [
        at(a, 0),
        at(a, 4),
        (a[8] as u8 as u32) | (at(b, 0) << 8),
        at(b, 3),
        (at(b, 7) & 0xffff) | (at(c, 0) << 16),
        at(c, 2),
        at(c, 6) & 0x00ff_ffff,
    ];
    let Some(dst) = words.get_mut(2 * j..8 * 6 + 2 * j + 2) else {
        return false;
    };
    for (k, &v) in quads.iter().enumerate() {
        dst[8 * k] = sxtb16(v);
        dst[8 * k + 1] = sxtb16_ror8(v);
    }
    true
}

/// The longest receptive field [`packed_field`] packs.
const FIELD: usize = 128;

/// The buffer [`packed_field`] packs a receptive field into (3 bytes of slack for
/// its last word).
pub(crate) struct Field([i8; FIELD + 4]);

impl Field {
    /// A zeroed buffer (its contents are never read before they are written).
    pub(super) const fn new() -> Field {
        Field([0; FIELD + 4])
    }
}

/// True when a one-part input's kernel rows are not whole quads (the 3-channel
/// stems: rows of 9 values) and its receptive field fits [`FIELD`]: then
/// [`packed_field`] packs the field before widening it.
#[inline(always)]
fn packs_field(s: &ConvShape) -> bool {
    !(s.kw * s.cin).is_multiple_of(4) && s.kh * s.kw * s.cin <= FIELD
}

/// The receptive field of a one-part input whose kernel rows are runs of the
/// input rows not made of whole quads ([`packs_field`]),
/// copied one after another into `field` by words (each run's up to 3 bytes past
/// its end are overwritten by the next run or ignored), so that [`put_run`] widens
/// it by whole quads. `iy0` is the top kernel row (before the padding offset),
/// `x0` the first column (the row is inside the input). `None` when a kernel row
/// lies outside the input or a word would read past it.
#[inline(always)]
fn packed_field<'f>(
    s: &ConvShape,
    p: &Part<'_, i8>,
    iy0: usize,
    x0: usize,
    field: &'f mut [i8; FIELD + 4],
) -> Option<&'f [i8]> {
    let run = s.kw * p.c;
    let len = s.kh * run;
    let top = iy0.checked_sub(s.kh / 2)?;
    // The caller's `packs_field` checked the first two already; repeating them
    // lets the compiler bound the copies below (fewer instructions on the
    // M4F).
    if run.is_multiple_of(4) || len > FIELD || top + s.kh > s.h {
        return None;
    }
    let words = run.div_ceil(4);
    for ky in 0..s.kh {
        let start = ((top + ky) * s.w + x0) * p.c;
        let src = p.data.get(start..start + 4 * words)?;
        let dst = field.get_mut(ky * run..ky * run + 4 * words)?;
        for (d, q) in dst.chunks_exact_mut(4).zip(src.chunks_exact(4)) {
            d.copy_from_slice(q);
        }
    }
    field.get(..len)
}

/// Writes value `i` of slot `j`'s column (one halfword of the layout above).
#[inline(always)]
fn put_value(words: &mut [u32], i: usize, j: usize, v: i16) {
    let idx = (i / 4) * 16 + 4 * j + swap(i % 4);
    if idx < 2 * words.len() {
        // SAFETY: halfword `idx` lies inside `words` (checked), which is an
        // exclusive borrow of the i16 columns; one STRH, no read-modify-write of the
        // word. (Little-endian: halfword `2k` is the low half of word `k`, as in
        // the layout above.)
        unsafe { words.as_mut_ptr().cast::<i16>().add(idx).write(v) }
    }
}

/// Writes `src` as values `i .. i + src.len()` of slot `j`'s column: the whole
/// quads of the column it covers with one word load and two `SXTB16` each, the up
/// to three values before and after them one by one.
#[inline(always)]
fn put_run(words: &mut [u32], i: usize, j: usize, src: &[i8]) {
    let head = ((4 - i % 4) % 4).min(src.len());
    for (k, &v) in src[..head].iter().enumerate() {
        put_value(words, i + k, j, v as i16);
    }
    let quads = (src.len() - head) / 4;
    let w0 = (i + head) / 4 * 8;
    if let Some(dst) = words.get_mut(w0 + 2 * j..w0 + 8 * quads) {
        widen_quads(dst, &src[head..head + 4 * quads]);
    }
    for (k, &v) in src.iter().enumerate().skip(head + 4 * quads) {
        put_value(words, i + k, j, v as i16);
    }
}

/// Widens the int8 quads of `src` into one slot of the interleaved columns:
/// quad `k` (`src[4k..4k + 4]`) becomes words `dst[8k]` = `(c0, c2)` and
/// `dst[8k + 1]` = `(c1, c3)`; `dst` starts at the slot's first word
/// (`dst.len() >= 8 (n - 1) + 2` for `n = src.len() / 4` quads, else nothing is
/// written). Cortex-M4/M7: `LDR`, two `SXTB16`, `STRD` and the loop's `SUBS`,
/// `BNE`, 6 instructions per quad.
#[cfg(corrdepth_dsp)]
#[inline(always)]
fn widen_quads(dst: &mut [u32], src: &[i8]) {
    let quads = src.len() / 4;
    if quads == 0 || dst.len() < 8 * (quads - 1) + 2 {
        return;
    }
    // SAFETY: reads `4 quads` bytes of `src` (unaligned word loads, allowed by
    // LDR on ARMv7-M) and writes words `8k, 8k + 1` of `dst` for `k < quads`, all
    // in bounds (checked above); `dst` is word-aligned (a `u32` slice) as STRD needs.
    unsafe {
        core::arch::asm!(
            "2:",
            "ldr {v}, [{s}], #4",
            "sxtb16 r2, {v}",
            "sxtb16 r3, {v}, ror #8",
            "strd r2, r3, [{d}], #32",
            "subs {n}, {n}, #1",
            "bne 2b",
            s = inout(reg) src.as_ptr() => _,
            d = inout(reg) dst.as_mut_ptr() => _,
            n = inout(reg) quads => _,
            v = out(reg) _,
            // An even, consecutive pair: what STRD needs in ARM state (armv7 Linux).
            out("r2") _,
            out("r3") _,
            options(nostack),
        );
    }
}

/// Portable [`widen_quads`] (Arm cores without DSP instructions).
#[cfg(not(corrdepth_dsp))]
#[inline(always)]
fn widen_quads(dst: &mut [u32], src: &[i8]) {
    for (k, q4) in src.chunks_exact(4).enumerate() {
        let v = load_u32(q4);
        if let Some(d) = dst.get_mut(8 * k..8 * k + 2) {
            d[0] = sxtb16(v);
            d[1] = sxtb16_ror8(v);
        }
    }
}
