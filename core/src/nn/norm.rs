//! Instance normalisation over HWC maps, in float and q8: per channel,
//! `y = (x - mean) / sqrt(var + eps)` over the map's pixels, with the biased
//! variance and no affine parameters (PyTorch's `InstanceNorm2d` default, as
//! RAFT-small's feature encoder uses it; [`EPS`]).
//!
//! This is the one normalisation the core runs at inference. Elsewhere the
//! project folds normalisation into the convolutions at export, which a fixed
//! affine map allows; instance statistics depend on the image, so `small`'s
//! encoder needs the op itself (a deliberate departure, for that arch only).
//!
//! # q8: integer statistics
//! The input is int8 with scale `s_in` (`x = s_in q`), the output int8 with scale
//! `s_out`. Per channel, over `n` pixels, the sums `S = sum q` and
//! `Q = sum q^2` are exact integers, and so is `V = n Q - S^2` (`n^2` times the
//! variance in `q` units). Writing `E = eps (n / s_in)^2` (a per-layer constant
//! the exporter rounds to an integer, [`eps_term`]), the normalised value is
//! exactly `y = (n q - S) / sqrt(V + E)`. The kernel takes `D = V + E`, scales it
//! by `4^f` into `[2^60, 2^62)`, and takes its integer square root
//! `r = floor(sqrt(D 4^f))` (relative error below `2^-30`); with the output
//! rescale `1 / s_out ~ m_o / 2^sh_o` it forms the channel's rescale
//! `m_c = floor(m_o 2^30 / r)`, `sh_c = 30 + sh_o - f` (relative error below
//! `2^-29`), and each output is `Requant { m_c, sh_c }` applied to
//! `t = n q - S` (an i32: `|t| <= 2^28` for `n <= 2^20`), saturated to
//! `[lo, 127]`. Integers only: the same bits on every target.
//!
//! **Bound.** Against the exact formula on the same int8 input, `v = y / s_out`:
//! `|out - clamp(v)| <= 1/2 + |v| (2^-29 + 2^-30 + 2^-31)`: the final
//! rounding, plus the three relative errors (`m_c`, `r`, and `m_o`), at most
//! `127 x 2^-28 < 5e-7` for unsaturated outputs. The tests hold the kernel to it
//! and, end to end, to the float op on unquantised input.

use super::conv::FloatElem;
use super::quant::Requant;
use crate::error::Error;

/// The normalisation epsilon (PyTorch's default).
pub const EPS: f32 = 1e-5;

/// The largest map [`instance_norm_q8`] takes: `2^20` pixels (a 2048x2048
/// input's 1/2 map), which keeps `n q - S` in i32 and `V` in u64.
pub const MAX_PIXELS: usize = 1 << 20;

fn check(n: usize, c: usize, len: usize) -> Result<(), Error> {
    if n == 0 || c == 0 {
        return Err(Error::BadDimensions {
            what: "instance normalisation of an empty map",
        });
    }
    if n > MAX_PIXELS {
        return Err(Error::BadDimensions {
            what: "instance normalisation of a map above 2^20 pixels",
        });
    }
    match n.checked_mul(c) {
        Some(total) if total == len => Ok(()),
        _ => Err(Error::BufferSize {
            buffer: "instance norm map",
            expected: n.saturating_mul(c),
            got: len,
        }),
    }
}

/// Instance normalisation in place of a float `n x c` map (HWC, `n` pixels):
/// per channel, mean and biased variance in f32 (two passes), then
/// `(x - mean) / sqrt(var + EPS)`, stored in the map's type.
pub fn instance_norm_float<T: FloatElem>(n: usize, c: usize, x: &mut [T]) -> Result<(), Error> {
    check(n, c, x.len())?;
    for ch in 0..c {
        let at = |p: usize| p * c + ch;
        let mut sum = 0.0f32;
        for p in 0..n {
            sum += x[at(p)].to_f32();
        }
        let mean = sum / n as f32;
        let mut squares = 0.0f32;
        for p in 0..n {
            let d = x[at(p)].to_f32() - mean;
            squares += d * d;
        }
        let inv = 1.0 / libm::sqrtf(squares / n as f32 + EPS);
        for p in 0..n {
            let v = (x[at(p)].to_f32() - mean) * inv;
            x[at(p)] = T::from_f32(v);
        }
    }
    Ok(())
}

/// The per-layer constant `E = eps (n / s_in)^2` of the q8 kernel (module
/// docs), rounded to an integer and saturated at `2^60`; `None` when `s_in` is
/// not finite and positive.
pub fn eps_term(n: usize, input_scale: f64) -> Option<u64> {
    if !(input_scale.is_finite() && input_scale > 0.0) {
        return None;
    }
    let e = EPS as f64 * (n as f64 / input_scale) * (n as f64 / input_scale);
    Some(libm::round(e.min((1u64 << 60) as f64)) as u64)
}

/// `floor(sqrt(v))`, exactly (bit by bit).
fn isqrt(v: u64) -> u64 {
    let mut rem = v;
    let mut root = 0u64;
    let mut bit = 1u64 << 62;
    while bit > rem {
        bit >>= 2;
    }
    while bit != 0 {
        if rem >= root + bit {
            rem -= root + bit;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
        bit >>= 2;
    }
    root
}

/// The rescale of one channel from `D = V + E` and the output rescale `out`
/// (module docs); `None` when it is not representable (a degenerate layer).
fn channel_rescale(d: u64, out: Requant) -> Option<Requant> {
    let d = d.max(1);
    // 4^f D in [2^60, 2^62): f = (61 - floor(log2 D)) / 2, rounded down.
    let bits = 63 - d.leading_zeros() as i32;
    let f = ((61 - bits).max(0)) / 2;
    let r = isqrt(d << (2 * f)).max(1);
    let mut m = ((out.m as u64) << 30) / r;
    let mut sh = 30 + out.sh - f;
    while m >= 1 << 31 {
        m >>= 1;
        sh -= 1;
    }
    while sh > 62 {
        m >>= 1;
        sh -= 1;
    }
    if sh < 1 || m == 0 {
        return None;
    }
    Some(Requant { m: m as i32, sh })
}

/// Instance normalisation in place of an int8 `n x c` map (HWC): `eps(ch)` is
/// [`eps_term`] of channel `ch`'s input scale (the scale may differ per
/// channel: the normalised value does not depend on it), `out` the rescale
/// `1 / s_out`, `lo` the saturation floor (-127, or 0 when relu follows).
/// Module docs: the arithmetic and its bound.
pub fn instance_norm_q8(
    n: usize,
    c: usize,
    x: &mut [i8],
    eps: impl Fn(usize) -> u64,
    out: Requant,
    lo: i8,
) -> Result<(), Error> {
    check(n, c, x.len())?;
    if !out.is_valid() {
        return Err(Error::BadParameter {
            what: "instance norm output rescale",
        });
    }
    for ch in 0..c {
        let at = |p: usize| p * c + ch;
        let (mut s, mut q) = (0i64, 0i64);
        for p in 0..n {
            let v = x[at(p)] as i64;
            s += v;
            q += v * v;
        }
        // n Q - S^2 >= 0 by Cauchy-Schwarz; both terms below 2^55.
        let v = (n as i64 * q - s * s) as u64;
        let d = v.saturating_add(eps(ch)).min(1 << 61);
        let rescale = channel_rescale(d, out).ok_or(Error::BadParameter {
            what: "instance norm scales out of range",
        })?;
        for p in 0..n {
            let t = n as i64 * x[at(p)] as i64 - s;
            x[at(p)] = rescale.to_i8(t as i32, lo);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    #[test]
    fn isqrt_is_exact() {
        for v in [
            0u64,
            1,
            2,
            3,
            4,
            15,
            16,
            17,
            1 << 40,
            (1 << 62) - 1,
            u64::MAX >> 2,
        ] {
            let r = isqrt(v);
            assert!(r * r <= v && (r + 1) * (r + 1) > v, "{v}: {r}");
        }
    }

    /// Deterministic values in `[-1, 1)` (a 64-bit LCG).
    fn noise(seed: u64, len: usize) -> impl Iterator<Item = f64> {
        let mut state = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..len).map(move |_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        })
    }

    /// Per channel (mean, biased variance) of `x` (HWC, `c` channels), in f64.
    fn moments(x: &[f64], c: usize, ch: usize) -> (f64, f64) {
        let v: Vec<f64> = x.iter().skip(ch).step_by(c).copied().collect();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let var = v.iter().map(|a| (a - mean) * (a - mean)).sum::<f64>() / v.len() as f64;
        (mean, var)
    }

    /// Maps of `n` pixels and 3 channels with different offsets and spreads.
    fn map(seed: u64, n: usize) -> Vec<f64> {
        noise(seed, 3 * n)
            .enumerate()
            .map(|(i, v)| [0.0, 1.5, -0.4][i % 3] + v * [1.0, 0.3, 2.5][i % 3])
            .collect()
    }

    const SIZES: [usize; 4] = [1, 7, 320, 5120];

    /// The q8 kernel against the exact formula on its own int8 input (with the
    /// same integer `E`): within the module docs' bound.
    #[test]
    fn q8_matches_the_formula_on_its_input() {
        let (s_in, s_out) = (3.0f64 / 127.0, 4.0 / 127.0);
        let out = Requant::from_scale(1.0 / s_out).unwrap();
        for (k, n) in SIZES.into_iter().enumerate() {
            let q: Vec<i8> = map(k as u64, n)
                .iter()
                .map(|v| (v / s_in).round().clamp(-127.0, 127.0) as i8)
                .collect();
            let e = eps_term(n, s_in).unwrap();
            for lo in [-127i8, 0] {
                let mut dst = q.clone();
                instance_norm_q8(n, 3, &mut dst, |_| e, out, lo).unwrap();
                let qf: Vec<f64> = q.iter().map(|&v| v as f64).collect();
                for ch in 0..3 {
                    let (mean, var) = moments(&qf, 3, ch);
                    // y = (n q - S) / sqrt(V + E), V = n^2 var.
                    let d = (n * n) as f64 * var + e as f64;
                    for p in 0..n {
                        let t = n as f64 * (qf[p * 3 + ch] - mean);
                        let v = if d > 0.0 { t / d.sqrt() / s_out } else { 0.0 };
                        let want = v.clamp(lo as f64, 127.0);
                        let bound = 0.5 + v.abs() * 4e-9 + 1e-12;
                        let got = dst[p * 3 + ch] as f64;
                        assert!(
                            (got - want).abs() <= bound,
                            "n {n} ch {ch} p {p}: {got} vs {v}"
                        );
                    }
                }
            }
        }
    }

    /// End to end: the q8 kernel on quantised input against the f64 formula on
    /// the unquantised input. Quantising moves each input by at most `s_in / 2`,
    /// the mean by as much and `sqrt(var + eps)` by at most `s_in / 2` (it is
    /// 1-Lipschitz in the RMS norm), so
    /// `|y_q - y| <= s_in (1 + |y| / 2) / sigma_q + s_out / 2 + |y| 4e-9`.
    #[test]
    fn q8_tracks_the_float_op() {
        let (s_in, s_out) = (3.0f64 / 127.0, 4.0 / 127.0);
        let out = Requant::from_scale(1.0 / s_out).unwrap();
        for (k, n) in SIZES.into_iter().enumerate().skip(1) {
            let x = map(10 + k as u64, n);
            let q: Vec<i8> = x.iter().map(|v| (v / s_in).round() as i8).collect();
            assert!(
                q.iter().all(|&v| v > -127 && v < 127),
                "the input saturated"
            );
            let mut dst = q.clone();
            let e = eps_term(n, s_in).unwrap();
            instance_norm_q8(n, 3, &mut dst, |_| e, out, -127).unwrap();
            let xq: Vec<f64> = q.iter().map(|&v| v as f64 * s_in).collect();
            for ch in 0..3 {
                let (mean, var) = moments(&x, 3, ch);
                let sigma_q = (moments(&xq, 3, ch).1 + EPS as f64).sqrt();
                for p in 0..n {
                    let y = (x[p * 3 + ch] - mean) / (var + EPS as f64).sqrt();
                    if y.abs() > 3.9 {
                        continue; // saturated
                    }
                    let bound = s_in * (1.0 + y.abs() / 2.0) / sigma_q + s_out / 2.0 + 1e-6;
                    let got = dst[p * 3 + ch] as f64 * s_out;
                    assert!((got - y).abs() <= bound, "n {n} ch {ch}: {got} vs {y}");
                }
            }
        }
    }

    /// The float op against the f64 formula: the f32 sums carry at most `n u`
    /// relative error (u = 2^-24) each, so `|y_32 - y| <= 4 n u (1 + |y|) + u`;
    /// in f16 storage add the input's and output's half-precision rounding
    /// (`2^-11` relative each, the input's through `1 / sigma`).
    #[test]
    fn float_matches_the_formula() {
        let u = f32::EPSILON as f64 / 2.0;
        for (k, n) in SIZES.into_iter().enumerate() {
            let x = map(20 + k as u64, n);
            let mut x32: Vec<f32> = x.iter().map(|&v| v as f32).collect();
            let mut x16: Vec<half::f16> = x.iter().map(|&v| half::f16::from_f64(v)).collect();
            let from16: Vec<f64> = x16.iter().map(|v| v.to_f64()).collect();
            instance_norm_float(n, 3, &mut x32).unwrap();
            instance_norm_float(n, 3, &mut x16).unwrap();
            for ch in 0..3 {
                let (mean, var) = moments(&x, 3, ch);
                let (mean16, var16) = moments(&from16, 3, ch);
                let sigma = (var + EPS as f64).sqrt();
                let sigma16 = (var16 + EPS as f64).sqrt();
                for p in 0..n {
                    let i = p * 3 + ch;
                    let y = (x[i] - mean) / sigma;
                    let b32 = 4.0 * n as f64 * u * (1.0 + y.abs()) + u;
                    assert!(
                        (x32[i] as f64 - y).abs() <= b32,
                        "f32 n {n}: {} vs {y}",
                        x32[i]
                    );
                    let y16 = (from16[i] - mean16) / sigma16;
                    let b16 = b32 + y16.abs() * 2f64.powi(-11) + 1e-7;
                    assert!(
                        (x16[i].to_f64() - y16).abs() <= b16,
                        "f16 n {n}: {} vs {y16}",
                        x16[i]
                    );
                }
            }
        }
    }

    #[test]
    fn bad_sizes_are_errors() {
        let mut x = [0.0f32; 6];
        assert!(instance_norm_float(0, 3, &mut x).is_err());
        assert!(instance_norm_float(2, 4, &mut x).is_err());
        let out = Requant::from_scale(10.0).unwrap();
        assert!(instance_norm_q8(2, 3, &mut [0i8; 5], |_| 1, out, -127).is_err());
        let bad = Requant { m: 0, sh: 0 };
        assert!(instance_norm_q8(2, 3, &mut [0i8; 6], |_| 1, bad, -127).is_err());
        assert_eq!(eps_term(4, 0.0), None);
    }
}
