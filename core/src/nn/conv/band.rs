//! The q8 SIMD kernel's row band: a multi-part input packed into one part, a
//! kernel's height of rows by a tile of columns at a time.
//!
//! A convolution over several [`Part`]s (the upsampling fusions' log-depth +
//! upsampled features + skip connection, the GRUs' hidden state + motion +
//! context) gathers each pixel's values part by part, few channels at a time
//! (1 + 12 + 3 channels in the last fusion): on Cortex-M that cost more than the
//! multiply-adds. The band copies the input a tile of [`TILE`] output columns
//! reads, `kh` rows of `TILE + kw - 1` pixels, into one contiguous HWC buffer of
//! `cin` channels, each input row once per tile (rows still needed by the next
//! output row move up), so that the gather sees a one-part input whose kernel
//! rows are contiguous runs. Pixels outside the input are zero pixels in the
//! band, exactly the zero padding, so the gathered columns and every sum are the
//! values the per-part gather gives. Stride 1 and up to the instruction set's
//! `Isa::BAND_CHANNELS` input channels only (64: the upsampling fusions and the
//! tiny spec's flow GRU; 96 on x86-64, whose scratch is larger anyway); other
//! inputs gather part by part.
//!
//! Layout: band row `ky`, column `b` holds input pixel `(oy + ky - kh / 2,
//! x0 + b - kw / 2)` for output row `oy` of the tile starting at output column
//! `x0`. The band is the input of [`Band::shape`] (`kh` rows, `TILE + kw - 1`
//! columns), whose output pixel `(kh / 2, ox - x0 + kw / 2)` reads exactly the
//! receptive field of output pixel `(oy, ox)`.

use super::shape::{ConvShape, Part};

/// Output columns per band tile. Small, because the band lives in the arena
/// (the tiny q8 arena has 512 KiB); a multiple of every target's
/// block's pixels (`Block::PIXELS`).
pub const TILE: usize = 8;

/// int8 values of the band of shape `s`: `kh * (TILE + kw - 1) * cin`; 0 when
/// `s` does not go through the band (a stride other than 1, or more than
/// `max_channels` input channels: the instruction set's
/// [`Isa::BAND_CHANNELS`](super::isa::Isa::BAND_CHANNELS)).
pub(super) const fn len(s: &ConvShape, max_channels: usize) -> usize {
    if s.stride != 1 || s.cin > max_channels {
        return 0;
    }
    s.kh * (TILE + s.kw - 1) * s.cin
}

/// The band over a borrowed buffer; see the module documentation.
pub(super) struct Band<'a> {
    buf: &'a mut [i8],
    /// The band's own shape: `kh` rows, `TILE + kw - 1` columns, stride 1.
    pub(super) shape: ConvShape,
    /// First output column of the current tile.
    x0: usize,
    /// Input row of `ky = 0` the band holds, once packed for this tile.
    held: Option<isize>,
}

impl<'a> Band<'a> {
    /// A band for shape `s` in `buf` (at least [`len`] values); `None` if `buf`
    /// is shorter or `s` does not go through the band.
    pub(super) fn new(s: &ConvShape, max_channels: usize, buf: &'a mut [i8]) -> Option<Self> {
        if len(s, max_channels) == 0 {
            return None;
        }
        let buf = buf.get_mut(..len(s, max_channels))?;
        Some(Band {
            buf,
            shape: ConvShape {
                h: s.kh,
                w: TILE + s.kw - 1,
                ..*s
            },
            x0: 0,
            held: None,
        })
    }

    /// Starts the tile of output columns `x0 .. x0 + TILE`.
    pub(super) fn start_tile(&mut self, x0: usize) {
        self.x0 = x0;
        self.held = None;
    }

    /// The band's output pixel `(row, column)` that reads the receptive field of
    /// output pixel `(oy, ox)` of the tile (`ox` in it).
    pub(super) fn pixel(&self, ox: usize) -> (usize, usize) {
        (self.shape.kh / 2, ox - self.x0 + self.shape.kw / 2)
    }

    /// Makes the band hold the receptive rows of output row `oy` of `s` over the
    /// tile, from `parts` (whose channels add up to `s.cin`, checked by the
    /// caller): rows still in the band from the previous output row move up,
    /// the others are packed.
    pub(super) fn pack(&mut self, s: &ConvShape, parts: &[Part<'_, i8>], oy: usize) {
        let first = oy as isize - (s.kh / 2) as isize;
        let row = self.shape.w * s.cin;
        let keep = match self.held {
            Some(p) if first >= p && ((first - p) as usize) < s.kh => {
                let shift = (first - p) as usize;
                self.buf.copy_within(shift * row..s.kh * row, 0);
                s.kh - shift
            }
            _ => 0,
        };
        let xs = self.x0 as isize - (s.kw / 2) as isize;
        for ky in keep..s.kh {
            let dst = &mut self.buf[ky * row..(ky + 1) * row];
            pack_row(s, parts, first + ky as isize, xs, dst);
        }
        self.held = Some(first);
    }

    /// The band as the one input part of [`Band::shape`].
    pub(super) fn part(&self) -> Part<'_, i8> {
        Part {
            data: &*self.buf,
            c: self.shape.cin,
        }
    }
}

/// Input row `iy`, columns `xs ..`, of the concatenated `parts` into `dst`
/// (whole pixels of `cin` values); zero pixels outside the map.
fn pack_row(s: &ConvShape, parts: &[Part<'_, i8>], iy: isize, xs: isize, dst: &mut [i8]) {
    if iy < 0 || iy as usize >= s.h {
        dst.fill(0);
        return;
    }
    for (b, d) in dst.chunks_exact_mut(s.cin).enumerate() {
        let ix = xs + b as isize;
        if ix < 0 || ix as usize >= s.w {
            d.fill(0);
            continue;
        }
        let pix = iy as usize * s.w + ix as usize;
        let mut off = 0;
        for p in parts {
            let src = &p.data[pix * p.c..(pix + 1) * p.c];
            copy_short(&mut d[off..off + p.c], src);
            off += p.c;
        }
    }
}

/// Copies a few values word by word (no call to `memcpy`, whose set-up costs
/// more than a pixel's handful of channels on Cortex-M).
#[inline(always)]
fn copy_short(dst: &mut [i8], src: &[i8]) {
    let mut d = dst.chunks_exact_mut(4);
    let mut v = src.chunks_exact(4);
    for (a, b) in (&mut d).zip(&mut v) {
        a.copy_from_slice(&[b[0], b[1], b[2], b[3]]);
    }
    for (a, b) in d.into_remainder().iter_mut().zip(v.remainder()) {
        *a = *b;
    }
}
