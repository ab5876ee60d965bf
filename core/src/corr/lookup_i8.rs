//! The q8 engine's lookup: bilinear sampling in integers on the int8 pyramid.
//!
//! The float lookup ([`super::sample_scalar`]) samples level `l` of one view at
//! `c_l + (dx, dy)` as `v = sum_ab w_a(fx) w_b(fy) q_ab s_l`, with `q_ab` the four
//! int8 neighbours, `s_l` the level's scale and `(fx, fy)` the fractional part of
//! the centre, shared by all 49 samples of the level (the offsets are integers).
//! Here, per level, the four weights are rounded once to Q14,
//! `W_ab = round(2^14 w_a(fx) w_b(fy))` (the products in f32, IEEE, so the same
//! on every target), and every sample is the integer
//! `S = W_00 q_00 + W_10 q_10 + W_01 q_01 + W_11 q_11` (`|S| < 2^23`). The views in
//! front are summed, and one rescale per level and view count `k` takes the sum to
//! the int8 input of the next convolution (scale `s_out`):
//! `out = sat127(round(sum_v S_v * s_l / (k * s_out * 2^14)))` ([`LookupRescale`];
//! every q8 pyramid has the file's level scales, so one table serves all views).
//!
//! Error against the float lookup before the final rounding: each `W_ab` is within
//! `2^-15` of `2^14`-scaled exact weight, so `|S / 2^14 - sum w q| <= 4 * 127 *
//! 2^-15 < 0.016` pyramid steps `s_l` per view; the mean over views keeps that
//! bound. The result is therefore the float lookup's int8 value, or one step away
//! where that value lies within 0.016 s_l / s_out of a rounding boundary.
//!
//! Kernels, bit-identical (integer sums that cannot overflow):
//! [`accumulate_scalar`] reads the four neighbours of every sample with bounds
//! checks; [`accumulate_patch`] reads the 8x8 patch around the centre once into
//! int16 (zero padded) and, on Cortex-M with the DSP extension, forms each sample
//! with two `SMLAD`s on neighbouring pairs.

use super::lookup::near;
use super::{CorrPyramid, CHANNELS, LEVELS, RADIUS, WINDOW, WINDOW_LEN};
use crate::error::Error;
use crate::geometry::MAX_SOURCE_VIEWS;
use crate::nn::quant::Requant;

/// One in Q14, the scale of the bilinear weights.
const ONE_Q14: f32 = 16384.0;

/// The rescales from summed integer samples to int8 lookup values, per view count
/// (`rescale[k - 1]`) and level.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LookupRescale {
    /// `rescale[k - 1][l]` applies `s_l / (k * s_out * 2^14)`.
    pub rescale: [[Requant; LEVELS]; MAX_SOURCE_VIEWS],
}

impl LookupRescale {
    /// The table for pyramid level scales `levels` and output scale `out` (all
    /// finite and > 0).
    pub fn new(levels: [f32; LEVELS], out: f32, what: &'static str) -> Result<Self, Error> {
        let mut table = LookupRescale::default();
        for (k, row) in table.rescale.iter_mut().enumerate() {
            for (rescale, &level) in row.iter_mut().zip(&levels) {
                let factor = level as f64 / ((k + 1) as f64 * out as f64 * ONE_Q14 as f64);
                *rescale = Requant::from_scale(factor).ok_or(Error::BadWeights {
                    tensor: what,
                    what: "lookup scale must be finite and > 0",
                })?;
            }
        }
        Ok(table)
    }

    /// The int8 values of `sums`, the samples of `views` views summed (0 views:
    /// zeros).
    pub fn apply(&self, sums: &[i32; CHANNELS], views: usize, out: &mut [i8; CHANNELS]) {
        let Some(row) = views.checked_sub(1).and_then(|k| self.rescale.get(k)) else {
            out.fill(0);
            return;
        };
        for ((o, s), rescale) in out
            .chunks_exact_mut(WINDOW_LEN)
            .zip(sums.chunks_exact(WINDOW_LEN))
            .zip(row)
        {
            match rescale.high_word() {
                Some(high) => {
                    for (o, &s) in o.iter_mut().zip(s) {
                        *o = high.to_i8(s, -127);
                    }
                }
                None => {
                    for (o, &s) in o.iter_mut().zip(s) {
                        *o = rescale.to_i8(s, -127);
                    }
                }
            }
        }
    }
}

/// The four Q14 bilinear weights `[W_00, W_10, W_01, W_11]` of the fractional
/// position `(fx, fy)` in `[0, 1)` (index `a + 2b`: `a` the x neighbour, `b` the y
/// neighbour). Each is `round(2^14 w)`, `0 <= W <= 2^14`.
#[inline]
pub fn weights_q14(fx: f32, fy: f32) -> [i32; 4] {
    let (ax, ay) = (1.0 - fx, 1.0 - fy);
    // Non-negative, so adding 0.5 and truncating rounds half up.
    let q = |w: f32| (w * ONE_Q14 + 0.5) as i32;
    [q(ax * ay), q(fx * ay), q(ax * fy), q(fx * fy)]
}

/// One level of one view's lookup: the level's values (`hl x wl`, row-major),
/// the window's top-left sample position `(x0 - R, y0 - R)` and the Q14 weights.
struct Window<'l> {
    level: &'l [i8],
    wl: usize,
    hl: usize,
    px0: isize,
    py0: isize,
    w: [i32; 4],
}

/// Calls `visit` with every level of reference pixel `p` whose window around
/// level-0 source position `(x, y)` can touch the level (finite coordinates),
/// and that level's 49 sums; pixels past the pyramid visit nothing.
#[inline(always)]
fn each_window(
    pyr: &CorrPyramid<'_, i8>,
    p: usize,
    (x, y): (f32, f32),
    sums: &mut [i32; CHANNELS],
    mut visit: impl FnMut(&Window<'_>, &mut [i32; WINDOW_LEN]),
) {
    let s = pyr.shape();
    if p >= s.pixels() {
        return;
    }
    for (l, o) in sums.chunks_exact_mut(WINDOW_LEN).enumerate() {
        let (wl, hl) = (s.level_w(l), s.level_h(l));
        let (cx, cy) = (pyr.level_centre(x, l), pyr.level_centre(y, l));
        let Ok(o) = <&mut [i32; WINDOW_LEN]>::try_from(o) else {
            continue;
        };
        if !(near(cx, wl) && near(cy, hl)) {
            continue;
        }
        let (x0, y0) = (libm::floorf(cx), libm::floorf(cy));
        let window = Window {
            level: pyr.level(p, l),
            wl,
            hl,
            px0: x0 as isize - RADIUS as isize,
            py0: y0 as isize - RADIUS as isize,
            w: weights_q14(cx - x0, cy - y0),
        };
        visit(&window, o);
    }
}

/// Scalar reference: adds one view's 196 integer samples `S` of reference pixel
/// `p` at level-0 source position `(x, y)` to `sums` (channel order of
/// [`super`]); every neighbour read with its own bounds check (0 outside).
pub fn accumulate_scalar(
    pyr: &CorrPyramid<'_, i8>,
    p: usize,
    x: f32,
    y: f32,
    sums: &mut [i32; CHANNELS],
) {
    each_window(pyr, p, (x, y), sums, |win, o| {
        let read = |xi: isize, yi: isize| -> i32 {
            if xi < 0 || yi < 0 || xi >= win.wl as isize || yi >= win.hl as isize {
                return 0;
            }
            win.level
                .get(yi as usize * win.wl + xi as usize)
                .map_or(0, |&q| q as i32)
        };
        let w = win.w;
        for dx in 0..WINDOW {
            for dy in 0..WINDOW {
                let (xi, yi) = (win.px0 + dx as isize, win.py0 + dy as isize);
                o[dx * WINDOW + dy] += w[0] * read(xi, yi)
                    + w[1] * read(xi + 1, yi)
                    + w[2] * read(xi, yi + 1)
                    + w[3] * read(xi + 1, yi + 1);
            }
        }
    });
}

/// Patch side: the window plus the bilinear neighbour.
const PATCH: usize = WINDOW + 1;

/// [`accumulate_scalar`] with the 8x8 neighbourhood of each level read once
/// (int16, zero padded): bit-identical (tested).
pub fn accumulate_patch(
    pyr: &CorrPyramid<'_, i8>,
    p: usize,
    x: f32,
    y: f32,
    sums: &mut [i32; CHANNELS],
) {
    each_window(pyr, p, (x, y), sums, |win, o| {
        let patch = read_patch(win.level, win.wl, win.hl, win.px0, win.py0);
        sample_level(&patch, win.w, o);
    });
}

/// The `PATCH x PATCH` values of `level` (`hl x wl`, row-major) from column `px0`,
/// row `py0` on, 0 outside the level.
#[inline]
fn read_patch(level: &[i8], wl: usize, hl: usize, px0: isize, py0: isize) -> [[i16; PATCH]; PATCH] {
    let mut patch = [[0i16; PATCH]; PATCH];
    let cols_lo = px0.max(0);
    let cols_hi = (px0 + PATCH as isize).min(wl as isize);
    if cols_lo >= cols_hi {
        return patch;
    }
    for (r, row) in patch.iter_mut().enumerate() {
        let yy = py0 + r as isize;
        if yy < 0 || yy >= hl as isize {
            continue;
        }
        let start = yy as usize * wl;
        let Some(src) = level.get(start + cols_lo as usize..start + cols_hi as usize) else {
            continue;
        };
        // A whole row inside the level: a fixed-length copy the compiler unrolls.
        if let Ok(whole) = <&[i8; PATCH]>::try_from(src) {
            *row = whole.map(i16::from);
            continue;
        }
        let dst = &mut row[(cols_lo - px0) as usize..];
        for (d, &q) in dst.iter_mut().zip(src) {
            *d = q as i16;
        }
    }
    patch
}

/// The 49 samples of one level from its patch, added to `o` (`dx` major): each
/// row `dy`'s seven samples at once in the lanes of an `i32x8` (the patch rows
/// and the same rows shifted by one pixel, against the four weights), then added
/// to their places in `o` (x86-64, aarch64; the same integers as
/// [`accumulate_scalar`], tested).
#[cfg(not(any(corrdepth_dsp, target_arch = "arm")))]
#[inline]
fn sample_level(patch: &[[i16; PATCH]; PATCH], w: [i32; 4], o: &mut [i32; WINDOW_LEN]) {
    use wide::i32x8;
    // A row's samples must fit the eight lanes (RADIUS 3: seven).
    const { assert!(PATCH <= 8) };
    let widen = |r: &[i16; PATCH], from: usize| {
        i32x8::new(core::array::from_fn(|i| {
            r.get(from + i).map_or(0, |&v| v as i32)
        }))
    };
    let [w0, w1, w2, w3] = w.map(i32x8::splat);
    let (mut top, mut top1) = (widen(&patch[0], 0), widen(&patch[0], 1));
    for dy in 0..WINDOW {
        let (bottom, bottom1) = (widen(&patch[dy + 1], 0), widen(&patch[dy + 1], 1));
        let r = (w0 * top + w1 * top1 + w2 * bottom + w3 * bottom1).to_array();
        for (dx, v) in r.iter().enumerate().take(WINDOW) {
            o[dx * WINDOW + dy] += v;
        }
        (top, top1) = (bottom, bottom1);
    }
}

/// The 49 samples of one level from its patch, added to `o` (`dx` major).
#[cfg(all(not(corrdepth_dsp), target_arch = "arm"))]
#[inline]
fn sample_level(patch: &[[i16; PATCH]; PATCH], w: [i32; 4], o: &mut [i32; WINDOW_LEN]) {
    for dx in 0..WINDOW {
        for dy in 0..WINDOW {
            let (top, bottom) = (&patch[dy], &patch[dy + 1]);
            o[dx * WINDOW + dy] += w[0] * top[dx] as i32
                + w[1] * top[dx + 1] as i32
                + w[2] * bottom[dx] as i32
                + w[3] * bottom[dx + 1] as i32;
        }
    }
}

/// The 49 samples of one level from its patch, added to `o` (`dx` major): each
/// sample two `SMLAD`s, on the pairs `(top[dx], top[dx + 1])` and
/// `(bottom[dx], bottom[dx + 1])` read as one word each, against the packed weight
/// pairs `(W_00, W_10)` and `(W_01, W_11)` (every `W <= 2^14` fits a signed
/// halfword).
#[cfg(corrdepth_dsp)]
#[inline]
fn sample_level(patch: &[[i16; PATCH]; PATCH], w: [i32; 4], o: &mut [i32; WINDOW_LEN]) {
    use crate::nn::dsp::smlad;
    let pack = |a: i32, b: i32| (a as u32 & 0xffff) | ((b as u32) << 16);
    let (top_w, bottom_w) = (pack(w[0], w[1]), pack(w[2], w[3]));
    for (dx, column) in o.chunks_exact_mut(WINDOW).enumerate() {
        // Each row's pair is the bottom pair of one sample and the top of the next.
        let mut top = pair(&patch[0], dx);
        for (dy, acc) in column.iter_mut().enumerate() {
            let bottom = pair(&patch[dy + 1], dx);
            *acc = smlad(bottom, bottom_w, smlad(top, top_w, *acc));
            top = bottom;
        }
    }
}

/// `(row[dx], row[dx + 1])` as one word, `row[dx]` in the low halfword (one
/// unaligned load on Cortex-M; `dx + 1 < PATCH`).
#[cfg(corrdepth_dsp)]
#[inline(always)]
fn pair(row: &[i16; PATCH], dx: usize) -> u32 {
    match row.get(dx..dx + 2) {
        // SAFETY (the load): two readable i16 (4 bytes) at `dx`; `read_unaligned`
        // has no alignment requirement and any bits are a valid u32.
        Some(two) => {
            let word = unsafe { two.as_ptr().cast::<u32>().read_unaligned() };
            if cfg!(target_endian = "big") {
                word.rotate_left(16)
            } else {
                word
            }
        }
        None => 0,
    }
}
