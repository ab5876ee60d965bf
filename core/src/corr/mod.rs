//! All-pairs correlation: the pyramid and the radius-3 lookup.
//!
//! # Definitions (docs/architecture.md, "Conventions")
//! - Feature maps are `h x w x d`, **HWC** (channels innermost), row-major pixels,
//!   f32. The reference and the source map have the same size.
//! - Level 0: `C(p, q) = <E(p), E_k(q)> / sqrt(d)` for every reference pixel `p` and
//!   source pixel `q`. Level `l` is level `l - 1` average-pooled 2x2, stride 2,
//!   floor, over the **source** dimensions only: `h_l = h >> l`, `w_l = w >> l`.
//! - Storage ([`CorrPyramid`]): one row per reference pixel `p` (row-major), and in
//!   each row the four levels one after another, each row-major in `(y, x)` of the
//!   source: `index = p * row_len + level_offset(l) + y * w_l + x`. Elements are
//!   f32, f16 or int8 ([`CorrElem`]); int8 has one scale per level
//!   (`value = q * scale_l`).
//! - Lookup ([`lookup_fused`]): for reference pixel `p` matched (or reprojected) to
//!   level-0 source position `c`, level `l` is sampled on the square 7x7 grid
//!   `c_l + (dx, dy)`, `dx, dy in -3..=3`, where `c_l` is `c` moved to level `l`
//!   by the pyramid's [`LevelRule`] (by default the project's one scaling rule,
//!   [`crate::geometry::scale_coord`] with `s = 2^l`; spec `small` uses RAFT's)
//!   and the offsets are not scaled. Samples are bilinear; positions
//!   outside the source map read 0. Channel order: level-major, then `dx` major,
//!   `dy` minor (RAFT's order): `channel = 49 * l + 7 * (dx + 3) + (dy + 3)`.
//!
//! The centre at level `l` uses `(c + 0.5) / 2^l - 0.5`, the rule every other stage
//! uses; the design's wording "centre scaled by 1/2^l" is read that way because the
//! 2x2 floor pooling puts level-`l` pixel `j` at level-0 position
//! `2^l j + (2^l - 1) / 2`. RAFT's plain `c / 2^l` would sample a quarter to
//! nearly half a pixel away from that centre at levels 1-3.

mod build;
mod lookup;
mod lookup_i8;

pub use build::{build_q8_scratch_len, build_scratch_len, Scales};
pub use lookup::{
    fuse, lookup_fused, lookup_pixel, lookup_pixel_with, sample_patch, sample_scalar, sample_simd,
    Fusion, Probe, Sampler, ViewLookup,
};
pub use lookup_i8::{accumulate_patch, accumulate_scalar, weights_q14, LookupRescale};

use crate::arena::{bytes_for, Arena, Element};
use crate::error::{check_len, Error};
use crate::spec::LevelRule;
use half::f16;

/// Pyramid levels.
pub const LEVELS: usize = 4;
/// Lookup radius.
pub const RADIUS: usize = 3;
/// Side of the lookup window, `2r + 1`.
pub const WINDOW: usize = 2 * RADIUS + 1;
/// Samples per level, `(2r + 1)^2`.
pub const WINDOW_LEN: usize = WINDOW * WINDOW;
/// Lookup values per pixel and view: `LEVELS * WINDOW_LEN = 196`.
pub const CHANNELS: usize = LEVELS * WINDOW_LEN;

/// Values [`lookup_fused`] writes for `shape`: `pixels * CHANNELS` f32.
pub const fn lookup_len(shape: Shape) -> usize {
    shape.pixels() * CHANNELS
}

/// Arena bytes of the whole correlation stage for `views` source views with
/// `elem_size`-byte storage (4 = f32, 2 = f16, 1 = int8): the pyramids, the build
/// scratch for `rows_per_block` rows, each view's lookup coordinates (`2 * pixels`
/// f32) and front flags (`pixels` u8), and the fused lookup output.
pub const fn stage_bytes(
    shape: Shape,
    views: usize,
    rows_per_block: usize,
    elem_size: usize,
) -> usize {
    let n = shape.pixels();
    views * bytes_for(n * shape.row_len(), elem_size)
        + bytes_for(build_scratch_len(shape, rows_per_block), 4)
        + views * (bytes_for(2 * n, 4) + bytes_for(n, 1))
        + bytes_for(lookup_len(shape), 4)
}

/// Size of the reference/source feature maps a pyramid is built from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shape {
    /// Feature-map height (1/8 of the image height in the network).
    pub h: usize,
    /// Feature-map width.
    pub w: usize,
    /// Feature channels `D`.
    pub d: usize,
}

impl Shape {
    /// Pixels of one feature map, `h * w`.
    pub const fn pixels(&self) -> usize {
        self.h * self.w
    }
    /// Height of level `l`: `h >> l`.
    pub const fn level_h(&self, l: usize) -> usize {
        if l >= LEVELS {
            0
        } else {
            self.h >> l
        }
    }
    /// Width of level `l`: `w >> l`.
    pub const fn level_w(&self, l: usize) -> usize {
        if l >= LEVELS {
            0
        } else {
            self.w >> l
        }
    }
    /// Offset of level `l` inside a row.
    pub const fn level_offset(&self, l: usize) -> usize {
        let mut off = 0;
        let mut j = 0;
        while j < l {
            off += self.level_h(j) * self.level_w(j);
            j += 1;
        }
        off
    }
    /// Elements per reference pixel (all levels).
    pub const fn row_len(&self) -> usize {
        self.level_offset(LEVELS)
    }

    /// Checks that no dimension is zero and that the sizes of this module's buffers
    /// fit the target's `usize`: the f32 pyramid storage of four views (the largest
    /// buffer a caller plans) must stay below `usize::MAX / 2` bytes, so no `const fn`
    /// size of a validated shape overflows (on 32-bit targets that limits the
    /// feature map to about 100x100 pixels).
    pub fn validate(&self) -> Result<(), Error> {
        if self.h == 0 || self.w == 0 || self.d == 0 {
            return Err(Error::BadDimensions {
                what: "feature map has a zero dimension",
            });
        }
        let big = Error::BadDimensions {
            what: "feature map too large for this target's address space",
        };
        let (h, w, d) = (self.h as u64, self.w as u64, self.d as u64);
        let px = h.checked_mul(w).ok_or(big)?;
        // row_len <= 4/3 px: 4 views x 4 bytes x px x row_len <= 22 px^2 bytes.
        let storage = px
            .checked_mul(px)
            .and_then(|v| v.checked_mul(22))
            .ok_or(big)?;
        let feats = px
            .checked_mul(d)
            .and_then(|v| v.checked_mul(64))
            .ok_or(big)?;
        let limit = (usize::MAX / 2) as u64;
        if storage > limit || feats > limit {
            return Err(big);
        }
        Ok(())
    }
}

/// A storage element of the pyramid.
pub trait CorrElem: Element {
    /// True for the quantized type (int8), whose scales matter.
    const QUANTIZED: bool;
    /// The smallest f32 magnitude this type cannot store finitely (f16: 65520,
    /// which rounds to infinity; f32: infinity; int8 saturates, so infinity), and
    /// the error when a correlation reaches it ([`CorrPyramid::build`]).
    const OVERFLOW: (f32, &'static str) = (
        f32::INFINITY,
        "correlation overflows f32 (features too large)",
    );
    /// Converts an f32 correlation, given `inv_scale = 1 / scale_l`.
    fn quantize(v: f32, inv_scale: f32) -> Self;
    /// Converts back: `value = q * scale` for int8, exact widening for floats.
    fn dequantize(self, scale: f32) -> f32;
    /// Stores a row segment (the same as [`CorrElem::quantize`] element-wise).
    fn store(src: &[f32], dst: &mut [Self], inv_scale: f32) {
        for (d, s) in dst.iter_mut().zip(src) {
            *d = Self::quantize(*s, inv_scale);
        }
    }
    /// Loads a row segment (the same as [`CorrElem::dequantize`] element-wise).
    fn load(src: &[Self], dst: &mut [f32], scale: f32) {
        for (d, s) in dst.iter_mut().zip(src) {
            *d = s.dequantize(scale);
        }
    }
}

impl CorrElem for f32 {
    const QUANTIZED: bool = false;
    #[inline]
    fn quantize(v: f32, _: f32) -> f32 {
        v
    }
    #[inline]
    fn dequantize(self, _: f32) -> f32 {
        self
    }
    fn store(src: &[f32], dst: &mut [f32], _: f32) {
        let n = dst.len().min(src.len());
        dst[..n].copy_from_slice(&src[..n]);
    }
    fn load(src: &[f32], dst: &mut [f32], _: f32) {
        let n = dst.len().min(src.len());
        dst[..n].copy_from_slice(&src[..n]);
    }
}

/// IEEE half, round to nearest even (`half`; F16C/FP16 instructions when the
/// target has them, bit-identical software otherwise).
impl CorrElem for f16 {
    const QUANTIZED: bool = false;
    const OVERFLOW: (f32, &'static str) = (
        65520.0,
        "correlation exceeds the f16 range (|c| >= 65520 rounds to infinity; features too large)",
    );
    #[inline]
    fn quantize(v: f32, _: f32) -> f16 {
        f16::from_f32(v)
    }
    #[inline]
    fn dequantize(self, _: f32) -> f32 {
        self.to_f32()
    }
    fn store(src: &[f32], dst: &mut [f16], _: f32) {
        use half::slice::HalfFloatSliceExt;
        let n = dst.len().min(src.len());
        dst[..n].convert_from_f32_slice(&src[..n]);
    }
    fn load(src: &[f16], dst: &mut [f32], _: f32) {
        use half::slice::HalfFloatSliceExt;
        let n = dst.len().min(src.len());
        src[..n].convert_to_f32_slice(&mut dst[..n]);
    }
}

/// Symmetric int8: `q = round(clamp(v * inv_scale, -127, 127))`, rounding half
/// away from zero; `value = q * scale`. -128 is never produced. (Clamping first
/// and rounding second gives the same result as the other order, and keeps the
/// integer conversion in range; a NaN maps to 0.)
impl CorrElem for i8 {
    const QUANTIZED: bool = true;
    #[inline]
    fn quantize(v: f32, inv_scale: f32) -> i8 {
        crate::nn::quant::quantize_i8(v, inv_scale)
    }
    #[inline]
    fn dequantize(self, scale: f32) -> f32 {
        self as f32 * scale
    }
    /// Eight lanes at a time with `wide`, the same operations as
    /// [`CorrElem::quantize`] (bit-identical; tested). On 32-bit Arm, which has no
    /// f32 vectors for `wide` to use, value by value.
    fn store(src: &[f32], dst: &mut [i8], inv_scale: f32) {
        #[cfg(target_arch = "arm")]
        for (d, s) in dst.iter_mut().zip(src) {
            *d = Self::quantize(*s, inv_scale);
        }
        #[cfg(not(target_arch = "arm"))]
        store_i8_lanes(src, dst, inv_scale)
    }
}

/// [`CorrElem::store`] for int8 in `wide::f32x8` lanes.
#[cfg(not(target_arch = "arm"))]
fn store_i8_lanes(src: &[f32], dst: &mut [i8], inv_scale: f32) {
    use wide::f32x8;
    let n = dst.len().min(src.len());
    let (sc, st) = src[..n].as_chunks::<8>();
    let (dc, dt) = dst[..n].as_chunks_mut::<8>();
    let inv = f32x8::splat(inv_scale);
    let one = f32x8::splat(1.0);
    for (s8, d8) in sc.iter().zip(dc.iter_mut()) {
        let t = f32x8::new(*s8) * inv;
        let not_nan = t.simd_eq(t);
        let c = (t & not_nan)
            .max(f32x8::splat(-127.0))
            .min(f32x8::splat(127.0));
        let q = f32x8::from_i32x8(c.fast_trunc_int());
        let f = c - q;
        let r = q + (f.simd_ge(f32x8::splat(0.5)) & one) - (f.simd_le(f32x8::splat(-0.5)) & one);
        let r = r.to_array();
        for (d, v) in d8.iter_mut().zip(r) {
            *d = v as i8;
        }
    }
    for (d, s) in dt.iter_mut().zip(st) {
        *d = <i8 as CorrElem>::quantize(*s, inv_scale);
    }
}

/// The correlation pyramid of one reference/source pair, over caller-owned storage.
pub struct CorrPyramid<'a, T: CorrElem> {
    shape: Shape,
    data: &'a mut [T],
    scales: [f32; LEVELS],
    rule: LevelRule,
}

impl<'a, T: CorrElem> CorrPyramid<'a, T> {
    /// Elements of storage a pyramid of `shape` needs: `pixels * row_len`.
    pub const fn storage_len(shape: Shape) -> usize {
        shape.pixels() * shape.row_len()
    }

    /// Arena bytes for the storage ([`crate::arena::bytes_for`]).
    pub const fn storage_bytes(shape: Shape) -> usize {
        bytes_for(Self::storage_len(shape), core::mem::size_of::<T>())
    }

    /// Wraps caller storage of exactly [`Self::storage_len`] elements. The contents
    /// are meaningless until [`CorrPyramid::build`].
    pub fn new(shape: Shape, data: &'a mut [T]) -> Result<Self, Error> {
        shape.validate()?;
        check_len("pyramid storage", data, Self::storage_len(shape))?;
        Ok(CorrPyramid {
            shape,
            data,
            scales: [1.0; LEVELS],
            rule: LevelRule::PixelCentre,
        })
    }

    /// Wraps storage that already holds a built pyramid with the given per-level
    /// scales (e.g. one built earlier, or computed elsewhere bit-identically).
    pub fn from_parts(
        shape: Shape,
        data: &'a mut [T],
        scales: [f32; LEVELS],
    ) -> Result<Self, Error> {
        if scales.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(Error::BadParameter {
                what: "pyramid scales must be finite and > 0",
            });
        }
        let mut p = Self::new(shape, data)?;
        // Float storage has no scales: they stay 1.
        if T::QUANTIZED {
            p.scales = scales;
        }
        Ok(p)
    }

    /// Takes the storage from an arena.
    pub fn alloc(arena: &mut Arena<'a>, shape: Shape) -> Result<Self, Error> {
        shape.validate()?;
        let data = arena.alloc::<T>("pyramid storage", Self::storage_len(shape))?;
        Self::new(shape, data)
    }

    /// The same pyramid addressed by `rule` (default [`LevelRule::PixelCentre`];
    /// a spec's rule is [`crate::spec::Spec::level_rule`]).
    pub fn with_rule(mut self, rule: LevelRule) -> Self {
        self.rule = rule;
        self
    }

    /// How lookups move a level-0 position to each level.
    pub fn rule(&self) -> LevelRule {
        self.rule
    }

    /// The level-`l` coordinate of level-0 coordinate `c`, by the pyramid's rule.
    #[inline]
    pub fn level_centre(&self, c: f32, l: usize) -> f32 {
        self.rule.scale(c, (1u32 << l) as f32)
    }

    /// The feature-map shape.
    pub fn shape(&self) -> Shape {
        self.shape
    }

    /// Per-level scales (`value = q * scale`; all 1 for float storage).
    pub fn scales(&self) -> [f32; LEVELS] {
        self.scales
    }

    /// The raw storage (layout in the module docs).
    pub fn data(&self) -> &[T] {
        self.data
    }

    /// Stored value at reference pixel `p`, level `l`, source position `(x, y)`,
    /// dequantized; 0 outside the level (or for `p`/`l` out of range).
    #[inline]
    pub fn value(&self, p: usize, l: usize, x: isize, y: isize) -> f32 {
        let s = &self.shape;
        if l >= LEVELS || p >= s.pixels() {
            return 0.0;
        }
        let (hl, wl) = (s.level_h(l) as isize, s.level_w(l) as isize);
        if x < 0 || y < 0 || x >= wl || y >= hl {
            return 0.0;
        }
        let i = p * s.row_len() + s.level_offset(l) + (y * wl + x) as usize;
        self.data[i].dequantize(self.scales[l])
    }

    /// One level of reference pixel `p` (row-major `h_l x w_l`; empty for `p` or
    /// `l` out of range).
    pub(crate) fn level(&self, p: usize, l: usize) -> &[T] {
        let s = &self.shape;
        let start = p * s.row_len() + s.level_offset(l);
        self.data
            .get(start..start + s.level_h(l) * s.level_w(l))
            .unwrap_or(&[])
    }
}
