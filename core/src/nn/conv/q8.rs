//! The q8 convolution (int8 x int8 -> int32, exact): the driver, the output
//! stores ([`QOut`]) and the scalar reference. The SIMD dot products are the
//! instruction set's module (`x86`, `aarch64` or `cortex_m`); integer sums are exact,
//! so every kernel gives the scalar reference's bits.

#[cfg(target_arch = "aarch64")]
use super::aarch64::dot_block_i8;
use super::band::{Band, TILE};
#[cfg(target_arch = "arm")]
use super::cortex_m::{dot_block_i8, dot_block_wide, gather_block, gather_slot, Field, WideRows};
#[cfg(not(any(target_arch = "arm", target_arch = "aarch64")))]
use super::x86::dot_block_i8;
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
use super::x86::{dot_block_u8, non_negative, U8_CHUNK};
use super::{conv_q8_band_len, conv_q8_scratch_len, padded, ConvShape, Part, Q8_PIXELS};
use crate::error::{check_len, Error};
use crate::kernel::{DotProduct, Kernel};
use crate::nn::quant::{HighWord, Requant};

/// What a q8 convolution writes.
pub enum QOut<'a> {
    /// int8 activations, requantized per output channel; ReLU clamps at 0.
    I8 {
        /// `oh * ow * cout`.
        out: &'a mut [i8],
        /// Apply ReLU.
        relu: bool,
    },
    /// int16 (GRU pre-activations, Q3.12), requantized per output channel.
    I16 {
        /// `oh * ow * cout`.
        out: &'a mut [i16],
    },
    /// Dequantized f32 (`acc * scale[co]`), for the heads whose outputs are
    /// coordinates or log-depth; added to `out` when `add`.
    F32 {
        /// `oh * ow * cout`.
        out: &'a mut [f32],
        /// Per output channel.
        scale: &'a [f32],
        /// Accumulate instead of store.
        add: bool,
    },
}

impl QOut<'_> {
    fn len(&self) -> usize {
        match self {
            QOut::I8 { out, .. } => out.len(),
            QOut::I16 { out } => out.len(),
            QOut::F32 { out, .. } => out.len(),
        }
    }

    /// Stores a block of sums: `sums[px][j]` (plus `bias[co + j]`) goes to
    /// `base + px * stride + j`, for `j < nb`. The variant is matched once per
    /// block, not per value.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn store_block(
        &mut self,
        base: usize,
        stride: usize,
        co: usize,
        sums: &[[i32; 4]],
        nb: usize,
        bias: &[i32],
        rq: &[Requant],
    ) {
        let (Some(b), nb) = (bias.get(co..co + nb), nb.min(4)) else {
            return;
        };
        let rq = rq.get(co..co + nb).unwrap_or(&[]);
        match self {
            QOut::I8 { out, relu } => {
                let lo = if *relu { 0 } else { -127 };
                if let Some(block) = HighBlock::new(b, rq) {
                    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
                    if let ([s0, s1], Some(o)) = (sums, out.get_mut(base..base + stride + 4)) {
                        let [p0, p1] = block.i8_pair([*s0, *s1], lo);
                        o[..4].copy_from_slice(&p0);
                        o[stride..stride + 4].copy_from_slice(&p1);
                        return;
                    }
                    // One loop per saturation range, with constant bounds (`USAT`
                    // for ReLU on Arm).
                    for (px, row) in sums.iter().enumerate() {
                        if let Some(o) = out.get_mut(base + px * stride..base + px * stride + 4) {
                            match relu {
                                true => block.store_i8(row, o, 0),
                                false => block.store_i8(row, o, -127),
                            }
                        }
                    }
                    return;
                }
                for (px, row) in sums.iter().enumerate() {
                    let o = &mut out[base + px * stride..base + px * stride + nb];
                    for (((d, &a), &bb), r) in o.iter_mut().zip(row).zip(b).zip(rq) {
                        *d = r.to_i8(a.wrapping_add(bb), lo);
                    }
                }
            }
            QOut::I16 { out } => {
                if let Some(block) = HighBlock::new(b, rq) {
                    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
                    if let ([s0, s1], Some(o)) = (sums, out.get_mut(base..base + stride + 4)) {
                        let [p0, p1] = block.i16_pair([*s0, *s1]);
                        o[..4].copy_from_slice(&p0);
                        o[stride..stride + 4].copy_from_slice(&p1);
                        return;
                    }
                    for (px, row) in sums.iter().enumerate() {
                        if let Some(o) = out.get_mut(base + px * stride..base + px * stride + 4) {
                            block.store_i16(row, o);
                        }
                    }
                    return;
                }
                for (px, row) in sums.iter().enumerate() {
                    let o = &mut out[base + px * stride..base + px * stride + nb];
                    for (((d, &a), &bb), r) in o.iter_mut().zip(row).zip(b).zip(rq) {
                        *d = r.to_i16(a.wrapping_add(bb));
                    }
                }
            }
            QOut::F32 { out, scale, add } => {
                let sc = &scale[co..co + nb];
                for (px, row) in sums.iter().enumerate() {
                    let o = &mut out[base + px * stride..base + px * stride + nb];
                    for (((d, &a), &bb), &k) in o.iter_mut().zip(row).zip(b).zip(sc) {
                        let v = a.wrapping_add(bb) as f32 * k;
                        *d = if *add { *d + v } else { v };
                    }
                }
            }
        }
    }

    /// Stores output value `i` (channel `co`) from its sum `acc`.
    #[inline(always)]
    pub(super) fn store(&mut self, i: usize, co: usize, acc: i32, rq: &[Requant]) {
        match self {
            QOut::I8 { out, relu } => out[i] = rq[co].to_i8(acc, if *relu { 0 } else { -127 }),
            QOut::I16 { out } => out[i] = rq[co].to_i16(acc),
            QOut::F32 { out, scale, add } => {
                let v = acc as f32 * scale[co];
                if *add {
                    out[i] += v;
                } else {
                    out[i] = v;
                }
            }
        }
    }
}

/// q8 convolution: `acc = bias[co] + sum w * x` (int32, exact), then stored by
/// `out` with `requant[co]` ([`QOut`]). `requant` may be empty for [`QOut::F32`].
///
/// `scratch` (at least [`conv_q8_scratch_len`] int16, plus
/// [`conv_q8_band_len`] for an input of several parts)
/// holds the gathered columns and the row band of the SIMD kernel. On 32-bit Arm,
/// [`conv_q8_wide_len`](super::conv_q8_wide_len) more int16 after those let the
/// kernel widen the weights once instead of once per block of pixels (the same
/// sums, fewer instructions); with less, it widens them as it loads them.
#[allow(clippy::too_many_arguments)]
pub fn conv_q8(
    kernel: Kernel,
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    weights: &[i8],
    bias: &[i32],
    requant: &[Requant],
    mut out: QOut<'_>,
    scratch: &mut [i16],
) -> Result<(), Error> {
    s.check(parts, weights.len(), out.len())?;
    check_len("conv bias", bias, s.cout)?;
    match &out {
        QOut::F32 { scale, .. } => check_len("conv output scales", scale, s.cout)?,
        _ => {
            check_len("conv requant", requant, s.cout)?;
            if requant.iter().any(|r| !r.is_valid()) {
                return Err(Error::BadParameter {
                    what: "requantization multiplier or shift out of range",
                });
            }
        }
    }
    let (oh, ow) = (s.out_h(), s.out_w());
    // How the x86-64 channel-lane kernel would run it, if it takes it (decided once).
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    let lanes = super::lanes::route(s, parts, requant, &out, scratch.len());
    match kernel {
        Kernel::Scalar => {
            for oy in 0..oh {
                for ox in 0..ow {
                    for co in 0..s.cout {
                        let mut acc = bias[co];
                        s.each_input(parts, oy, ox, co, |x, wi| {
                            acc = acc.wrapping_add(x as i32 * weights[wi] as i32);
                        });
                        out.store((oy * ow + ox) * s.cout + co, co, acc, requant);
                    }
                }
            }
        }
        #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
        Kernel::Simd | Kernel::SimdDot(_) if lanes.is_some() => {
            if let Some(route) = lanes {
                let (w, b) = (weights, bias);
                super::lanes::conv_q8_lanes(route, s, parts, w, b, requant, &mut out, scratch)?
            }
        }
        Kernel::Simd | Kernel::SimdDot(_) if super::direct::applies(s, parts) => {
            super::direct::conv_q8_direct(s, &parts[0], weights, bias, requant, &mut out, scratch)
        }
        Kernel::Simd | Kernel::SimdDot(_) => {
            let dot = kernel.dot_product();
            conv_q8_simd(s, parts, weights, bias, requant, &mut out, scratch, dot)?
        }
    }
    Ok(())
}

/// The SIMD driver of [`conv_q8`] (arguments checked there): blocks of
/// [`Q8_PIXELS`] pixels by four output channels. An input of several parts with
/// a row band (`band`: stride 1, few channels) goes through it tile by tile, so
/// that every gather reads one part.
///
/// Never inlined into [`conv_q8`]: as a function of its own the block loops
/// compile tighter on Cortex-M4 (measured: 634.8 M instructions per tiny q8
/// inference against 639.3 M inlined, since the third [`Kernel`] changed
/// `conv_q8`'s inlining).
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn conv_q8_simd(
    s: &ConvShape,
    parts: &[Part<'_, i8>],
    weights: &[i8],
    bias: &[i32],
    requant: &[Requant],
    out: &mut QOut<'_>,
    scratch: &mut [i16],
    dot: Option<DotProduct>,
) -> Result<(), Error> {
    #[cfg(target_arch = "arm")]
    let _ = dot;
    let banded = parts.len() > 1 && conv_q8_band_len(s) > 0;
    let need = conv_q8_scratch_len(s) + if banded { conv_q8_band_len(s) } else { 0 };
    if scratch.len() < need {
        return Err(Error::BufferSize {
            buffer: "conv scratch",
            expected: need,
            got: scratch.len(),
        });
    }
    #[cfg(target_arch = "arm")]
    if !(scratch.as_ptr() as usize).is_multiple_of(4) {
        return Err(Error::BadParameter {
            what: "q8 convolution scratch not 4-byte aligned (the Arm kernel loads words)",
        });
    }
    let (oh, ow) = (s.out_h(), s.out_w());
    let rp = padded(s.row_len());
    let (cols, rest) = scratch.split_at_mut(Q8_PIXELS * rp);
    cols.fill(0);
    // The band (if any), then what is left: on Arm, room for the widened weights.
    let band_len = if banded { conv_q8_band_len(s) } else { 0 };
    let (band, _spare) = rest.split_at_mut(band_len.next_multiple_of(2).min(rest.len()));
    let mut blocks = Blocks {
        s,
        weights,
        bias,
        requant,
        out,
        cols,
        rp,
        #[cfg(not(target_arch = "arm"))]
        dot,
        #[cfg(target_arch = "arm")]
        wide: WideRows::new(weights, (s.row_len(), s.cout), oh * ow, _spare),
        #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
        unsigned: parts.iter().all(|p| non_negative(p.data)),
    };
    match Band::new(s, as_i8(band)).filter(|_| banded) {
        Some(mut band) => {
            let mut x0 = 0;
            while x0 < ow {
                let x1 = (x0 + TILE).min(ow);
                band.start_tile(x0);
                for oy in 0..oh {
                    band.pack(s, parts, oy);
                    let (row, bx) = band.pixel(x0);
                    blocks.row(&band.shape, &[band.part()], (row, bx), oy, x0, x1);
                }
                x0 = x1;
            }
        }
        None => {
            for oy in 0..oh {
                blocks.row(s, parts, (oy, 0), oy, 0, ow);
            }
        }
    }
    Ok(())
}

/// One q8 SIMD convolution's fixed arguments and column scratch.
struct Blocks<'a, 'o> {
    s: &'a ConvShape,
    weights: &'a [i8],
    bias: &'a [i32],
    requant: &'a [Requant],
    out: &'a mut QOut<'o>,
    cols: &'a mut [i16],
    rp: usize,
    /// Dot products on the CPU's int8 dot-product instruction (aarch64 `SDOT`).
    #[cfg(not(target_arch = "arm"))]
    dot: Option<DotProduct>,
    /// The weights widened once, when the scratch has room (32-bit Arm).
    #[cfg(target_arch = "arm")]
    wide: Option<WideRows<'a>>,
    /// Every input value is `>= 0` (after a ReLU): the columns are gathered as
    /// int8 and dotted by the unsigned-by-signed multiply ([`dot_block_u8`],
    /// x86-64 AVX2), each zero padded to a multiple of [`U8_CHUNK`] bytes.
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    unsigned: bool,
}

impl Blocks<'_, '_> {
    /// The sums of output channels `co .. co + nb` for the `np` pixels whose
    /// columns are gathered: against the weights widened once where there was
    /// room for them (32-bit Arm), else widened as they are loaded.
    #[inline(always)]
    fn dot<const U: bool>(
        &self,
        (co, nb): (usize, usize),
        np: usize,
        sums: &mut [[i32; 4]; Q8_PIXELS],
    ) {
        #[cfg(target_arch = "arm")]
        if let Some(wide) = &self.wide {
            return dot_block_wide(self.cols, wide, (co, nb), sums);
        }
        let rl = self.s.row_len();
        #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
        if U {
            let rp = rl.next_multiple_of(U8_CHUNK);
            return dot_block_u8(
                bytes(self.cols),
                (rp, np),
                self.weights,
                (co * rl, rl, nb),
                sums,
            );
        }
        dot_block_i8(
            self.cols,
            (self.rp, np),
            self.weights,
            (co * rl, rl, nb),
            sums,
            #[cfg(not(target_arch = "arm"))]
            self.dot,
        );
    }

    /// Gathers the column of `shape`'s output pixel `at` into slot `j`: widened
    /// to int16, or as int8 for the unsigned block (x86-64, aarch64).
    #[cfg(not(target_arch = "arm"))]
    #[inline(always)]
    fn gather<const U: bool>(
        &mut self,
        shape: &ConvShape,
        inputs: &[Part<'_, i8>],
        at: (usize, usize),
        j: usize,
    ) {
        let rl = self.s.row_len();
        #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
        if U {
            let rp = rl.next_multiple_of(U8_CHUNK);
            let c = &mut as_i8(self.cols)[j * rp..j * rp + rl];
            return shape.gather(inputs, at.0, at.1, c, 0i8, super::copy_i8);
        }
        let c = &mut self.cols[j * self.rp..j * self.rp + rl];
        shape.gather(inputs, at.0, at.1, c, 0i16, super::widen_i8);
    }

    /// Output pixels `(oy, x0 .. x1)`, gathered from `inputs` of `shape` (the
    /// convolution's, or the band's) at its output pixel `at` for `(oy, x0)` and
    /// the next columns for the next pixels.
    #[inline(always)]
    fn row(
        &mut self,
        shape: &ConvShape,
        inputs: &[Part<'_, i8>],
        at: (usize, usize),
        oy: usize,
        x0: usize,
        x1: usize,
    ) {
        #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
        if self.unsigned {
            return self.row_of::<true>(shape, inputs, at, oy, x0, x1);
        }
        self.row_of::<false>(shape, inputs, at, oy, x0, x1)
    }

    /// [`Blocks::row`] with the column form a constant: `U` for the unsigned int8
    /// columns ([`Blocks::unsigned`], x86-64 AVX2), else int16. Each form's
    /// loops compile on their own, without a test of the form per pixel and per
    /// block (about 2 % of a tiny q8 inference on x86-64; Arm has one form).
    #[inline(always)]
    fn row_of<const U: bool>(
        &mut self,
        shape: &ConvShape,
        inputs: &[Part<'_, i8>],
        at: (usize, usize),
        oy: usize,
        x0: usize,
        x1: usize,
    ) {
        let s = self.s;
        // One block of sums for the whole row (not zeroed for every block).
        let mut sums = [[0i32; 4]; Q8_PIXELS];
        #[cfg(target_arch = "arm")]
        let mut field = Field::new();
        let mut ox = x0;
        while ox < x1 {
            let np = (x1 - ox).min(Q8_PIXELS);
            let gx = at.1 + ox - x0;
            // All four pixels at once where the shape allows (32-bit Arm).
            #[cfg(target_arch = "arm")]
            let whole = np == Q8_PIXELS && gather_block(shape, inputs, (at.0, gx), self.cols);
            #[cfg(not(target_arch = "arm"))]
            let whole = false;
            for j in (0..np).filter(|_| !whole) {
                #[cfg(not(target_arch = "arm"))]
                self.gather::<U>(shape, inputs, (at.0, gx + j), j);
                // Interleaved slots (see `gather_slot`); when `np < 4` the
                // unused slots keep stale values whose sums are not stored.
                #[cfg(target_arch = "arm")]
                gather_slot(shape, inputs, (at.0, gx + j), j, self.cols, &mut field);
            }
            let mut co = 0;
            while co < s.cout {
                let nb = (s.cout - co).min(4);
                self.dot::<U>((co, nb), np, &mut sums);
                let base = (oy * s.out_w() + ox) * s.cout + co;
                let sums = &sums[..np];
                self.out
                    .store_block(base, s.cout, co, sums, nb, self.bias, self.requant);
                co += nb;
            }
            ox += np;
        }
    }
}

/// Eight int32 sums plus their biases, rescaled in the lanes of one AVX2 register
/// ([`HighWord::apply`]: `vpmuldq` on the even and the odd lanes for the high
/// words, `vpsravd` for the per-lane shifts) and saturated to `[lo, hi]`: the
/// scalar form's integers, lane by lane. `terms` are the lanes' biases,
/// multipliers, roundings and shifts. Shared by the four-channel block's stores
/// (two pixels' four channels) and the channel-lane kernel (eight channels).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
pub(super) fn rescale_lanes(
    sums: core::arch::x86_64::__m256i,
    terms: [&[i32; 8]; 4],
    (lo, hi): (i32, i32),
) -> core::arch::x86_64::__m256i {
    use core::arch::x86_64::*;
    let [bias, m, round, shift] = terms;
    // SAFETY: AVX2 is enabled for this build (the cfg above); the unaligned
    // loads read eight i32 from eight-element arrays.
    unsafe {
        let ld = |v: &[i32; 8]| _mm256_loadu_si256(v.as_ptr().cast());
        let x = _mm256_add_epi32(sums, ld(bias));
        let m = ld(m);
        let even = _mm256_mul_epi32(x, m);
        let odd = _mm256_mul_epi32(_mm256_srli_epi64(x, 32), _mm256_srli_epi64(m, 32));
        // High words: the even lanes' moved down, the odd lanes' in place.
        let h = _mm256_blend_epi32(_mm256_srli_epi64(even, 32), odd, 0b1010_1010);
        let y = _mm256_srav_epi32(_mm256_add_epi32(h, ld(round)), ld(shift));
        _mm256_min_epi32(
            _mm256_max_epi32(y, _mm256_set1_epi32(lo)),
            _mm256_set1_epi32(hi),
        )
    }
}

/// The int16 scratch read as int8 values (twice as many).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
pub(super) fn bytes(v: &[i16]) -> &[i8] {
    // SAFETY: as for `as_i8`, with a shared borrow.
    unsafe { core::slice::from_raw_parts(v.as_ptr().cast::<i8>(), 2 * v.len()) }
}

/// The int16 scratch as int8 values (twice as many).
pub(super) fn as_i8(v: &mut [i16]) -> &mut [i8] {
    // SAFETY: i8 has no alignment requirement, `2 len` i8 cover exactly the same
    // bytes, any bits are valid for both, and the borrow is exclusive.
    unsafe { core::slice::from_raw_parts_mut(v.as_mut_ptr().cast::<i8>(), 2 * v.len()) }
}

/// Exact int8 dot products of the `np <= Q8_PIXELS` consecutive rows
/// `a[p0 .. p0 + np]` (`d` values each, row-major) with every row of `b`: calls
/// `f(i, q, sum_c a[p0 + i][c] * b[q][c])` for `i < np` and every row `q` of `b`.
///
/// This is the q8 convolution's SIMD block kernel on a 1x1 convolution whose input
/// pixels are the rows of `a` and whose output channels' weights are the rows of
/// `b` (the q8 correlation's level 0): on Cortex-M4/M7 four rows' interleaved
/// columns feed eight `SMLAD` per word of `b`. `cols` needs
/// `Q8_PIXELS * padded(d)` values, 4-byte aligned on 32-bit Arm; without
/// them, or with `np` out of range or lengths not whole rows, nothing is called.
/// `dot`: the dot products on aarch64's `SDOT` ([`crate::Kernel::SimdDot`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn dot_rows_i8(
    a: &[i8],
    p0: usize,
    np: usize,
    b: &[i8],
    d: usize,
    cols: &mut [i16],
    dot: Option<DotProduct>,
    mut f: impl FnMut(usize, usize, i32),
) {
    #[cfg(target_arch = "arm")]
    let _ = dot;
    let rp = padded(d);
    let whole = d > 0 && a.len().is_multiple_of(d) && b.len().is_multiple_of(d);
    if !whole || np == 0 || np > Q8_PIXELS || p0 + np > a.len() / d || cols.len() < Q8_PIXELS * rp {
        return;
    }
    #[cfg(target_arch = "arm")]
    if !(cols.as_ptr() as usize).is_multiple_of(4) {
        return;
    }
    let s = ConvShape {
        h: 1,
        w: a.len() / d,
        cin: d,
        cout: b.len() / d,
        kh: 1,
        kw: 1,
        stride: 1,
    };
    let parts = [Part { data: a, c: d }];
    let cols = &mut cols[..Q8_PIXELS * rp];
    // The gather writes every slot's `d` values; only a padding past them (`d`
    // not a multiple of 16) must be zero.
    if rp != d {
        cols.fill(0);
    }
    #[cfg(target_arch = "arm")]
    let mut field = Field::new();
    for j in 0..np {
        #[cfg(not(target_arch = "arm"))]
        s.gather(
            &parts,
            0,
            p0 + j,
            &mut cols[j * rp..j * rp + d],
            0i16,
            super::widen_i8,
        );
        #[cfg(target_arch = "arm")]
        gather_slot(&s, &parts, (0, p0 + j), j, cols, &mut field);
    }
    let mut q = 0;
    let mut sums = [[0i32; 4]; Q8_PIXELS];
    while q < s.cout {
        let nb = (s.cout - q).min(4);
        dot_block_i8(
            cols,
            (rp, np),
            b,
            (q * d, d, nb),
            &mut sums,
            #[cfg(not(target_arch = "arm"))]
            dot,
        );
        for (i, row) in sums.iter().enumerate().take(np) {
            for (k, v) in row.iter().enumerate().take(nb) {
                f(i, q + k, *v);
            }
        }
        q += nb;
    }
}

/// Portable scalar dot, the tail of every fast version.
#[inline(always)]
pub(crate) fn dot_i8_scalar(a: &[i8], b: &[i8]) -> i32 {
    let mut acc = 0i32;
    for (x, y) in a.iter().zip(b) {
        acc = acc.wrapping_add(*x as i32 * *y as i32);
    }
    acc
}

/// Four output channels' biases and rescales in the 32-bit form
/// ([`HighWord`]), read once per block of pixels.
struct HighBlock {
    bias: [i32; 4],
    rescale: [HighWord; 4],
}

impl HighBlock {
    /// `None` unless there are four channels and each rescale has the 32-bit form.
    #[inline(always)]
    fn new(bias: &[i32], rq: &[Requant]) -> Option<HighBlock> {
        let (bias, rq): (&[i32; 4], &[Requant; 4]) = (bias.try_into().ok()?, rq.try_into().ok()?);
        Some(HighBlock {
            bias: *bias,
            rescale: [
                rq[0].high_word()?,
                rq[1].high_word()?,
                rq[2].high_word()?,
                rq[3].high_word()?,
            ],
        })
    }

    /// One pixel's four int8 outputs from its sums (as [`Requant::to_i8`]).
    #[inline(always)]
    fn store_i8(&self, sums: &[i32; 4], out: &mut [i8], lo: i8) {
        for ((d, &a), (&b, r)) in out
            .iter_mut()
            .zip(sums)
            .zip(self.bias.iter().zip(&self.rescale))
        {
            *d = r.to_i8(a.wrapping_add(b), lo);
        }
    }

    /// Two pixels' sums rescaled at once in the eight lanes of an AVX2 register
    /// (bias added, [`HighWord::apply`]: `vpmuldq` on the even and the odd
    /// lanes for the high words, `vpsravd` for the per-channel shifts) and
    /// saturated to `[lo, hi]`: the same integers as the scalar form, lane by lane.
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    #[inline(always)]
    fn rescale_pair(&self, sums: [[i32; 4]; 2], lo: i32, hi: i32) -> core::arch::x86_64::__m256i {
        use core::arch::x86_64::*;
        let t = self.rescale.map(|r| r.terms());
        let [s0, s1] = sums;
        let sums = [s0[0], s0[1], s0[2], s0[3], s1[0], s1[1], s1[2], s1[3]];
        let b = self.bias;
        let b = [b[0], b[1], b[2], b[3], b[0], b[1], b[2], b[3]];
        let m = [
            t[0].0, t[1].0, t[2].0, t[3].0, t[0].0, t[1].0, t[2].0, t[3].0,
        ];
        let round = [
            t[0].1, t[1].1, t[2].1, t[3].1, t[0].1, t[1].1, t[2].1, t[3].1,
        ];
        let shift = t.map(|v| v.2 as i32);
        let shift = [
            shift[0], shift[1], shift[2], shift[3], shift[0], shift[1], shift[2], shift[3],
        ];
        // SAFETY: AVX2 is enabled for this build (the cfg above); the unaligned
        // load reads eight i32 from an eight-element array.
        let sums = unsafe { _mm256_loadu_si256(sums.as_ptr().cast()) };
        rescale_lanes(sums, [&b, &m, &round, &shift], (lo, hi))
    }

    /// Two pixels' four int8 outputs (as [`HighBlock::store_i8`]).
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    #[inline(always)]
    fn i8_pair(&self, sums: [[i32; 4]; 2], lo: i8) -> [[i8; 4]; 2] {
        use core::arch::x86_64::*;
        let y = self.rescale_pair(sums, lo as i32, 127);
        // SAFETY: AVX2 (above). The values are in [-127, 127]: the saturating
        // packs keep them; each 128-bit lane's first four bytes are its pixel's.
        unsafe {
            let p = _mm256_packs_epi16(_mm256_packs_epi32(y, y), _mm256_setzero_si256());
            let (a, b) = (_mm256_extract_epi32(p, 0), _mm256_extract_epi32(p, 4));
            [
                a.to_le_bytes().map(|v| v as i8),
                b.to_le_bytes().map(|v| v as i8),
            ]
        }
    }

    /// Two pixels' four int16 outputs (as [`HighBlock::store_i16`]).
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    #[inline(always)]
    fn i16_pair(&self, sums: [[i32; 4]; 2]) -> [[i16; 4]; 2] {
        use core::arch::x86_64::*;
        let y = self.rescale_pair(sums, -32767, 32767);
        // SAFETY: AVX2 (above); the values fit i16, so the saturating pack keeps them.
        unsafe {
            let p = _mm256_packs_epi32(y, y);
            let (a, b) = (_mm256_extract_epi64(p, 0), _mm256_extract_epi64(p, 2));
            let q = |v: i64| {
                let u = v as u64;
                [0, 1, 2, 3].map(|k| (u >> (16 * k)) as u16 as i16)
            };
            [q(a), q(b)]
        }
    }

    /// One pixel's four int16 outputs from its sums (as [`Requant::to_i16`]).
    #[inline(always)]
    fn store_i16(&self, sums: &[i32; 4], out: &mut [i16]) {
        for ((d, &a), (&b, r)) in out
            .iter_mut()
            .zip(sums)
            .zip(self.bias.iter().zip(&self.rescale))
        {
            *d = r.to_i16(a.wrapping_add(b));
        }
    }
}
