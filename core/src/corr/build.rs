//! Building the pyramid: the level-0 all-pairs product and the 2x2 pooling.
//!
//! Level 0 is a matrix product `E (hw x d) * E_k^T (d x hw) / sqrt(d)`. It is
//! computed for a block of reference rows at a time into an f32 block buffer, the
//! pooled levels are computed from the exact f32 values of that block, and the
//! whole block is then converted once to the storage type. So every stored level
//! carries a single rounding (f16) or quantization (int8) step.
//!
//! Kernels:
//! - [`Kernel::Scalar`]: one dot product per `(p, q)`, accumulated in order over `c`.
//! - [`Kernel::Simd`]: the source features are first packed into panels of 16
//!   source pixels, channel-major (`panel[t][c][j] = E_k(16 t + j)[c]`, zero
//!   padded); a 4 x 16 register-blocked micro-kernel (`wide::f32x8`, fused
//!   multiply-add where the target has it) then runs over each panel for every
//!   4 reference rows of the block, so a panel (16 d floats) stays in L1.
//!
//! Scratch ([`build_scratch_len`]): the packed panels plus `rows` rows of
//! `row_len` f32 for the block; `rows` is whatever fits in the scratch given.
//!
//! Int8 scales ([`Scales`]): either fixed by the caller (calibrated at export) or
//! measured (`max |C_l| / 127` per level), which costs a second pass.
//!
//! Agreement of the kernels: the SIMD micro-kernel sums in another order and uses
//! fused multiply-adds where the target has them (x86-64-v3, aarch64), so its f32
//! values differ from the scalar kernel's by a few ulps of `sum |e_c f_c| / sqrt(d)`;
//! after f16 rounding or int8 quantization that can move a value by one step.
//!
//! A correlation that overflows f32 (features of magnitude ~1e19), or in an f16
//! pyramid reaches 65520 (which f16 rounds to infinity), is reported as
//! [`Error::BadParameter`], never stored ([`CorrElem::OVERFLOW`]).

use super::{CorrElem, CorrPyramid, Shape, LEVELS};
use crate::error::{check_len, Error};
use crate::kernel::Kernel;
use wide::f32x8;

/// Source pixels per packed panel (the micro-kernel's width).
const NR: usize = 16;
/// Reference rows per micro-kernel call.
const MR: usize = 4;

/// Scratch f32 elements [`CorrPyramid::build`] needs to process `rows_per_block`
/// reference pixels at a time (at least 1): `d * ceil(hw / 16) * 16` for the packed
/// source panels, `d * ceil(rows / 4) * 4` for the packed reference rows, and
/// `rows * row_len` for the block. Both kernels take the same plan.
pub const fn build_scratch_len(shape: Shape, rows_per_block: usize) -> usize {
    let rows = if rows_per_block == 0 {
        1
    } else {
        rows_per_block
    };
    panel_len(shape) + block_len(shape, rows)
}

/// Scratch after the panels for a block of `rows` rows.
const fn block_len(shape: Shape, rows: usize) -> usize {
    rows.div_ceil(MR) * MR * shape.d + rows * shape.row_len()
}

const fn panel_len(shape: Shape) -> usize {
    shape.d * shape.pixels().div_ceil(NR) * NR
}

/// How the int8 per-level scales are chosen (float storage ignores this).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scales {
    /// `scale_l = max |C_l| / 127`, measured over the whole level (two passes).
    Measure,
    /// Given per level (e.g. calibrated); values beyond `±127 scale_l` saturate.
    Fixed([f32; LEVELS]),
}

impl<'a, T: CorrElem> CorrPyramid<'a, T> {
    /// Builds the pyramid from reference features `ref_feat` and source features
    /// `src_feat` (both HWC, `h * w * d` f32 of this pyramid's shape).
    ///
    /// `scratch` needs at least [`build_scratch_len`]`(shape, 1)` elements; more
    /// rows per block make the SIMD kernel faster.
    pub fn build(
        &mut self,
        ref_feat: &[f32],
        src_feat: &[f32],
        scales: Scales,
        kernel: Kernel,
        scratch: &mut [f32],
    ) -> Result<(), Error> {
        let s = self.shape;
        let n = s.pixels() * s.d;
        check_len("ref_feat", ref_feat, n)?;
        check_len("src_feat", src_feat, n)?;
        if ref_feat.iter().chain(src_feat).any(|v| !v.is_finite()) {
            return Err(Error::BadParameter {
                what: "features contain a non-finite value",
            });
        }
        let need = build_scratch_len(s, 1);
        if scratch.len() < need {
            return Err(Error::BufferSize {
                buffer: "build scratch",
                expected: need,
                got: scratch.len(),
            });
        }
        let (panel, rest) = scratch.split_at_mut(panel_len(s));
        let mut rows = (rest.len() / (s.row_len() + s.d)).min(s.pixels()).max(1);
        while rows > 1 && block_len(s, rows) > rest.len() {
            rows -= 1;
        }
        let (apack, block) = rest.split_at_mut(rows.div_ceil(MR) * MR * s.d);
        let (apack, _) = apack.as_chunks_mut::<MR>();
        let block = &mut block[..rows * s.row_len()];
        if kernel != Kernel::Scalar {
            pack_panels(s, src_feat, panel);
        }
        let ctx = Ctx {
            s,
            ref_feat,
            src_feat,
            panel,
            kernel,
            inv_sqrt_d: 1.0 / libm::sqrtf(s.d as f32),
        };

        self.scales = if !T::QUANTIZED {
            [1.0; LEVELS]
        } else {
            match scales {
                Scales::Fixed(sc) => {
                    if sc.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                        return Err(Error::BadParameter {
                            what: "int8 pyramid scales must be finite and > 0",
                        });
                    }
                    sc
                }
                Scales::Measure => {
                    let mut maxabs = [0.0f32; LEVELS];
                    let mut p0 = 0;
                    while p0 < s.pixels() {
                        let nrows = rows.min(s.pixels() - p0);
                        ctx.block_checked(p0, nrows, apack, block, T::OVERFLOW)?;
                        for r in 0..nrows {
                            let row = &block[r * s.row_len()..(r + 1) * s.row_len()];
                            for (l, m) in maxabs.iter_mut().enumerate() {
                                let lv = &row[s.level_offset(l)..s.level_offset(l + 1)];
                                *m = lv.iter().fold(*m, |a, v| a.max(libm::fabsf(*v)));
                            }
                        }
                        p0 += nrows;
                    }
                    maxabs.map(|m| if m > 0.0 { m / 127.0 } else { 1.0 })
                }
            }
        };

        let inv = self.scales.map(|v| 1.0 / v);
        let mut p0 = 0;
        while p0 < s.pixels() {
            let nrows = rows.min(s.pixels() - p0);
            ctx.block_checked(p0, nrows, apack, block, T::OVERFLOW)?;
            for r in 0..nrows {
                let src = &block[r * s.row_len()..(r + 1) * s.row_len()];
                let dst = &mut self.data[(p0 + r) * s.row_len()..(p0 + r + 1) * s.row_len()];
                for (l, &inv_l) in inv.iter().enumerate() {
                    let seg = s.level_offset(l)..s.level_offset(l + 1);
                    T::store(&src[seg.clone()], &mut dst[seg], inv_l);
                }
            }
            p0 += nrows;
        }
        Ok(())
    }
}

struct Ctx<'s> {
    s: Shape,
    ref_feat: &'s [f32],
    src_feat: &'s [f32],
    panel: &'s [f32],
    kernel: Kernel,
    inv_sqrt_d: f32,
}

impl Ctx<'_> {
    /// All levels of reference rows `p0..p0 + nrows`, in f32, into `block`.
    fn block(&self, p0: usize, nrows: usize, apack: &mut [[f32; MR]], block: &mut [f32]) {
        let s = self.s;
        let rl = s.row_len();
        match self.kernel {
            Kernel::Scalar => level0_scalar(
                s,
                &self.ref_feat[p0 * s.d..],
                self.src_feat,
                nrows,
                rl,
                self.inv_sqrt_d,
                block,
            ),
            Kernel::Simd | Kernel::SimdDot(_) => level0_simd(
                s,
                &self.ref_feat[p0 * s.d..],
                self.panel,
                apack,
                nrows,
                rl,
                self.inv_sqrt_d,
                block,
            ),
        }
        for r in 0..nrows {
            pool_row(s, &mut block[r * rl..(r + 1) * rl]);
        }
    }

    /// [`Ctx::block`], then a check that every value is below `overflow.0` in
    /// magnitude (so finite after conversion to the storage type; NaN fails too),
    /// else the error `overflow.1` ([`CorrElem::OVERFLOW`]).
    fn block_checked(
        &self,
        p0: usize,
        nrows: usize,
        apack: &mut [[f32; MR]],
        block: &mut [f32],
        overflow: (f32, &'static str),
    ) -> Result<(), Error> {
        self.block(p0, nrows, apack, block);
        if block[..nrows * self.s.row_len()]
            .iter()
            .all(|v| libm::fabsf(*v) < overflow.0)
        {
            Ok(())
        } else {
            Err(Error::BadParameter { what: overflow.1 })
        }
    }
}

/// Scalar reference of level 0: `out[r][q] = (sum_c e_r[c] s_q[c]) * inv_sqrt_d`.
fn level0_scalar(
    s: Shape,
    refs: &[f32],
    src: &[f32],
    nrows: usize,
    rl: usize,
    inv_sqrt_d: f32,
    out: &mut [f32],
) {
    let d = s.d;
    for r in 0..nrows {
        let e = &refs[r * d..(r + 1) * d];
        let o = &mut out[r * rl..r * rl + s.pixels()];
        for (q, oq) in o.iter_mut().enumerate() {
            let f = &src[q * d..(q + 1) * d];
            let mut acc = 0.0f32;
            for c in 0..d {
                acc += e[c] * f[c];
            }
            *oq = acc * inv_sqrt_d;
        }
    }
}

/// Packs the source features into channel-major panels of [`NR`] pixels.
fn pack_panels(s: Shape, src: &[f32], panel: &mut [f32]) {
    let (d, hw) = (s.d, s.pixels());
    for (t, tile) in panel.chunks_exact_mut(d * NR).enumerate() {
        for c in 0..d {
            for j in 0..NR {
                let q = t * NR + j;
                tile[c * NR + j] = if q < hw { src[q * d + c] } else { 0.0 };
            }
        }
    }
}

/// Packs reference rows `0..nrows` into groups of [`MR`] rows, channel-major
/// (`apack[g][c][i] = E(p0 + MR g + i)[c]`, zero padded to whole groups).
fn pack_rows(d: usize, refs: &[f32], nrows: usize, apack: &mut [[f32; MR]]) {
    for (g, grp) in apack
        .chunks_exact_mut(d)
        .take(nrows.div_ceil(MR))
        .enumerate()
    {
        for (c, a) in grp.iter_mut().enumerate() {
            for (i, v) in a.iter_mut().enumerate() {
                let r = g * MR + i;
                *v = if r < nrows { refs[r * d + c] } else { 0.0 };
            }
        }
    }
}

/// SIMD level 0 over packed panels: every `MR`-row group against every panel.
#[allow(clippy::too_many_arguments)]
fn level0_simd(
    s: Shape,
    refs: &[f32],
    panel: &[f32],
    apack: &mut [[f32; MR]],
    nrows: usize,
    rl: usize,
    inv_sqrt_d: f32,
    out: &mut [f32],
) {
    let (d, hw) = (s.d, s.pixels());
    pack_rows(d, refs, nrows, apack);
    for (t, tile) in panel.chunks_exact(d * NR).enumerate() {
        let (tile, _) = tile.as_chunks::<{ 2 * 8 }>();
        let q0 = t * NR;
        let ncols = NR.min(hw - q0);
        for (g, grp) in apack.chunks_exact(d).take(nrows.div_ceil(MR)).enumerate() {
            let valid = MR.min(nrows - g * MR);
            micro(
                grp,
                tile,
                inv_sqrt_d,
                &mut out[g * MR * rl + q0..],
                rl,
                valid,
                ncols,
            );
        }
    }
}

/// `MR x 16` micro-kernel over packed operands: `a[c]` holds the group's `MR`
/// reference values of channel `c`, `b[c]` the panel's 16 source values. Writes the
/// first `ncols` columns of the first `nrows` rows to `out[i * rl..]`.
#[inline(always)]
fn micro(
    a: &[[f32; MR]],
    b: &[[f32; 16]],
    inv_sqrt_d: f32,
    out: &mut [f32],
    rl: usize,
    nrows: usize,
    ncols: usize,
) {
    let mut acc = [[f32x8::ZERO; 2]; MR];
    for (av, bv) in a.iter().zip(b) {
        let (b0, b1) = bv.split_at(8);
        let b0 = f32x8::new(b0.try_into().unwrap_or([0.0; 8]));
        let b1 = f32x8::new(b1.try_into().unwrap_or([0.0; 8]));
        for i in 0..MR {
            let x = f32x8::splat(av[i]);
            acc[i][0] = x.mul_add(b0, acc[i][0]);
            acc[i][1] = x.mul_add(b1, acc[i][1]);
        }
    }
    let k = f32x8::splat(inv_sqrt_d);
    for (i, a) in acc.iter().enumerate().take(nrows) {
        let lo = (a[0] * k).to_array();
        let hi = (a[1] * k).to_array();
        let o = &mut out[i * rl..];
        if ncols == NR {
            o[..8].copy_from_slice(&lo);
            o[8..NR].copy_from_slice(&hi);
        } else {
            for j in 0..ncols {
                o[j] = if j < 8 { lo[j] } else { hi[j - 8] };
            }
        }
    }
}

/// Pools levels 1..LEVELS of one row from its level 0, in place: each value of
/// level `l` is `pool(a0, a1, b0, b1)` of the 2x2 block below it in level `l - 1`
/// (`a` the upper row, `b` the lower; floor pooling: an odd last row or column is
/// dropped).
fn pool_levels<T: Copy>(s: Shape, row: &mut [T], pool: impl Fn(T, T, T, T) -> T) {
    for l in 1..LEVELS {
        let (hp, wp) = (s.level_h(l - 1), s.level_w(l - 1));
        let (hl, wl) = (s.level_h(l), s.level_w(l));
        let (prev, cur) = row[s.level_offset(l - 1)..s.level_offset(l + 1)].split_at_mut(hp * wp);
        for y in 0..hl {
            let a = &prev[2 * y * wp..(2 * y + 1) * wp];
            let b = &prev[(2 * y + 1) * wp..(2 * y + 2) * wp];
            for x in 0..wl {
                cur[y * wl + x] = pool(a[2 * x], a[2 * x + 1], b[2 * x], b[2 * x + 1]);
            }
        }
    }
}

/// Float pooling: the mean of the 2x2 block.
fn pool_row(s: Shape, row: &mut [f32]) {
    pool_levels(s, row, |a0, a1, b0, b1| ((a0 + a1) + (b0 + b1)) * 0.25);
}

/// Reference pixels per step of the integer build (four, the 32-bit Arm q8
/// convolution's pixel block, on every target so that the arena is the same).
const Q8_ROWS: usize = 4;

/// Scratch i32 elements [`CorrPyramid::build_q8`] needs: `Q8_ROWS` rows of the
/// volume, then (as int16 pairs) the convolution kernel's gathered columns.
pub const fn build_q8_scratch_len(shape: Shape) -> usize {
    Q8_ROWS * shape.row_len() + Q8_ROWS * shape.d.div_ceil(16) * 16 / 2
}

/// The int16 column scratch at the end of the integer build's i32 scratch.
fn as_i16(words: &mut [i32]) -> &mut [i16] {
    // SAFETY: i16 has no stricter alignment than i32, `2 len` i16 cover exactly
    // the same bytes, any bits are valid for both, and the borrow is exclusive.
    unsafe { core::slice::from_raw_parts_mut(words.as_mut_ptr().cast::<i16>(), 2 * words.len()) }
}

impl CorrPyramid<'_, i8> {
    /// Builds an int8 pyramid from int8 features, in integers only (bit-identical
    /// on every target and for both kernels).
    ///
    /// Level 0 holds the exact dot products `acc = sum_c e[c] f[c]` (int32); level
    /// `l` sums 2x2 blocks of level `l - 1` (so it holds sums of `4^l` level-0
    /// values, floor pooling as for float). Each level is stored as
    /// `requant[l].to_i8(acc_l)`: the exporter chooses `requant[l]` as the factor
    /// `s_ref s_src / (sqrt(D) 4^l scale_l)`, so the stored value times
    /// `scales[l]` is the correlation `C` of the module docs. `row` needs
    /// [`build_q8_scratch_len`] elements. Kernels: [`Kernel::Scalar`] one dot
    /// product at a time; [`Kernel::Simd`] the q8 convolution's block kernel
    /// (`crate::nn::conv::dot_rows_i8`): four reference pixels against four source
    /// pixels per step with `SMLAD` on Cortex-M4/M7, two against four with
    /// `pmaddwd` on x86-64 and NEON on aarch64.
    #[allow(clippy::too_many_arguments)]
    pub fn build_q8(
        &mut self,
        kernel: Kernel,
        ref_feat: &[i8],
        src_feat: &[i8],
        requant: &[crate::nn::Requant; LEVELS],
        scales: [f32; LEVELS],
        row: &mut [i32],
    ) -> Result<(), Error> {
        let s = self.shape;
        let (n, d) = (s.pixels(), s.d);
        check_len("ref_feat", ref_feat, n * d)?;
        check_len("src_feat", src_feat, n * d)?;
        if row.len() < build_q8_scratch_len(s) {
            return Err(Error::BufferSize {
                buffer: "q8 build scratch",
                expected: build_q8_scratch_len(s),
                got: row.len(),
            });
        }
        if scales.iter().any(|v| !(v.is_finite() && *v > 0.0))
            || requant.iter().any(|r| !r.is_valid())
        {
            return Err(Error::BadParameter {
                what: "int8 pyramid scales or requantization out of range",
            });
        }
        if d > 1 << 16 {
            return Err(Error::BadDimensions {
                what: "feature channels too many for int32 correlation sums",
            });
        }
        self.scales = scales;
        let rl = s.row_len();
        let (rows, cols) = row[..build_q8_scratch_len(s)].split_at_mut(Q8_ROWS * rl);
        let cols = as_i16(cols);
        for p0 in (0..n).step_by(Q8_ROWS) {
            let np = (n - p0).min(Q8_ROWS);
            match kernel {
                Kernel::Scalar => {
                    for i in 0..np {
                        let e = &ref_feat[(p0 + i) * d..(p0 + i + 1) * d];
                        for (q, o) in rows[i * rl..i * rl + n].iter_mut().enumerate() {
                            *o = crate::nn::conv::dot_i8_scalar(e, &src_feat[q * d..(q + 1) * d]);
                        }
                    }
                }
                Kernel::Simd | Kernel::SimdDot(_) => {
                    let mut at = p0;
                    while at < p0 + np {
                        let k = (p0 + np - at).min(crate::nn::conv::Q8_PIXELS);
                        let base = (at - p0) * rl;
                        crate::nn::conv::dot_rows_i8(
                            ref_feat,
                            at,
                            k,
                            src_feat,
                            d,
                            cols,
                            kernel.dot_product(),
                            |i, q, v| rows[base + i * rl + q] = v,
                        );
                        at += k;
                    }
                }
            }
            for (i, r) in rows.chunks_exact_mut(rl).enumerate().take(np) {
                pool_q8(s, r);
                let dst = &mut self.data[(p0 + i) * rl..(p0 + i + 1) * rl];
                for (l, rq) in requant.iter().enumerate() {
                    let seg = s.level_offset(l)..s.level_offset(l + 1);
                    for (o, v) in dst[seg.clone()].iter_mut().zip(&r[seg]) {
                        *o = rq.to_i8(*v, -127);
                    }
                }
            }
        }
        Ok(())
    }
}

/// Integer pooling: the sum of the 2x2 block (wrapping like the level-0 sums).
fn pool_q8(s: Shape, row: &mut [i32]) {
    pool_levels(s, row, |a0, a1, b0, b1| {
        a0.wrapping_add(a1).wrapping_add(b0).wrapping_add(b1)
    });
}
