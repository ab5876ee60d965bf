//! Integer arithmetic of the `q8` path: requantization, the int16 sigmoid/tanh
//! tables and the fixed-point formats of the GRU.
//!
//! # The one rounding rule
//! Every integer rescale in the core is [`Requant::apply`]:
//! `y = (x * m + 2^(sh - 1)) >> sh` computed in i64 with an arithmetic shift, i.e.
//! `x * m / 2^sh` rounded to nearest with ties toward +infinity, then saturated to
//! the destination type. `m` is a positive i32 multiplier and `1 <= sh <= 62`; the
//! exporter chooses them from a real scale with [`Requant::from_scale`]
//! (`m` in `[2^30, 2^31)` unless the scale is tiny). Integer results are therefore
//! the same on every target.
//!
//! # Fixed-point formats
//! - Activations: int8, symmetric, one scale per tensor (`value = q * scale`),
//!   saturated to `[-127, 127]` (ReLU outputs to `[0, 127]`).
//! - GRU gate pre-activations: int16 **Q3.12** (`value = q / 4096`, range `[-8, 8)`).
//! - Gates and hidden state: int16 **Q0.15** (`value = q / 32768`).
//! - The hidden state enters convolutions as int8 with scale `1/128`
//!   ([`q15_to_i8`]).

/// An integer rescale `x -> round(x * m / 2^sh)` (ties toward +infinity).
/// Stored in weights files as an int32 pair `(m, sh)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[repr(C)]
pub struct Requant {
    /// Multiplier, > 0.
    pub m: i32,
    /// Right shift, `1..=62`.
    pub sh: i32,
}

/// A [`Requant`] with `33 <= sh <= 62`, computed from the high word of the
/// product alone (one `SMULL`, an add and a shift on 32-bit cores): with
/// `x m = H 2^32 + L`, `0 <= L < 2^32`,
/// `floor((x m + 2^(sh-1)) / 2^sh) = floor((H + 2^(sh-33)) / 2^(sh-32))`, since
/// adding `L / 2^32 < 1` to an integer numerator cannot change the floor of its
/// quotient by an integer. `|H| <= 2^30` and `2^(sh-33) <= 2^29`, so the add cannot
/// overflow. The same result as [`Requant::apply`], bit for bit.
#[derive(Clone, Copy, Debug)]
pub struct HighWord {
    m: i32,
    round: i32,
    shift: u32,
}

impl HighWord {
    /// `round(x * m / 2^sh)`, ties toward +infinity (fits i32).
    #[inline(always)]
    pub fn apply(&self, x: i32) -> i32 {
        let h = (((x as i64) * (self.m as i64)) >> 32) as i32;
        h.wrapping_add(self.round) >> self.shift
    }

    /// `(m, round, shift)`: `apply(x) = (((x m) >> 32) + round) >> shift` (for
    /// kernels that apply several rescales at once in SIMD lanes).
    #[inline(always)]
    pub fn terms(&self) -> (i32, i32, u32) {
        (self.m, self.round, self.shift)
    }

    /// [`HighWord::apply`] saturated to int8 `[lo, 127]`.
    #[inline(always)]
    pub fn to_i8(&self, x: i32, lo: i8) -> i8 {
        // max then min, not `clamp`: `lo` is not a constant, and `clamp` would
        // check `lo <= 127` on every value.
        self.apply(x).max(lo as i32).min(127) as i8
    }

    /// [`HighWord::apply`] saturated to int16 `[-32767, 32767]`.
    #[inline(always)]
    pub fn to_i16(&self, x: i32) -> i16 {
        self.apply(x).clamp(-32767, 32767) as i16
    }
}

impl Requant {
    /// Views int32 pairs `(m, sh)` as rescales (an odd trailing value is ignored).
    pub fn slice(v: &[i32]) -> &[Requant] {
        let n = v.len() / 2;
        // SAFETY: Requant is repr(C) of two i32 (size 8, align 4, no padding, every
        // bit pattern valid); `v` holds at least 2n i32 at i32 alignment.
        unsafe { core::slice::from_raw_parts(v.as_ptr().cast::<Requant>(), n) }
    }

    /// The rescale closest to the real factor `scale` (> 0, finite): `m` is
    /// normalised into `[2^30, 2^31)` and `sh` clamped into `1..=62` (factors below
    /// `2^-31` lose precision, above `2^30` saturate). Returns `None` for a factor
    /// that is not finite and positive.
    pub fn from_scale(scale: f64) -> Option<Requant> {
        if !(scale.is_finite() && scale > 0.0) {
            return None;
        }
        // scale = f * 2^e with f in [0.5, 1): m = f * 2^31, sh = 31 - e.
        let mut e = 0i32;
        let mut f = scale;
        while f >= 1.0 {
            f *= 0.5;
            e += 1;
        }
        while f < 0.5 {
            f *= 2.0;
            e -= 1;
        }
        let mut m = libm::round(f * 2147483648.0) as i64;
        let mut sh = 31 - e;
        if m == 1 << 31 {
            m >>= 1;
            sh -= 1;
        }
        while sh > 62 {
            m = (m + 1) >> 1;
            sh -= 1;
        }
        if sh < 1 {
            // A factor >= 2^30: saturates anyway.
            return Some(Requant { m: i32::MAX, sh: 1 });
        }
        Some(Requant {
            m: m.max(1) as i32,
            sh,
        })
    }

    /// The real factor this rescale applies.
    pub fn factor(&self) -> f64 {
        self.m as f64 / libm::pow(2.0, self.sh as f64)
    }

    /// True when `m > 0` and `1 <= sh <= 62` (what a weights file must hold).
    pub fn is_valid(&self) -> bool {
        self.m > 0 && (1..=62).contains(&self.sh)
    }

    /// `round(x * m / 2^sh)`, ties toward +infinity, unsaturated (i64).
    #[inline(always)]
    pub fn apply(&self, x: i32) -> i64 {
        if let Some(high) = self.high_word() {
            return high.apply(x) as i64;
        }
        let sh = (self.sh as u32).clamp(1, 62);
        let p = (x as i64) * (self.m as i64);
        (p + (1i64 << (sh - 1))) >> sh
    }

    /// This rescale in the 32-bit form of [`HighWord`], when `33 <= sh <= 62`
    /// (every rescale [`Requant::from_scale`] makes for a factor below `2^-2`).
    #[inline(always)]
    pub fn high_word(&self) -> Option<HighWord> {
        (33..=62).contains(&self.sh).then(|| HighWord {
            m: self.m,
            round: 1 << (self.sh - 33),
            shift: (self.sh - 32) as u32,
        })
    }

    /// [`Requant::apply`] saturated to int8 `[lo, 127]` (`lo` = -127, or 0 for ReLU).
    #[inline(always)]
    pub fn to_i8(&self, x: i32, lo: i8) -> i8 {
        if let Some(high) = self.high_word() {
            // The fast branch of `apply` fits i32: saturate in 32 bits.
            high.to_i8(x, lo)
        } else {
            self.apply(x).max(lo as i64).min(127) as i8
        }
    }

    /// [`Requant::apply`] saturated to int16 `[-32767, 32767]`.
    #[inline(always)]
    pub fn to_i16(&self, x: i32) -> i16 {
        if let Some(high) = self.high_word() {
            high.to_i16(x)
        } else {
            self.apply(x).clamp(-32767, 32767) as i16
        }
    }
}

/// Quantizes a real value to int8 with `inv_scale = 1 / scale`: round half away
/// from zero, saturate to `[-127, 127]`, NaN to 0. The one int8 rounding rule:
/// activations, and the int8 correlation pyramid (`CorrElem` for `i8`).
#[inline]
pub fn quantize_i8(v: f32, inv_scale: f32) -> i8 {
    // A NaN stays NaN through the clamp, truncates to 0, and fails both
    // comparisons: 0, with no branch of its own.
    let c = (v * inv_scale).clamp(-127.0, 127.0);
    let q = c as i32;
    // Exact: |c| <= 127, so c and its integer part share an exponent range.
    let f = c - q as f32;
    (q + (f >= 0.5) as i32 - (f <= -0.5) as i32) as i8
}

/// Q0.15 hidden state to the int8 convolution input (scale 1/128):
/// `(h + 128) >> 8`, saturated to `[-127, 127]`.
#[inline]
pub fn q15_to_i8(h: i16) -> i8 {
    ((h as i32 + 128) >> 8).clamp(-127, 127) as i8
}

/// `(a * b + 2^14) >> 15` for two Q0.15 values (product in Q0.15).
#[inline]
pub fn mul_q15(a: i32, b: i32) -> i32 {
    (a * b + (1 << 14)) >> 15
}

/// Table entries: 256 segments over the Q3.12 range `[-8, 8)`, plus the end point.
pub const TABLE_LEN: usize = 257;

/// `exp(x)` in f64 for `|x| <= 20`, by range reduction and a Taylor series: a
/// `const fn`, so the tables below are computed by the compiler, identically for
/// every target.
const fn exp_const(x: f64) -> f64 {
    // exp(x) = exp(x / 2^k)^(2^k) with |x / 2^k| < 2^-4.
    let mut k = 0;
    let mut r = x;
    while r > 0.0625 || r < -0.0625 {
        r *= 0.5;
        k += 1;
    }
    let mut term = 1.0;
    let mut sum = 1.0;
    let mut i = 1;
    while i < 20 {
        term = term * r / i as f64;
        sum += term;
        i += 1;
    }
    while k > 0 {
        sum *= sum;
        k -= 1;
    }
    sum
}

/// Round half away from zero, in const context.
const fn round_const(x: f64) -> i64 {
    if x >= 0.0 {
        (x + 0.5) as i64
    } else {
        -((-x + 0.5) as i64)
    }
}

const fn make_table(tanh: bool) -> [i16; TABLE_LEN] {
    let mut t = [0i16; TABLE_LEN];
    let mut i = 0;
    while i < TABLE_LEN {
        // Segment i starts at Q3.12 value -32768 + 256 i, i.e. x = -8 + i / 16.
        let x = -8.0 + i as f64 / 16.0;
        let y = if tanh {
            let e = exp_const(2.0 * x);
            (e - 1.0) / (e + 1.0)
        } else {
            1.0 / (1.0 + exp_const(-x))
        };
        let q = round_const(y * 32768.0);
        t[i] = if q > 32767 {
            32767
        } else if q < -32767 {
            -32767
        } else {
            q as i16
        };
        i += 1;
    }
    t
}

/// `sigmoid` at `x = -8 + i / 16`, Q0.15.
pub static SIGMOID_TABLE: [i16; TABLE_LEN] = make_table(false);
/// `tanh` at `x = -8 + i / 16`, Q0.15.
pub static TANH_TABLE: [i16; TABLE_LEN] = make_table(true);

/// Table lookup with linear interpolation: Q3.12 in, Q0.15 out.
/// `u = x + 32768`, `i = u >> 8`, `f = u & 255`,
/// `y = t[i] + ((t[i + 1] - t[i]) * f + 128) >> 8`.
#[inline(always)]
fn interp(table: &[i16; TABLE_LEN], x: i16) -> i16 {
    let u = x as i32 + 32768;
    let i = (u >> 8) as usize & 255;
    let f = u & 255;
    let a = table[i] as i32;
    let b = table[i + 1] as i32;
    (a + (((b - a) * f + 128) >> 8)) as i16
}

/// `sigmoid` of a Q3.12 value, Q0.15 (`[0, 32767]`).
#[inline]
pub fn sigmoid_q(x: i16) -> i16 {
    interp(&SIGMOID_TABLE, x)
}

/// `tanh` of a Q3.12 value, Q0.15 (`[-32767, 32767]`).
#[inline]
pub fn tanh_q(x: i16) -> i16 {
    interp(&TANH_TABLE, x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_match_libm() {
        for i in 0..TABLE_LEN {
            let x = -8.0 + i as f64 / 16.0;
            let s = (1.0 / (1.0 + libm::exp(-x)) * 32768.0).round().min(32767.0);
            let t = (libm::tanh(x) * 32768.0).round().clamp(-32767.0, 32767.0);
            assert!((SIGMOID_TABLE[i] as f64 - s).abs() <= 1.0, "sigmoid {i}");
            assert!((TANH_TABLE[i] as f64 - t).abs() <= 1.0, "tanh {i}");
        }
    }

    #[test]
    fn interpolation_error_is_small() {
        let mut worst = (0.0f64, 0.0f64);
        for x in i16::MIN..=i16::MAX {
            let v = x as f64 / 4096.0;
            let es = (sigmoid_q(x) as f64 / 32768.0 - 1.0 / (1.0 + libm::exp(-v))).abs();
            let et = (tanh_q(x) as f64 / 32768.0 - libm::tanh(v)).abs();
            worst = (worst.0.max(es), worst.1.max(et));
        }
        // Linear interpolation over 1/16 segments: |f''| h^2 / 8 plus rounding.
        assert!(worst.0 < 1.5e-4, "sigmoid error {}", worst.0);
        assert!(worst.1 < 5e-4, "tanh error {}", worst.1);
    }

    /// Both branches of `apply` equal the defining formula, evaluated in i128.
    #[test]
    fn requant_matches_the_wide_formula() {
        let mut st = 0x1234_5678_9abc_def0u64;
        let mut next = || {
            st ^= st << 13;
            st ^= st >> 7;
            st ^= st << 17;
            st
        };
        for sh in 1..=62 {
            for k in 0..2000 {
                let x = match k {
                    0 => i32::MIN,
                    1 => i32::MAX,
                    2 => 0,
                    _ => next() as i32 >> (next() % 31),
                };
                let m = ((next() >> 33) as i32).max(1);
                let r = Requant { m, sh };
                let want = ((x as i128 * m as i128 + (1i128 << (sh - 1))) >> sh) as i64;
                assert_eq!(r.apply(x), want, "x {x} m {m} sh {sh}");
                assert_eq!(r.to_i8(x, -127), want.clamp(-127, 127) as i8);
                assert_eq!(r.to_i16(x), want.clamp(-32767, 32767) as i16);
            }
        }
    }

    #[test]
    fn requant_round_trip() {
        for &s in &[1e-9, 3.7e-5, 0.0123, 0.5, 0.999_999, 1.0, 7.25, 1e4] {
            let r = Requant::from_scale(s).unwrap();
            assert!(r.is_valid());
            assert!((r.factor() / s - 1.0).abs() < 1e-8, "{s}: {r:?}");
        }
        let r = Requant::from_scale(0.25).unwrap();
        assert_eq!(r.apply(6), 2); // 1.5 -> 2 (ties up)
        assert_eq!(r.apply(-6), -1); // -1.5 -> -1 (ties up)
        assert_eq!(r.to_i8(10_000, -127), 127);
        assert_eq!(r.to_i8(-10_000, 0), 0);
        assert!(Requant::from_scale(0.0).is_none());
        assert!(Requant::from_scale(f64::NAN).is_none());
    }

    #[test]
    fn q15_helpers() {
        assert_eq!(q15_to_i8(32767), 127);
        assert_eq!(q15_to_i8(-32767), -127);
        assert_eq!(q15_to_i8(128), 1);
        assert_eq!(mul_q15(16384, 16384), 8192);
    }
}
