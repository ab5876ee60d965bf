//! Helpers shared by the core's integration tests: a seeded RNG, random cameras,
//! and naive reference implementations written independently of the core.
#![allow(dead_code, clippy::needless_range_loop)]

use corrdepth_core::geometry::{Intrinsics, RelativePose, SourceView};

/// SplitMix64.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }
    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.f64().max(1e-300);
        let u2 = self.f64();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
    pub fn unit_vec(&mut self) -> [f64; 3] {
        loop {
            let v = [self.normal(), self.normal(), self.normal()];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if n > 1e-6 {
                return [v[0] / n, v[1] / n, v[2] / n];
            }
        }
    }
    pub fn features(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.range(-1.0, 1.0) as f32).collect()
    }
}

/// Rotation matrix from axis-angle (Rodrigues).
pub fn rotation(axis: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
    let (s, c) = angle.sin_cos();
    let [x, y, z] = axis;
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

pub fn mat_vec(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    ]
}

/// A random source view: rotation up to `max_deg`, baseline length in
/// `[bmin, bmax]` metres in a random direction, intrinsics near 500 px at 640x480.
pub fn random_view(rng: &mut Rng, max_deg: f64, bmin: f64, bmax: f64) -> SourceView {
    let r = rotation(rng.unit_vec(), rng.range(0.0, max_deg).to_radians());
    let dir = rng.unit_vec();
    let b = rng.range(bmin, bmax);
    let t = [dir[0] * b, dir[1] * b, dir[2] * b];
    let k = Intrinsics::new(
        rng.range(450.0, 550.0) as f32,
        rng.range(450.0, 550.0) as f32,
        rng.range(310.0, 330.0) as f32,
        rng.range(230.0, 250.0) as f32,
    )
    .unwrap();
    SourceView {
        k,
        rel: RelativePose {
            r: r.map(|row| row.map(|v| v as f32)),
            t: t.map(|v| v as f32),
        },
    }
}

/// The view's pose as f64 (from its f32 values, so tests see what the core sees).
pub fn rel_f64(v: &SourceView) -> ([[f64; 3]; 3], [f64; 3]) {
    (
        v.rel.r.map(|row| row.map(|x| x as f64)),
        v.rel.t.map(|x| x as f64),
    )
}

/// Projects reference pixel (x, y) at depth d into view v, in f64. None if behind.
pub fn project_f64(k_ref: &Intrinsics, v: &SourceView, x: f64, y: f64, d: f64) -> Option<[f64; 2]> {
    let ray = [
        (x - k_ref.cx as f64) / k_ref.fx as f64,
        (y - k_ref.cy as f64) / k_ref.fy as f64,
        1.0,
    ];
    let (r, t) = rel_f64(v);
    let m = mat_vec(&r, [ray[0] * d, ray[1] * d, d]);
    let p = [m[0] + t[0], m[1] + t[1], m[2] + t[2]];
    if p[2] <= 1e-9 {
        return None;
    }
    Some([
        v.k.fx as f64 * p[0] / p[2] + v.k.cx as f64,
        v.k.fy as f64 * p[1] / p[2] + v.k.cy as f64,
    ])
}

/// Naive f64 pyramid: `pyr[l][p][y][x]`, level 0 = dot / sqrt(d), then 2x2 floor pooling.
pub struct NaivePyramid {
    pub h: usize,
    pub w: usize,
    pub levels: Vec<Vec<Vec<f64>>>,
}

impl NaivePyramid {
    pub fn new(h: usize, w: usize, d: usize, e: &[f32], f: &[f32]) -> Self {
        let n = h * w;
        let mut levels = vec![];
        let mut l0 = vec![];
        for p in 0..n {
            let mut row = vec![0.0; n];
            for q in 0..n {
                let mut s = 0.0f64;
                for c in 0..d {
                    s += e[p * d + c] as f64 * f[q * d + c] as f64;
                }
                row[q] = s / (d as f64).sqrt();
            }
            l0.push(row);
        }
        levels.push(l0);
        let (mut ph, mut pw) = (h, w);
        for _ in 1..4 {
            let (nh, nw) = (ph / 2, pw / 2);
            let prev = levels.last().unwrap();
            let mut lv = vec![];
            for p in 0..n {
                let mut row = vec![0.0; nh * nw];
                for y in 0..nh {
                    for x in 0..nw {
                        let g = |yy: usize, xx: usize| prev[p][yy * pw + xx];
                        row[y * nw + x] = (g(2 * y, 2 * x)
                            + g(2 * y, 2 * x + 1)
                            + g(2 * y + 1, 2 * x)
                            + g(2 * y + 1, 2 * x + 1))
                            / 4.0;
                    }
                }
                lv.push(row);
            }
            levels.push(lv);
            ph = nh;
            pw = nw;
        }
        NaivePyramid { h, w, levels }
    }

    pub fn dims(&self, l: usize) -> (usize, usize) {
        (self.h >> l, self.w >> l)
    }

    pub fn get(&self, l: usize, p: usize, x: i64, y: i64) -> f64 {
        let (hl, wl) = self.dims(l);
        if x < 0 || y < 0 || x >= wl as i64 || y >= hl as i64 {
            0.0
        } else {
            self.levels[l][p][y as usize * wl + x as usize]
        }
    }

    /// Max |value| of level l over all reference pixels.
    pub fn max_abs(&self, l: usize) -> f64 {
        self.levels[l]
            .iter()
            .flatten()
            .fold(0.0, |a, v| a.max(v.abs()))
    }

    /// Naive lookup of one view: 196 values for reference pixel p at level-0 source
    /// position (x, y): level centre (c + 0.5) / 2^l - 0.5, 7x7 integer offsets,
    /// bilinear, zero outside; channel 49 l + 7 (dx + 3) + (dy + 3).
    pub fn lookup(&self, p: usize, x: f64, y: f64) -> Vec<f64> {
        let mut out = vec![0.0; 196];
        if !(x.is_finite() && y.is_finite()) {
            return out;
        }
        for l in 0..4 {
            let s = (1u32 << l) as f64;
            let (cx, cy) = ((x + 0.5) / s - 0.5, (y + 0.5) / s - 0.5);
            for (i, dx) in (-3i64..=3).enumerate() {
                for (j, dy) in (-3i64..=3).enumerate() {
                    let (sx, sy) = (cx + dx as f64, cy + dy as f64);
                    if sx.abs() > 1e7 || sy.abs() > 1e7 {
                        continue;
                    }
                    let (x0, y0) = (sx.floor(), sy.floor());
                    let (fx, fy) = (sx - x0, sy - y0);
                    let (xi, yi) = (x0 as i64, y0 as i64);
                    let v = (1.0 - fx) * (1.0 - fy) * self.get(l, p, xi, yi)
                        + fx * (1.0 - fy) * self.get(l, p, xi + 1, yi)
                        + (1.0 - fx) * fy * self.get(l, p, xi, yi + 1)
                        + fx * fy * self.get(l, p, xi + 1, yi + 1);
                    out[l * 49 + i * 7 + j] = v;
                }
            }
        }
        out
    }
}

/// The SIMD kernels to hold to the scalar reference here: `Simd`, and `SimdDot`
/// (the q8 dot products on aarch64's `SDOT`; on other targets the same code as
/// `Simd`) unless this is an aarch64 CPU without the instruction. With
/// `CORRDEPTH_REQUIRE_DOTPROD` set (CI's qemu-aarch64 runs, CPU model `max`), such
/// a CPU fails the test instead of skipping `SimdDot`.
pub fn simd_kernels() -> Vec<corrdepth_core::Kernel> {
    use corrdepth_core::{DotProduct, Kernel};
    #[cfg(target_arch = "aarch64")]
    let present = std::arch::is_aarch64_feature_detected!("dotprod");
    #[cfg(not(target_arch = "aarch64"))]
    let present = true;
    if !present {
        assert!(
            std::env::var_os("CORRDEPTH_REQUIRE_DOTPROD").is_none(),
            "CORRDEPTH_REQUIRE_DOTPROD is set but this CPU has no SDOT"
        );
        return vec![Kernel::Simd];
    }
    // SAFETY: on aarch64 the CPU has FEAT_DotProd (checked above); elsewhere the
    // token selects nothing.
    vec![
        Kernel::Simd,
        Kernel::SimdDot(unsafe { DotProduct::assume_present() }),
    ]
}
