//! The 32-bit Arm block's dot products over the interleaved columns
//! ([`super::columns`]): one output channel at a time for all four pixels, eight
//! `SMLAD` per weight word pair (the DSP extension, `cfg(corrdepth_dsp)`), or the
//! same arithmetic in portable code.

use super::words::words;
use super::PIXELS;
use crate::nn::dsp::{smlad, sxtb16, sxtb16_ror8};

/// The four pixels' dot products with one weight row `w` over the interleaved
/// columns as words (`words.len() >= 8 * ceil(w.len() / 4)`).
#[inline(always)]
fn dot_slots(words: &[u32], w: &[i8]) -> [i32; 4] {
    let quads = w.len().div_ceil(4);
    if words.len() < quads * 8 {
        return [0; 4];
    }
    let oct = w.len() / 8;
    let mut acc = dot_octets(&words[..oct * 16], &w[..oct * 8]);
    for q in 2 * oct..quads {
        // The row's tail: at most 7 values, the word zero-padded past the row.
        let v = {
            let g = |k: usize| w.get(4 * q + k).copied().unwrap_or(0) as u8;
            u32::from_le_bytes([g(0), g(1), g(2), g(3)])
        };
        let (t02, t13) = (sxtb16(v), sxtb16_ror8(v));
        for (j, a) in acc.iter_mut().enumerate() {
            let x = &words[8 * q + 2 * j..8 * q + 2 * j + 2];
            *a = smlad(x[1], t13, smlad(x[0], t02, *a));
        }
    }
    acc
}

/// One weight word of [`dot_octets`] (13 instructions, 16 MACs): the word's
/// `LDR`, two `SXTB16` (bytes 0, 2 and 1, 3), two `LDM` of the four pixels'
/// operand pairs (pixels 0-1, 2-3), eight `SMLAD`.
#[cfg(corrdepth_dsp)]
macro_rules! quad {
    () => {
        concat!(
            "ldr {v}, [{w}], #4\n",
            "sxtb16 {t}, {v}, ror #8\n",
            "sxtb16 {v}, {v}\n",
            "ldm {c}!, {{r0, r1, r2, r3}}\n",
            "smlad {a0}, r0, {v}, {a0}\n",
            "smlad {a1}, r2, {v}, {a1}\n",
            "smlad {a0}, r1, {t}, {a0}\n",
            "smlad {a1}, r3, {t}, {a1}\n",
            "ldm {c}!, {{r0, r1, r2, r3}}\n",
            "smlad {a2}, r0, {v}, {a2}\n",
            "smlad {a3}, r2, {v}, {a3}\n",
            "smlad {a2}, r1, {t}, {a2}\n",
            "smlad {a3}, r3, {t}, {a3}\n",
        )
    };
}

/// One octet of [`dot_octets`] (26 instructions, 32 MACs): two [`quad`]s.
#[cfg(corrdepth_dsp)]
macro_rules! octet {
    () => {
        concat!(quad!(), quad!())
    };
}

/// An `asm!` block over the octet registers: the column and weight pointers and
/// the four accumulators `(c, w, a0, a1, a2, a3)` (in and out), the `{t}`
/// operand as given, `{v}` and r0-r3 as scratch, then the options and the
/// template lines.
#[cfg(corrdepth_dsp)]
macro_rules! octet_asm {
    (($c:ident, $w:ident, $a0:ident, $a1:ident, $a2:ident, $a3:ident), t = [$($t:tt)*],
     $($opt:ident),+; $($line:expr),+) => {
        core::arch::asm!(
            $($line),+,
            c = inout(reg) $c,
            w = inout(reg) $w,
            t = $($t)*,
            v = out(reg) _,
            a0 = inout(reg) $a0,
            a1 = inout(reg) $a1,
            a2 = inout(reg) $a2,
            a3 = inout(reg) $a3,
            out("r0") _,
            out("r1") _,
            out("r2") _,
            out("r3") _,
            options($($opt),+),
        )
    };
}

/// Sums over whole octets (8 row values: two quads, 16 column words, 2 weight
/// words): `words.len() == 16 n`, `w.len() == 8 n`. Cortex-M4/M7: `n % 4` octets
/// first, unrolled ([`octet`], 26 instructions each), then four octets per loop
/// round (104, then reload the end from the stack, compare and branch): 107
/// instructions for 128 MACs. (Twelve registers hold the loop; the end pointer
/// lives on the stack because Rust reserves r6, r7 / r11, sp and pc; a target that
/// also reserves r9 (RWPI) would need the portable version.)
#[cfg(corrdepth_dsp)]
#[inline(always)]
fn dot_octets(words: &[u32], w: &[i8]) -> [i32; 4] {
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    if words.is_empty() || words.len() != 2 * w.len() || !w.len().is_multiple_of(8) {
        return [0; 4];
    }
    let mut c = words.as_ptr();
    let mut wp = w.as_ptr();
    let octets = w.len() / 8;
    if octets % 2 == 1 {
        // SAFETY: reads 16 words from `c` and 8 bytes from `wp` (unaligned word
        // loads, one LDR each on ARMv7), the first octet of the `octets >= 1` in
        // bounds; registers r0-r3 are declared clobbered; nothing is written.
        unsafe {
            octet_asm!((c, wp, a0, a1, a2, a3), t = [out(reg) _], readonly, nostack; octet!());
        }
    }
    if octets % 4 >= 2 {
        // SAFETY: as above, the next two octets (`octets % 4 >= 2` remain).
        unsafe {
            octet_asm!(
                (c, wp, a0, a1, a2, a3), t = [out(reg) _], readonly, nostack;
                octet!(), octet!()
            );
        }
    }
    if octets >= 4 {
        // SAFETY: the loop reads the remaining `words` from `c` and bytes of `w`
        // from `wp` (a multiple `>= 4` of four octets), both in bounds; `end` is
        // one past the columns and is kept in an 8-byte slot pushed below sp and
        // popped before the block ends. Registers r0-r3 are declared clobbered; no
        // memory is written other than that slot.
        unsafe {
            let end = words.as_ptr().add(words.len());
            octet_asm!(
                (c, wp, a0, a1, a2, a3), t = [inout(reg) end => _], readonly;
                "str {t}, [sp, #-8]!",
                "2:",
                octet!(),
                octet!(),
                octet!(),
                octet!(),
                "ldr {t}, [sp]",
                "cmp {c}, {t}",
                "bne 2b",
                "add sp, sp, #8"
            );
        }
    }
    let _ = (c, wp);
    [a0, a1, a2, a3]
}

/// Portable version of the octet loop (Arm cores without DSP instructions).
#[cfg(not(corrdepth_dsp))]
#[inline(always)]
fn dot_octets(words: &[u32], w: &[i8]) -> [i32; 4] {
    let mut acc = [0i32; 4];
    for (x, q) in words.chunks_exact(8).zip(w.chunks_exact(4)) {
        let v = super::words::load_u32(q);
        let (t02, t13) = (sxtb16(v), sxtb16_ror8(v));
        for (j, a) in acc.iter_mut().enumerate() {
            *a = smlad(x[2 * j + 1], t13, smlad(x[2 * j], t02, *a));
        }
    }
    acc
}

/// Cortex-M4/M7: one output channel at a time for all four pixels ([`dot_slots`]),
/// into `out[pixel][channel]` (channels past `nb` keep what they held).
#[inline(always)]
pub(super) fn dot_block_i8(
    cols: &[i16],
    _: (usize, usize),
    w: &[i8],
    (w0, ws, nb): (usize, usize, usize),
    out: &mut [[i32; 4]; PIXELS],
) {
    let Some(words) = words(cols) else {
        return;
    };
    // A row's last octet may run on into the next row's weights: their products
    // with the columns' zero padding (values `ws..` of every slot stay zero, see
    // the layout above) add nothing, and the row needs no tail loop.
    let whole = ws.next_multiple_of(8);
    let octet_words = words.get(..2 * whole);
    for j in 0..nb {
        let start = w0 + j * ws;
        let sums = match (octet_words, w.get(start..start + whole)) {
            (Some(words), Some(row)) => dot_octets(words, row),
            // The weights' last row, when it does not end on an octet.
            _ => match w.get(start..start + ws) {
                Some(row) => dot_slots(words, row),
                None => continue,
            },
        };
        for (px, a) in sums.into_iter().enumerate() {
            out[px][j] = a;
        }
    }
}
