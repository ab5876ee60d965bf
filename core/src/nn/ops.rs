//! Element-wise and resampling kernels over HWC maps: bilinear 2x upsampling,
//! residual add + ReLU, and the GRU cell's gate arithmetic, each in float and q8.
//!
//! Upsampling follows the project's pixel-centre rule: output index `i` samples
//! input position `(i + 0.5) / 2 - 0.5`, clamped to `[0, n - 1]`, bilinearly (the
//! weights are 0, 1/4, 3/4 or 1). Float: `(1 - fy) ((1 - fx) v00 + fx v10) + fy
//! ((1 - fx) v01 + fx v11)` in f32. q8: the same with the weights in quarters, the
//! sum in sixteenths rounded by `(s + 8) >> 4` (ties toward +infinity); the scale
//! is unchanged.

use super::conv::FloatElem;
use super::quant::{mul_q15, q15_to_i8, sigmoid_q, tanh_q};
use crate::error::{check_len, Error};

/// Source index pair and the weight of the second, in quarters, for output `i` of
/// a 2x upsampling of `n` samples.
#[inline]
fn taps(i: usize, n: usize) -> (usize, usize, i32) {
    // (i + 0.5) / 2 - 0.5 = (2i - 1) / 4.
    let q = 2 * i as isize - 1; // position in quarters
    if q <= 0 {
        return (0, 0, 0);
    }
    let i0 = (q / 4) as usize;
    let f = (q % 4) as i32;
    if i0 >= n - 1 {
        return (n - 1, n - 1, 0);
    }
    (i0, i0 + 1, f)
}

fn check_up<T, U>(h: usize, w: usize, c: usize, src: &[T], dst: &[U]) -> Result<(), Error> {
    if h == 0 || w == 0 || c == 0 {
        return Err(Error::BadDimensions {
            what: "upsampling of an empty map",
        });
    }
    check_len("upsample input", src, h * w * c)?;
    check_len("upsample output", dst, 4 * h * w * c)
}

/// Bilinear 2x upsampling of a float `h x w x c` map into `2h x 2w x c`.
pub fn up2_float<T: FloatElem, U: FloatElem>(
    h: usize,
    w: usize,
    c: usize,
    src: &[T],
    dst: &mut [U],
) -> Result<(), Error> {
    check_up(h, w, c, src, dst)?;
    for oy in 0..2 * h {
        let (y0, y1, fy) = taps(oy, h);
        let fy = fy as f32 * 0.25;
        for ox in 0..2 * w {
            let (x0, x1, fx) = taps(ox, w);
            let fx = fx as f32 * 0.25;
            let o = &mut dst[(oy * 2 * w + ox) * c..(oy * 2 * w + ox + 1) * c];
            for (ch, v) in o.iter_mut().enumerate() {
                let g = |y: usize, x: usize| src[(y * w + x) * c + ch].to_f32();
                let top = (1.0 - fx) * g(y0, x0) + fx * g(y0, x1);
                let bot = (1.0 - fx) * g(y1, x0) + fx * g(y1, x1);
                *v = U::from_f32((1.0 - fy) * top + fy * bot);
            }
        }
    }
    Ok(())
}

/// Bilinear 2x upsampling of an int8 map (same scale in and out).
///
/// Separably, with the same integer sum: each output row blends its two input
/// rows, `v(x) = (4 - fy) top(x) + fy bottom(x)` (quarters), once per input
/// column and channel; output columns `2k` and `2k + 1` are then
/// `(v(k - 1) + 3 v(k) + 8) >> 4` and `(3 v(k) + v(k + 1) + 8) >> 4`, with `v`
/// clamped at the row's ends (the centre rule's weights: `taps`). The weights sum
/// to 16, so values in `[-127, 127]` stay inside it: no saturation is needed.
///
/// Two loops for the same integers (tested against the direct four-tap sum):
/// `up2_i8_channels`, one channel at a time (32-bit Arm, and maps of more than
/// [`UP2_LANES`] channels), and `up2_i8_pixels`, all channels of a pixel at
/// once in contiguous lanes (elsewhere: the compiler's vectors, 16 int16 lanes
/// per AVX2 instruction).
pub fn up2_i8(h: usize, w: usize, c: usize, src: &[i8], dst: &mut [i8]) -> Result<(), Error> {
    check_up(h, w, c, src, dst)?;
    #[cfg(not(target_arch = "arm"))]
    if c <= UP2_LANES {
        up2_i8_pixels(h, w, c, src, dst);
        return Ok(());
    }
    up2_i8_channels(h, w, c, src, dst);
    Ok(())
}

/// Most channels `up2_i8_pixels` holds per pixel.
pub const UP2_LANES: usize = 64;

/// [`up2_i8`] one channel at a time, the input columns read at a stride of `c`
/// (sizes checked by the caller).
fn up2_i8_channels(h: usize, w: usize, c: usize, src: &[i8], dst: &mut [i8]) {
    let row = |y: usize| &src[y * w * c..(y + 1) * w * c];
    for (oy, out_row) in dst.chunks_exact_mut(2 * w * c).enumerate() {
        let (y0, y1, fy) = taps(oy, h);
        let (top, bottom) = (row(y0), row(y1));
        for ch in 0..c {
            let mut column = top[ch..]
                .iter()
                .step_by(c)
                .zip(bottom[ch..].iter().step_by(c))
                .map(|(&a, &d)| (4 - fy) * a as i32 + fy * d as i32);
            let Some(mut here) = column.next() else {
                continue;
            };
            let mut left = here;
            for pair in out_row.chunks_exact_mut(2 * c) {
                let right = column.next().unwrap_or(here);
                pair[ch] = ((left + 3 * here + 8) >> 4) as i8;
                pair[c + ch] = ((3 * here + right + 8) >> 4) as i8;
                (left, here) = (here, right);
            }
        }
    }
}

/// [`up2_i8`] a pixel at a time, its `c <= UP2_LANES` channels in chunks of 16
/// int16 lanes (`wide::i16x16`): the blended columns `v(k - 1), v(k), v(k + 1)` in
/// three rotating buffers (`|v| <= 4 * 127`, `|v(k - 1) + 3 v(k) + 8| <= 2,040`:
/// int16 holds every sum, and `>>` on int16 is the same arithmetic shift as on
/// int32). A chunk always loads and stores 16 values: past a pixel's channels it
/// reads the next pixel's (or zeros past the map) and writes lanes that the next
/// chunk's or pixel's stores overwrite, since every output row is written in
/// address order; only a store that would pass the end of `dst` keeps to its
/// channels.
#[cfg_attr(target_arch = "arm", allow(dead_code))]
fn up2_i8_pixels(h: usize, w: usize, c: usize, src: &[i8], dst: &mut [i8]) {
    use wide::{i16x16, i8x16};
    const CHUNKS: usize = UP2_LANES / 16;
    let chunks = c.div_ceil(16).min(CHUNKS);
    let load = |at: usize| {
        let mut a = [0i8; 16];
        match src.get(at..at + 16) {
            Some(v) => a.copy_from_slice(v),
            None => {
                let v = src.get(at..).unwrap_or(&[]);
                a[..v.len()].copy_from_slice(v);
            }
        }
        i16x16::from_i8x16(i8x16::new(a))
    };
    let mut v = [[i16x16::ZERO; CHUNKS]; 3];
    let (three, eight) = (i16x16::splat(3), i16x16::splat(8));
    let row_len = 2 * w * c;
    for oy in 0..2 * h {
        let (y0, y1, fy) = taps(oy, h);
        let (ft, fb) = (i16x16::splat((4 - fy) as i16), i16x16::splat(fy as i16));
        let blend = |k: usize, v: &mut [i16x16; CHUNKS]| {
            for (j, v) in v.iter_mut().enumerate().take(chunks) {
                let at = k * c + 16 * j;
                *v = ft * load(y0 * w * c + at) + fb * load(y1 * w * c + at);
            }
        };
        // `v(-1) = v(0)` and `v(w) = v(w - 1)` (clamped); the buffers rotate by index.
        blend(0, &mut v[0]);
        blend(0, &mut v[1]);
        let (mut left, mut here) = (0, 1);
        let out_row = oy * row_len;
        for k in 0..w {
            let right = 3 - left - here;
            blend((k + 1).min(w - 1), &mut v[right]);
            // The even output pixel's chunks, then the odd one's (in address order).
            for j in 0..chunks {
                let (l, m) = (v[left][j], v[here][j]);
                let at = out_row + 2 * k * c + 16 * j;
                store16(dst, at, (l + three * m + eight) >> 4, (c - 16 * j).min(16));
            }
            for j in 0..chunks {
                let (m, r) = (v[here][j], v[right][j]);
                let at = out_row + (2 * k + 1) * c + 16 * j;
                store16(dst, at, (three * m + r + eight) >> 4, (c - 16 * j).min(16));
            }
            (left, here) = (here, right);
        }
    }
}

/// The 16 int16 lanes of `v` (each in `[-127, 127]`) as int8 at `dst[at..]`, or
/// only the first `n` where 16 would pass the end of `dst`.
#[inline(always)]
fn store16(dst: &mut [i8], at: usize, v: wide::i16x16, n: usize) {
    let b = wide::i8x16::from_i16x16_saturate(v).to_array();
    match dst.get_mut(at..at + 16) {
        Some(d) => d.copy_from_slice(&b),
        None => {
            if let Some(d) = dst.get_mut(at..at + n) {
                d.copy_from_slice(&b[..n]);
            }
        }
    }
}

/// Residual block output, float: `y = relu(x + y)` in place.
pub fn add_relu_float<T: FloatElem>(x: &[T], y: &mut [T]) -> Result<(), Error> {
    check_len("residual output", y, x.len())?;
    for (a, b) in x.iter().zip(y.iter_mut()) {
        *b = T::from_f32((a.to_f32() + b.to_f32()).max(0.0));
    }
    Ok(())
}

/// Residual block output, q8: `y = clamp((x mx + y my + 2^15) >> 16, 0, 127)`
/// (`mx = round(2^16 s_x / s_out)`, `my` likewise; the sum in i64).
pub fn add_relu_q8(x: &[i8], y: &mut [i8], mx: i32, my: i32) -> Result<(), Error> {
    check_len("residual output", y, x.len())?;
    for (a, b) in x.iter().zip(y.iter_mut()) {
        let s = *a as i64 * mx as i64 + *b as i64 * my as i64 + (1 << 15);
        *b = (s >> 16).clamp(0, 127) as i8;
    }
    Ok(())
}

/// `sigmoid(x) = (1 + tanh(x / 2)) / 2` (the reference's form, no overflow).
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    0.5 * (1.0 + libm::tanhf(0.5 * x))
}

/// Float gate arithmetic, step 1: `z = sigmoid(z)`, `r = sigmoid(r)` in place, and
/// `rh = r * h`.
pub fn gru_gates_float<T: FloatElem>(
    h: &[T],
    z: &mut [T],
    r: &mut [T],
    rh: &mut [T],
) -> Result<(), Error> {
    let n = h.len();
    check_len("gru z", z, n)?;
    check_len("gru r", r, n)?;
    check_len("gru rh", rh, n)?;
    for i in 0..n {
        z[i] = T::from_f32(sigmoid(z[i].to_f32()));
        let rv = sigmoid(r[i].to_f32());
        r[i] = T::from_f32(rv);
        rh[i] = T::from_f32(rv * h[i].to_f32());
    }
    Ok(())
}

/// Float gate arithmetic, step 2: `h = h + z (tanh(q) - h)` in place.
pub fn gru_update_float<T: FloatElem>(h: &mut [T], z: &[T], q: &[T]) -> Result<(), Error> {
    let n = h.len();
    check_len("gru z", z, n)?;
    check_len("gru q", q, n)?;
    for i in 0..n {
        let hv = h[i].to_f32();
        let qv = libm::tanhf(q[i].to_f32());
        h[i] = T::from_f32(hv + z[i].to_f32() * (qv - hv));
    }
    Ok(())
}

/// q8 gate arithmetic, step 1: `z`, `r` (Q3.12 in) become Q0.15 gates in place;
/// `rh8 = q15_to_i8(r h)` (the int8 input of `convq`).
pub fn gru_gates_q8(h: &[i16], z: &mut [i16], r: &mut [i16], rh8: &mut [i8]) -> Result<(), Error> {
    let n = h.len();
    check_len("gru z", z, n)?;
    check_len("gru r", r, n)?;
    check_len("gru rh", rh8, n)?;
    for i in 0..n {
        z[i] = sigmoid_q(z[i]);
        r[i] = sigmoid_q(r[i]);
        rh8[i] = q15_to_i8(mul_q15(r[i] as i32, h[i] as i32) as i16);
    }
    Ok(())
}

/// q8 gate arithmetic, step 2: `h = sat(h + ((z (tanh(q) - h) + 2^14) >> 15))` in
/// Q0.15, and `h8 = q15_to_i8(h)`.
pub fn gru_update_q8(h: &mut [i16], z: &[i16], q: &[i16], h8: &mut [i8]) -> Result<(), Error> {
    let n = h.len();
    check_len("gru z", z, n)?;
    check_len("gru q", q, n)?;
    check_len("gru h8", h8, n)?;
    for i in 0..n {
        let hv = h[i] as i32;
        let qv = tanh_q(q[i]) as i32;
        let v = (hv + mul_q15(z[i] as i32, qv - hv)).clamp(-32767, 32767) as i16;
        h[i] = v;
        h8[i] = q15_to_i8(v);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upsampling_weights_follow_the_centre_rule() {
        for n in [1usize, 2, 5, 20] {
            for i in 0..2 * n {
                let (a, b, f) = taps(i, n);
                let s = crate::geometry::scale_coord(i as f32, 2.0).clamp(0.0, (n - 1) as f32);
                let v = a as f32 + (b as f32 - a as f32) * f as f32 * 0.25;
                assert!((v - s).abs() < 1e-6, "n {n} i {i}: {v} vs {s}");
            }
        }
    }

    /// The separable q8 upsampling equals the direct four-tap sum of the
    /// centre rule, `((4 - fy) ((4 - fx) a + fx b) + fy ((4 - fx) d + fx e) + 8) >> 4`,
    /// on every shape edge (one row, one column), the whole int8 range, and channel
    /// counts that fill 16-lane chunks partly (5, 12, 29) and wholly (16, 48, 64).
    #[test]
    fn int_upsampling_is_the_direct_sum() {
        for (h, w, c) in [
            (1, 1, 1),
            (1, 4, 3),
            (4, 1, 2),
            (3, 5, 2),
            (2, 3, 5),
            (2, 2, 16),
            (1, 3, 20),
            (3, 6, 12),
            (2, 5, 5),
            (2, 3, 48),
            (2, 2, 64),
            (3, 4, 29),
        ] {
            let src: [i8; 1024] =
                core::array::from_fn(|i| ((i as i32 * 73 + 11) % 255 - 127) as i8);
            let src = &src[..h * w * c];
            for kernel in [up2_i8_channels, up2_i8_pixels] {
                let mut got = [0i8; 4096];
                kernel(h, w, c, src, &mut got[..4 * h * w * c]);
                for oy in 0..2 * h {
                    let (y0, y1, fy) = taps(oy, h);
                    for ox in 0..2 * w {
                        let (x0, x1, fx) = taps(ox, w);
                        for ch in 0..c {
                            let v = |y: usize, x: usize| src[(y * w + x) * c + ch] as i32;
                            let top = (4 - fx) * v(y0, x0) + fx * v(y0, x1);
                            let bottom = (4 - fx) * v(y1, x0) + fx * v(y1, x1);
                            let want = ((4 - fy) * top + fy * bottom + 8) >> 4;
                            let at = (oy * 2 * w + ox) * c + ch;
                            assert_eq!(got[at] as i32, want, "{h}x{w}x{c} at {oy},{ox},{ch}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn int_and_float_upsampling_agree() {
        let (h, w, c) = (3, 5, 2);
        let mixed: [i8; 30] =
            core::array::from_fn(|i| ((i as i8).wrapping_mul(37) % 100).wrapping_sub(50));
        // The extremes: the int8 sum is not saturated, so it must stay in range.
        let extremes: [i8; 30] =
            core::array::from_fn(|i| if (i * 7) % 3 == 0 { 127 } else { -127 });
        for src in [mixed, extremes] {
            let srcf: [f32; 30] = core::array::from_fn(|i| src[i] as f32);
            let mut a = [0i8; 120];
            let mut b = [0f32; 120];
            up2_i8(h, w, c, &src, &mut a).unwrap();
            up2_float(h, w, c, &srcf, &mut b).unwrap();
            for (x, y) in a.iter().zip(&b) {
                assert!((*x as f32 - y).abs() <= 0.5 && *x >= -127, "{x} vs {y}");
            }
        }
    }
}
