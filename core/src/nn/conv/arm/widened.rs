//! A convolution's weight rows widened once on 32-bit Arm ([`WideRows`]), and
//! the dot products against them: the block's ([`dot_block_wide`]) and the
//! direct kernel's ([`dot_quads_wide`]).

use super::super::shape::wide_rows_len;
use super::words::{load_u32, words, words_mut};
use super::PIXELS;
use crate::nn::dsp::{smlad, sxtb16, sxtb16_ror8};

/// The fewest output pixels for which [`WideRows`] pays: widening costs about
/// 2.5 instructions per weight and saves 0.125 per MAC, so a convolution needs
/// some 20 output pixels to gain (the lookups' fused 1x1 convolution runs on
/// groups of 4 and keeps its weights as they are).
pub(super) const WIDE_MIN_PIXELS: usize = 32;

/// A convolution's weight rows widened once, into scratch the columns leave
/// free, so that the dot products load each weight word's two `SXTB16` halves
/// instead of computing them again for every block of pixels: row `co` (its
/// `rl` values zero-padded to `8 ceil(rl / 8)`) is words `co * row_words ..`,
/// quad `q` as words `2q` = `(w0, w2)` and `2q + 1` = `(w1, w3)` of its values
/// `4q .. 4q + 4` (the layout of a column slot, without the interleaving).
/// Cortex-M4/M7: 11 instructions per 16 MACs instead of 13 ([`dot_octets_wide`]).
pub(crate) struct WideRows<'a> {
    words: &'a [u32],
    row_words: usize,
}

impl<'a> WideRows<'a> {
    /// Widens the `cout` rows of `rl` values of `w` into `buf` (4-byte aligned,
    /// at least [`wide_rows_len`] values) for a convolution of `pixels` output
    /// pixels; `None` (nothing written) when `buf` is too short or misaligned,
    /// `w` is not `cout * rl` values, or `pixels` is below [`WIDE_MIN_PIXELS`].
    pub(super) fn new(
        w: &[i8],
        (rl, cout): (usize, usize),
        pixels: usize,
        buf: &'a mut [i16],
    ) -> Option<Self> {
        let row_words = rl.next_multiple_of(8) / 2;
        if rl == 0 || w.len() != rl * cout || buf.len() < wide_rows_len(rl, cout) {
            return None;
        }
        if pixels < WIDE_MIN_PIXELS {
            return None;
        }
        let words = words_mut(buf)?.get_mut(..row_words * cout)?;
        for (dst, row) in words.chunks_exact_mut(row_words).zip(w.chunks_exact(rl)) {
            for (q, d) in dst.chunks_exact_mut(2).enumerate() {
                let v = match row.get(4 * q..4 * q + 4) {
                    Some(quad) => load_u32(quad),
                    None => {
                        let g = |k: usize| row.get(4 * q + k).copied().unwrap_or(0) as u8;
                        u32::from_le_bytes([g(0), g(1), g(2), g(3)])
                    }
                };
                d[0] = sxtb16(v);
                d[1] = sxtb16_ror8(v);
            }
        }
        Some(WideRows {
            words: &*words,
            row_words,
        })
    }
}

impl WideRows<'_> {
    /// Widened words `start .. start + n` of output channel `co`'s row (`None`
    /// past it).
    #[inline(always)]
    pub(super) fn row_part(&self, co: usize, start: usize, n: usize) -> Option<&[u32]> {
        let row = self
            .words
            .get(co * self.row_words..(co + 1) * self.row_words)?;
        row.get(start..start + n)
    }
}

/// `sum x[i] w[i]` over int8 `x` against its widened weights `w`
/// ([`WideRows`]: two words per quad), whole quads only (`x.len() == 2 w.len()`):
/// per quad one unaligned `LDR`, two `SXTB16` and two `SMLAD`.
#[inline(always)]
pub(super) fn dot_quads_wide(x: &[i8], w: &[u32]) -> i32 {
    let mut acc = 0i32;
    for (q, t) in x.chunks_exact(4).zip(w.chunks_exact(2)) {
        let v = load_u32(q);
        acc = smlad(sxtb16_ror8(v), t[1], smlad(sxtb16(v), t[0], acc));
    }
    acc
}

/// [`dot_block_i8`] with the weights widened beforehand ([`WideRows`]): output
/// channels `co .. co + nb` for the four pixels' columns `cols`.
#[inline(always)]
pub(super) fn dot_block_wide(
    cols: &[i16],
    wide: &WideRows<'_>,
    (co, nb): (usize, usize),
    out: &mut [[i32; 4]; PIXELS],
) {
    let Some(words) = words(cols).and_then(|w| w.get(..4 * wide.row_words)) else {
        return;
    };
    for j in 0..nb {
        let start = (co + j) * wide.row_words;
        let Some(row) = wide.words.get(start..start + wide.row_words) else {
            continue;
        };
        for (px, a) in dot_octets_wide(words, row).into_iter().enumerate() {
            out[px][j] = a;
        }
    }
}

/// One widened weight quad of [`dot_octets_wide`] (11 instructions, 16 MACs): one
/// `LDM` of its two words, two `LDM` of the four pixels' operand pairs, eight
/// `SMLAD`.
#[cfg(corrdepth_dsp)]
macro_rules! wide_quad {
    () => {
        concat!(
            "ldm {w}!, {{r4, r5}}\n",
            "ldm {c}!, {{r0, r1, r2, r3}}\n",
            "smlad {a0}, r0, r4, {a0}\n",
            "smlad {a1}, r2, r4, {a1}\n",
            "smlad {a0}, r1, r5, {a0}\n",
            "smlad {a1}, r3, r5, {a1}\n",
            "ldm {c}!, {{r0, r1, r2, r3}}\n",
            "smlad {a2}, r0, r4, {a2}\n",
            "smlad {a3}, r2, r4, {a3}\n",
            "smlad {a2}, r1, r5, {a2}\n",
            "smlad {a3}, r3, r5, {a3}\n",
        )
    };
}

/// An `asm!` block over the widened octet registers: the column and widened
/// weight pointers and the four accumulators `(c, w, a0, a1, a2, a3)` (in and
/// out), r4 as given (`r4 = [..]`), r0-r3 and r5 as scratch, then the options
/// and the template lines.
#[cfg(corrdepth_dsp)]
macro_rules! wide_asm {
    (($c:ident, $w:ident, $a0:ident, $a1:ident, $a2:ident, $a3:ident), r4 = [$($r4:tt)*],
     $($opt:ident),+; $($line:expr),+) => {
        core::arch::asm!(
            $($line),+,
            c = inout(reg) $c,
            w = inout(reg) $w,
            a0 = inout(reg) $a0,
            a1 = inout(reg) $a1,
            a2 = inout(reg) $a2,
            a3 = inout(reg) $a3,
            $($r4)*,
            out("r0") _,
            out("r1") _,
            out("r2") _,
            out("r3") _,
            out("r5") _,
            options($($opt),+),
        )
    };
}

/// [`dot_octets`] over widened weights: `words.len() == 16 n` column words,
/// `w.len() == 4 n` widened weight words. Cortex-M4/M7: `n % 4` octets first,
/// unrolled (22 instructions each), then four octets per loop round (88, then
/// reload the end from the stack, compare and branch): 91 instructions for 128
/// MACs.
#[cfg(corrdepth_dsp)]
#[inline(always)]
fn dot_octets_wide(words: &[u32], w: &[u32]) -> [i32; 4] {
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    if words.is_empty() || words.len() != 4 * w.len() || !w.len().is_multiple_of(4) {
        return [0; 4];
    }
    let mut c = words.as_ptr();
    let mut wp = w.as_ptr();
    let octets = w.len() / 4;
    if octets % 2 == 1 {
        // SAFETY: reads 16 words from `c` and 4 from `wp`, the first octet of the
        // `octets >= 1` in bounds; r0-r5 are declared clobbered; nothing is written.
        unsafe {
            wide_asm!(
                (c, wp, a0, a1, a2, a3), r4 = [out("r4") _], readonly, nostack;
                wide_quad!(), wide_quad!()
            );
        }
    }
    if octets % 4 >= 2 {
        // SAFETY: as above, the next two octets (`octets % 4 >= 2` remain).
        unsafe {
            wide_asm!(
                (c, wp, a0, a1, a2, a3), r4 = [out("r4") _], readonly, nostack;
                wide_quad!(), wide_quad!(), wide_quad!(), wide_quad!()
            );
        }
    }
    if octets >= 4 {
        // SAFETY: the loop reads the remaining column words from `c` and widened
        // weight words from `wp` (a multiple `>= 4` of four octets), both in
        // bounds; `end` is one past the columns and is kept in an 8-byte slot
        // pushed below sp and popped before the block ends. r0-r5 are declared
        // clobbered; no memory is written other than that slot.
        unsafe {
            let end = words.as_ptr().add(words.len());
            wide_asm!(
                (c, wp, a0, a1, a2, a3), r4 = [inout("r4") end => _], readonly;
                "str r4, [sp, #-8]!",
                "2:",
                wide_quad!(),
                wide_quad!(),
                wide_quad!(),
                wide_quad!(),
                wide_quad!(),
                wide_quad!(),
                wide_quad!(),
                wide_quad!(),
                "ldr r4, [sp]",
                "cmp {c}, r4",
                "bne 2b",
                "add sp, sp, #8"
            );
        }
    }
    let _ = (c, wp);
    [a0, a1, a2, a3]
}

/// Portable version of [`dot_octets_wide`] (Arm cores without DSP instructions).
#[cfg(not(corrdepth_dsp))]
#[inline(always)]
fn dot_octets_wide(words: &[u32], w: &[u32]) -> [i32; 4] {
    let mut acc = [0i32; 4];
    for (x, t) in words.chunks_exact(8).zip(w.chunks_exact(2)) {
        for (j, a) in acc.iter_mut().enumerate() {
            *a = smlad(x[2 * j + 1], t[1], smlad(x[2 * j], t[0], *a));
        }
    }
    acc
}
