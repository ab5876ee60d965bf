//! The shape of one convolution ([`ConvShape`]) and its input parts
//! ([`Part`]): sizes, argument checks, the scalar kernels' loop over a
//! receptive field, the gather of one into a column, and the lengths derived
//! from a shape that the kernels share.

use crate::error::{check_len, Error};

/// One input part: a `h x w x c` HWC map (the spatial size is the convolution's).
#[derive(Clone, Copy)]
pub struct Part<'a, T> {
    /// The map.
    pub data: &'a [T],
    /// Its channels.
    pub c: usize,
}

/// Geometry of one convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvShape {
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Input channels (sum over the parts).
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel height.
    pub kh: usize,
    /// Kernel width.
    pub kw: usize,
    /// Stride (both axes).
    pub stride: usize,
}

impl ConvShape {
    /// Output height.
    pub const fn out_h(&self) -> usize {
        (self.h + 2 * (self.kh / 2) - self.kh) / self.stride + 1
    }

    /// Output width.
    pub const fn out_w(&self) -> usize {
        (self.w + 2 * (self.kw / 2) - self.kw) / self.stride + 1
    }

    /// Weight elements, `cout * kh * kw * cin`.
    pub const fn weight_len(&self) -> usize {
        self.cout * self.kh * self.kw * self.cin
    }

    /// Length of one output channel's weight row (and of the gathered column),
    /// `kh * kw * cin`.
    pub const fn row_len(&self) -> usize {
        self.kh * self.kw * self.cin
    }

    pub(crate) fn check<T>(
        &self,
        parts: &[Part<'_, T>],
        weights: usize,
        out_len: usize,
    ) -> Result<(), Error> {
        if self.h == 0 || self.w == 0 || self.cin == 0 || self.cout == 0 {
            return Err(Error::BadDimensions {
                what: "convolution with a zero dimension",
            });
        }
        if self.kh == 0 || self.kw == 0 || self.kh.is_multiple_of(2) || self.kw.is_multiple_of(2) {
            return Err(Error::BadDimensions {
                what: "convolution kernels must have odd sizes",
            });
        }
        if self.stride == 0 {
            return Err(Error::BadDimensions {
                what: "convolution stride must be positive",
            });
        }
        if self.h + 2 * (self.kh / 2) < self.kh || self.w + 2 * (self.kw / 2) < self.kw {
            return Err(Error::BadDimensions {
                what: "convolution input smaller than its kernel",
            });
        }
        let mut c = 0;
        for p in parts {
            check_len("conv input part", p.data, self.h * self.w * p.c)?;
            c += p.c;
        }
        if c != self.cin || parts.is_empty() {
            return Err(Error::BadDimensions {
                what: "convolution input parts do not add up to its input channels",
            });
        }
        if weights != self.weight_len() {
            return Err(Error::BufferSize {
                buffer: "conv weights",
                expected: self.weight_len(),
                got: weights,
            });
        }
        if out_len != self.out_h() * self.out_w() * self.cout {
            return Err(Error::BufferSize {
                buffer: "conv output",
                expected: self.out_h() * self.out_w() * self.cout,
                got: out_len,
            });
        }
        Ok(())
    }

    /// The scalar kernels' loop: calls `f(x, wi)` for every input value `x` of
    /// output pixel `(oy, ox)` inside the input (zero padding contributes
    /// nothing), in OHWI order, with `wi` the index of its weight for channel `co`.
    #[inline(always)]
    pub(crate) fn each_input<T: Copy>(
        &self,
        parts: &[Part<'_, T>],
        oy: usize,
        ox: usize,
        co: usize,
        mut f: impl FnMut(T, usize),
    ) {
        let (ph, pw) = (self.kh / 2, self.kw / 2);
        for ky in 0..self.kh {
            let iy = (oy * self.stride + ky) as isize - ph as isize;
            if iy < 0 || iy as usize >= self.h {
                continue;
            }
            for kx in 0..self.kw {
                let ix = (ox * self.stride + kx) as isize - pw as isize;
                if ix < 0 || ix as usize >= self.w {
                    continue;
                }
                let pix = iy as usize * self.w + ix as usize;
                let mut wi = ((co * self.kh + ky) * self.kw + kx) * self.cin;
                for p in parts {
                    for &x in &p.data[pix * p.c..(pix + 1) * p.c] {
                        f(x, wi);
                        wi += 1;
                    }
                }
            }
        }
    }

    /// Gathers the receptive field of output pixel `(oy, ox)` into `col`
    /// (`row_len` values, OHWI order without the O), zeros outside the input;
    /// `copy(dst, src)` converts one contiguous run of input values (equal lengths).
    #[inline]
    pub(crate) fn gather<T: Copy, U: Copy>(
        &self,
        parts: &[Part<'_, T>],
        oy: usize,
        ox: usize,
        col: &mut [U],
        zero: U,
        copy: impl Fn(&mut [U], &[T]),
    ) {
        let (ph, pw) = (self.kh / 2, self.kw / 2);
        let x0 = (ox * self.stride) as isize - pw as isize;
        // Valid kernel columns: input x = x0 + kx in [0, w).
        let kx0 = (-x0).max(0) as usize;
        let kx1 = ((self.w as isize - x0).max(0) as usize).min(self.kw);
        let y0 = (oy * self.stride) as isize - ph as isize;
        let inside = kx0 == 0 && kx1 == self.kw && y0 >= 0 && y0 as usize + self.kh <= self.h;
        if let ([p], true) = (parts, inside) {
            // An interior pixel of a one-part input (most of them): kernel row `ky`
            // is the run of `kw * cin` values at input row `y0 + ky`, column `x0`;
            // no per-row bounds, fills or offsets to work out.
            let (run, stride) = (self.kw * self.cin, self.w * self.cin);
            let src = (y0 as usize * self.w + x0 as usize) * self.cin;
            for (ky, row) in col[..self.kh * run].chunks_exact_mut(run).enumerate() {
                let at = src + ky * stride;
                copy(row, &p.data[at..at + run]);
            }
            return;
        }
        for ky in 0..self.kh {
            let iy = (oy * self.stride + ky) as isize - ph as isize;
            let row = &mut col[ky * self.kw * self.cin..(ky + 1) * self.kw * self.cin];
            if iy < 0 || iy as usize >= self.h || kx0 >= kx1 {
                row.fill(zero);
                continue;
            }
            // (Not a call to `fill` for the interior pixels, where both are empty.)
            if kx0 > 0 {
                row[..kx0 * self.cin].fill(zero);
            }
            if kx1 < self.kw {
                row[kx1 * self.cin..].fill(zero);
            }
            let pix0 = iy as usize * self.w + (x0 + kx0 as isize) as usize;
            if let [p] = parts {
                // One part: the valid columns are contiguous in the input row.
                copy(
                    &mut row[kx0 * p.c..kx1 * p.c],
                    &p.data[pix0 * p.c..(pix0 + kx1 - kx0) * p.c],
                );
                continue;
            }
            for kx in kx0..kx1 {
                let pix = pix0 + kx - kx0;
                let dst = &mut row[kx * self.cin..(kx + 1) * self.cin];
                let mut off = 0;
                for p in parts {
                    copy(
                        &mut dst[off..off + p.c],
                        &p.data[pix * p.c..(pix + 1) * p.c],
                    );
                    off += p.c;
                }
            }
        }
    }
}

/// `n` rounded up to a multiple of 16 (the padded column length).
pub const fn padded(n: usize) -> usize {
    n.div_ceil(16) * 16
}

/// int16 values of `cout` weight rows of `rl` values widened, each zero-padded to
/// a multiple of 8 ([`conv_q8_wide_len`](super::conv_q8_wide_len)).
pub(crate) const fn wide_rows_len(rl: usize, cout: usize) -> usize {
    rl.next_multiple_of(8) * cout
}
