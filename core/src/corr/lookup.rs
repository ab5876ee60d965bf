//! The radius-3 lookup and the fusion over source views.
//!
//! Kernels (both produce the layout of the module docs of [`super`]):
//! - [`Kernel::Scalar`]: each of the 49 samples of a level is an independent
//!   bilinear read of four neighbours with per-neighbour bounds checks,
//!   `v = (1-fx)(1-fy) v00 + fx (1-fy) v10 + (1-fx) fy v01 + fx fy v11`, with
//!   `(fx, fy)` the fractional part of the level centre (the offsets are integers).
//! - [`Kernel::Simd`]: the offsets are integers, so all 49 samples of a level share
//!   the fractional weights `(fx, fy)`. The 8x9 patch around the centre is read once
//!   (zero padded, dequantized), interpolated along x for all 8 rows with
//!   `wide::f32x8`, then along y. The results equal the scalar kernel's up to
//!   rounding order (a few f32 ulps of the largest patch value).

use super::{CorrElem, CorrPyramid, CHANNELS, LEVELS, RADIUS, WINDOW, WINDOW_LEN};
use crate::error::{check_len, Error};
use crate::kernel::Kernel;
use wide::f32x8;

/// How the lookups of several source views are combined.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Fusion {
    /// Mean over the views in which the point is in front of the camera (the paper's default).
    Mean,
    /// Element-wise maximum over those views.
    Max,
}

/// One source view's input to [`lookup_fused`].
pub struct ViewLookup<'p, 'a, T: CorrElem> {
    /// The pyramid of the reference and this source view.
    pub pyramid: &'p CorrPyramid<'a, T>,
    /// Level-0 source position of each reference pixel, interleaved `(x, y)`
    /// (`2 * h * w`), e.g. from [`crate::geometry::reproject`].
    pub coords: &'p [f32],
    /// Non-zero where the point lies in front of this source camera (`h * w`).
    pub front: &'p [u8],
}

/// Looks up every reference pixel in every view and fuses the views.
///
/// Writes `h * w * 196` values (HWC, channel order of [`super`]) to `out`. A pixel
/// with no view in front gets zeros. All pyramids must have the same shape.
pub fn lookup_fused<T: CorrElem>(
    kernel: Kernel,
    views: &[ViewLookup<'_, '_, T>],
    fusion: Fusion,
    out: &mut [f32],
) -> Result<(), Error> {
    let first = views.first().ok_or(Error::ViewCount {
        got: 0,
        min: 1,
        max: crate::geometry::MAX_SOURCE_VIEWS,
    })?;
    if views.len() > crate::geometry::MAX_SOURCE_VIEWS {
        return Err(Error::ViewCount {
            got: views.len(),
            min: 1,
            max: crate::geometry::MAX_SOURCE_VIEWS,
        });
    }
    let shape = first.pyramid.shape();
    let n = shape.pixels();
    for v in views {
        if v.pyramid.shape() != shape {
            return Err(Error::BadDimensions {
                what: "pyramids of different shapes in one lookup",
            });
        }
        check_len("coords", v.coords, 2 * n)?;
        check_len("front", v.front, n)?;
    }
    check_len("lookup out", out, n * CHANNELS)?;

    for (p, o) in out.chunks_exact_mut(CHANNELS).enumerate() {
        let o: &mut [f32; CHANNELS] = o.try_into().map_err(|_| Error::BadDimensions {
            what: "lookup output row",
        })?;
        lookup_pixel(kernel, views, fusion, p, o);
    }
    Ok(())
}

/// The fused lookup of one reference pixel `p` into `o` (what [`lookup_fused`]
/// writes for that pixel), without the argument checks: every view's `coords`
/// and `front` must cover `p` (out-of-range pixels read as "no view in front").
/// Returns the number of views in front.
pub fn lookup_pixel<T: CorrElem>(
    kernel: Kernel,
    views: &[ViewLookup<'_, '_, T>],
    fusion: Fusion,
    p: usize,
    o: &mut [f32; CHANNELS],
) -> u32 {
    let f: Sampler<T> = match kernel {
        Kernel::Scalar => sample_scalar,
        Kernel::Simd | Kernel::SimdDot(_) => sample_simd,
    };
    lookup_pixel_with(f, views, fusion, p, o)
}

/// One view's 196 samples of reference pixel `p` at level-0 position `(x, y)`.
pub type Sampler<T> = fn(&CorrPyramid<'_, T>, usize, f32, f32, &mut [f32; CHANNELS]);

/// [`lookup_pixel`] with an explicit sampling kernel (at most
/// [`crate::geometry::MAX_SOURCE_VIEWS`] views are read).
pub fn lookup_pixel_with<T: CorrElem>(
    sample: Sampler<T>,
    views: &[ViewLookup<'_, '_, T>],
    fusion: Fusion,
    p: usize,
    o: &mut [f32; CHANNELS],
) -> u32 {
    let mut probes: heapless::Vec<Probe<'_, '_, T>, { crate::geometry::MAX_SOURCE_VIEWS }> =
        heapless::Vec::new();
    for v in views {
        if v.front.get(p).copied().unwrap_or(0) == 0 || 2 * p + 1 >= v.coords.len() {
            continue;
        }
        let probe = Probe {
            pyramid: v.pyramid,
            x: v.coords[2 * p],
            y: v.coords[2 * p + 1],
        };
        if probes.push(probe).is_err() {
            break;
        }
    }
    fuse(sample, &probes, fusion, p, o);
    probes.len() as u32
}

/// Where one view samples one reference pixel: its pyramid and the level-0
/// source position `(x, y)`.
pub struct Probe<'p, 'a, T: CorrElem> {
    /// The pyramid of the reference and this source view.
    pub pyramid: &'p CorrPyramid<'a, T>,
    /// Level-0 source column.
    pub x: f32,
    /// Level-0 source row.
    pub y: f32,
}

/// Samples reference pixel `p` at every probe with `sample` and fuses the views
/// into `o` (zeros when there is none): the mean divides the sum by the count
/// when there are two or more.
pub fn fuse<T: CorrElem>(
    sample: Sampler<T>,
    probes: &[Probe<'_, '_, T>],
    fusion: Fusion,
    p: usize,
    o: &mut [f32; CHANNELS],
) {
    let mut tmp = [0.0f32; CHANNELS];
    o.fill(0.0);
    for (i, probe) in probes.iter().enumerate() {
        sample(probe.pyramid, p, probe.x, probe.y, &mut tmp);
        match (fusion, i) {
            (Fusion::Mean, _) => o.iter_mut().zip(&tmp).for_each(|(a, b)| *a += b),
            (Fusion::Max, 0) => o.copy_from_slice(&tmp),
            (Fusion::Max, _) => o.iter_mut().zip(&tmp).for_each(|(a, b)| *a = a.max(*b)),
        }
    }
    if fusion == Fusion::Mean && probes.len() > 1 {
        let c = probes.len() as f32;
        o.iter_mut().for_each(|a| *a /= c);
    }
}

/// True when the window around `c` (level size `n`) may touch the level: finite
/// and within `[-R - 1, n + R]`, which also keeps the integer casts in range.
#[inline]
pub(super) fn near(c: f32, n: usize) -> bool {
    c > -(RADIUS as f32) - 1.0 && c < (n + RADIUS) as f32
}

/// Scalar reference of one view's 196 samples for reference pixel `p` at level-0
/// source position `(x, y)`.
pub fn sample_scalar<T: CorrElem>(
    pyr: &CorrPyramid<'_, T>,
    p: usize,
    x: f32,
    y: f32,
    out: &mut [f32; CHANNELS],
) {
    let s = pyr.shape();
    for l in 0..LEVELS {
        let o = &mut out[l * WINDOW_LEN..(l + 1) * WINDOW_LEN];
        let (cx, cy) = (pyr.level_centre(x, l), pyr.level_centre(y, l));
        if !(near(cx, s.level_w(l)) && near(cy, s.level_h(l))) {
            o.fill(0.0);
            continue;
        }
        // Integer offsets: every sample shares the centre's fractional part.
        let (x0, y0) = (libm::floorf(cx), libm::floorf(cy));
        let (fx, fy) = (cx - x0, cy - y0);
        for dx in 0..WINDOW {
            for dy in 0..WINDOW {
                let xi = x0 as isize + dx as isize - RADIUS as isize;
                let yi = y0 as isize + dy as isize - RADIUS as isize;
                let v00 = pyr.value(p, l, xi, yi);
                let v10 = pyr.value(p, l, xi + 1, yi);
                let v01 = pyr.value(p, l, xi, yi + 1);
                let v11 = pyr.value(p, l, xi + 1, yi + 1);
                o[dx * WINDOW + dy] = (1.0 - fx) * (1.0 - fy) * v00
                    + fx * (1.0 - fy) * v10
                    + (1.0 - fx) * fy * v01
                    + fx * fy * v11;
            }
        }
    }
}

/// [`sample_scalar`] with the neighbourhood read once: the 8x8 patch around the
/// centre is loaded (zero padded, dequantized exactly as [`CorrPyramid::value`])
/// and every sample evaluates the scalar kernel's expression in the same order,
/// so the result is **bit-identical** to [`sample_scalar`] (tested). The q8 engine
/// uses it as its fast lookup, keeping q8 results the same for both kernels.
pub fn sample_patch<T: CorrElem>(
    pyr: &CorrPyramid<'_, T>,
    p: usize,
    x: f32,
    y: f32,
    out: &mut [f32; CHANNELS],
) {
    let s = pyr.shape();
    if p >= s.pixels() {
        // A pixel past the pyramid samples nothing, as in [`sample_scalar`].
        out.fill(0.0);
        return;
    }
    let scales = pyr.scales();
    for l in 0..LEVELS {
        let o = &mut out[l * WINDOW_LEN..(l + 1) * WINDOW_LEN];
        let (wl, hl) = (s.level_w(l), s.level_h(l));
        let (cx, cy) = (pyr.level_centre(x, l), pyr.level_centre(y, l));
        if !(near(cx, wl) && near(cy, hl)) {
            o.fill(0.0);
            continue;
        }
        let (x0, y0) = (libm::floorf(cx), libm::floorf(cy));
        let (fx, fy) = (cx - x0, cy - y0);
        let (px0, py0) = (x0 as isize - RADIUS as isize, y0 as isize - RADIUS as isize);
        let mut patch = [[0.0f32; PR]; PR];
        let level = pyr.level(p, l);
        for (r, prow) in patch.iter_mut().enumerate() {
            let yy = py0 + r as isize;
            if yy < 0 || yy >= hl as isize {
                continue;
            }
            for (c, v) in prow.iter_mut().enumerate() {
                let xx = px0 + c as isize;
                if xx >= 0 && xx < wl as isize {
                    *v = level[yy as usize * wl + xx as usize].dequantize(scales[l]);
                }
            }
        }
        let (ax, ay) = (1.0 - fx, 1.0 - fy);
        for dx in 0..WINDOW {
            for dy in 0..WINDOW {
                let (v00, v10) = (patch[dy][dx], patch[dy][dx + 1]);
                let (v01, v11) = (patch[dy + 1][dx], patch[dy + 1][dx + 1]);
                o[dx * WINDOW + dy] = ax * ay * v00 + fx * ay * v10 + ax * fy * v01 + fx * fy * v11;
            }
        }
    }
}

/// Patch rows (window + 1 for the bilinear neighbour) and columns (one more, so the
/// shifted 8-lane load stays inside the patch).
const PR: usize = WINDOW + 1;
const PC: usize = WINDOW + 2;

/// SIMD version of [`sample_scalar`].
pub fn sample_simd<T: CorrElem>(
    pyr: &CorrPyramid<'_, T>,
    p: usize,
    x: f32,
    y: f32,
    out: &mut [f32; CHANNELS],
) {
    let s = pyr.shape();
    if p >= s.pixels() {
        // A pixel past the pyramid samples nothing, as in [`sample_scalar`].
        out.fill(0.0);
        return;
    }
    let scales = pyr.scales();
    for l in 0..LEVELS {
        let o = &mut out[l * WINDOW_LEN..(l + 1) * WINDOW_LEN];
        let (wl, hl) = (s.level_w(l), s.level_h(l));
        let (cx, cy) = (pyr.level_centre(x, l), pyr.level_centre(y, l));
        if !(near(cx, wl) && near(cy, hl)) {
            o.fill(0.0);
            continue;
        }
        let (x0, y0) = (libm::floorf(cx), libm::floorf(cy));
        let (fx, fy) = (cx - x0, cy - y0);
        // Patch origin: window offset -R.
        let (px0, py0) = (x0 as isize - RADIUS as isize, y0 as isize - RADIUS as isize);
        let mut patch = [[0.0f32; PC]; PR];
        let level = pyr.level(p, l);
        let cols_lo = px0.max(0);
        let cols_hi = (px0 + PC as isize).min(wl as isize);
        if cols_lo < cols_hi {
            for (r, prow) in patch.iter_mut().enumerate() {
                let yy = py0 + r as isize;
                if yy < 0 || yy >= hl as isize {
                    continue;
                }
                let src = &level
                    [yy as usize * wl + cols_lo as usize..yy as usize * wl + cols_hi as usize];
                let dst = &mut prow[(cols_lo - px0) as usize..(cols_hi - px0) as usize];
                T::load(src, dst, scales[l]);
            }
        }
        let (ax, bx) = (f32x8::splat(1.0 - fx), f32x8::splat(fx));
        let mut q = [f32x8::ZERO; PR];
        for (qr, prow) in q.iter_mut().zip(patch.iter()) {
            let lo = f32x8::new([
                prow[0], prow[1], prow[2], prow[3], prow[4], prow[5], prow[6], prow[7],
            ]);
            let hi = f32x8::new([
                prow[1], prow[2], prow[3], prow[4], prow[5], prow[6], prow[7], prow[8],
            ]);
            *qr = lo * ax + hi * bx;
        }
        let (ay, by) = (f32x8::splat(1.0 - fy), f32x8::splat(fy));
        for dy in 0..WINDOW {
            let r = (q[dy] * ay + q[dy + 1] * by).to_array();
            for dx in 0..WINDOW {
                o[dx * WINDOW + dy] = r[dx];
            }
        }
    }
}
