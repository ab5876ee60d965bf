//! What a surface looks like: procedural patterns and noise, photographs
//! mapped onto it ([`TextureBank`]), and its albedo at a point.

use super::vec3::V3;
use crate::rng::{hash3, Rng};

#[derive(Clone, Copy, Debug)]
pub(super) enum Pattern {
    Noise { freq: f64 },
    Stripes { freq: f64, angle: f64 },
    Checker { freq: f64 },
    Solid,
}

#[derive(Clone, Copy, Debug)]
pub(super) struct Material {
    pub(super) pattern: Pattern,
    pub(super) c1: V3,
    pub(super) c2: V3,
    pub(super) seed: u64,
    pub(super) photo: Option<PhotoMap>,
}

/// A photograph of the bank mapped onto a surface: `size` metres per repeat.
#[derive(Clone, Copy, Debug)]
pub(super) struct PhotoMap {
    pub(super) index: usize,
    pub(super) size: f64,
    pub(super) offset: [f64; 2],
}

/// Photographs to texture synthetic surfaces with, 8-bit sRGB.
pub struct TextureBank {
    pub(super) photos: Vec<(usize, usize, Vec<u8>)>,
    /// sRGB byte -> linear (the renderer's light is linear; images get gamma 2.2).
    pub(super) to_linear: [f64; 256],
}

impl TextureBank {
    /// Decodes `paths` (PNG / JPEG), each box-filtered down by an integer factor
    /// until its longer side is at most `max_side` pixels.
    pub fn from_images(paths: &[std::path::PathBuf], max_side: usize) -> anyhow::Result<Self> {
        use anyhow::Context;
        let mut photos = Vec::with_capacity(paths.len());
        for p in paths {
            let img = image::open(p)
                .with_context(|| format!("cannot read texture {}", p.display()))?
                .to_rgb8();
            let (w, h) = (img.width() as usize, img.height() as usize);
            let f = w.max(h).div_ceil(max_side.max(1)).max(1);
            let (sw, sh) = (w / f, h / f);
            anyhow::ensure!(sw >= 2 && sh >= 2, "texture {} is too small", p.display());
            let raw = img.into_raw();
            let mut out = vec![0u8; sw * sh * 3];
            for y in 0..sh {
                for x in 0..sw {
                    for c in 0..3 {
                        let mut acc = 0u32;
                        for dy in 0..f {
                            for dx in 0..f {
                                acc += u32::from(raw[((y * f + dy) * w + x * f + dx) * 3 + c]);
                            }
                        }
                        out[(y * sw + x) * 3 + c] = (acc / (f * f) as u32) as u8;
                    }
                }
            }
            photos.push((sw, sh, out));
        }
        let mut to_linear = [0.0; 256];
        for (i, v) in to_linear.iter_mut().enumerate() {
            *v = (i as f64 / 255.0).powf(2.2);
        }
        Ok(TextureBank { photos, to_linear })
    }

    /// Number of photographs.
    pub fn len(&self) -> usize {
        self.photos.len()
    }

    /// Whether the bank holds none.
    pub fn is_empty(&self) -> bool {
        self.photos.is_empty()
    }

    /// Linear RGB of photo `map` at surface coordinates `(u, v)` metres, bilinear,
    /// tiled.
    pub(super) fn sample(&self, map: &PhotoMap, u: f64, v: f64) -> V3 {
        let (w, h, rgb) = &self.photos[map.index % self.photos.len()];
        let x = ((u / map.size + map.offset[0]).rem_euclid(1.0)) * *w as f64 - 0.5;
        let y = ((v / map.size + map.offset[1]).rem_euclid(1.0)) * *h as f64 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let wrap = |i: f64, n: usize| (i as i64).rem_euclid(n as i64) as usize;
        let mut out = [0.0; 3];
        for (dy, wy) in [(0.0, 1.0 - fy), (1.0, fy)] {
            for (dx, wx) in [(0.0, 1.0 - fx), (1.0, fx)] {
                let i = (wrap(y0 + dy, *h) * w + wrap(x0 + dx, *w)) * 3;
                for c in 0..3 {
                    out[c] += wx * wy * self.to_linear[rgb[i + c] as usize];
                }
            }
        }
        out
    }
}

/// Stream of the photo-texture draws (independent of the scene's own draws).
pub(super) const PHOTO_STREAM: u64 = 0x0F07_0000;

impl Material {
    pub(super) fn random(rng: &mut Rng) -> Self {
        let pattern = match rng.below(4) {
            0 => Pattern::Noise {
                freq: rng.range(1.5, 8.0),
            },
            1 => Pattern::Stripes {
                freq: rng.range(2.0, 10.0),
                angle: rng.range(0.0, std::f64::consts::PI),
            },
            2 => Pattern::Checker {
                freq: rng.range(2.0, 8.0),
            },
            _ => Pattern::Solid,
        };
        let mut colour = || {
            [
                rng.range(0.05, 0.95),
                rng.range(0.05, 0.95),
                rng.range(0.05, 0.95),
            ]
        };
        Material {
            pattern,
            c1: colour(),
            c2: colour(),
            seed: rng.next_u64(),
            photo: None,
        }
    }

    /// Albedo at surface coordinates `(u, v)` in metres.
    pub(super) fn albedo(&self, u: f64, v: f64) -> V3 {
        let t = match self.pattern {
            Pattern::Noise { freq } => fbm(u * freq, v * freq, self.seed, 4),
            Pattern::Stripes { freq, angle } => {
                let s =
                    (2.0 * std::f64::consts::PI * freq * (u * angle.cos() + v * angle.sin())).sin();
                (0.5 + 2.0 * s).clamp(0.0, 1.0)
            }
            Pattern::Checker { freq } => {
                (((u * freq).floor() + (v * freq).floor()) as i64).rem_euclid(2) as f64
            }
            Pattern::Solid => 0.0,
        };
        // Fine grain everywhere, so even solid surfaces have texture to match.
        let grain = 0.25 * (fbm(u * 30.0, v * 30.0, self.seed ^ 0x5EED, 2) - 0.5);
        let mix = |a: f64, b: f64| (a + (b - a) * t + grain).clamp(0.0, 1.0);
        [
            mix(self.c1[0], self.c2[0]),
            mix(self.c1[1], self.c2[1]),
            mix(self.c1[2], self.c2[2]),
        ]
    }
}

/// Value noise on the integer lattice with smoothstep interpolation, in `[0, 1)`.
pub(super) fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (xf, yf) = (x.floor(), y.floor());
    let (xi, yi) = (xf as i64, yf as i64);
    let (tx, ty) = (x - xf, y - yf);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let a = hash3(xi, yi, seed);
    let b = hash3(xi + 1, yi, seed);
    let c = hash3(xi, yi + 1, seed);
    let d = hash3(xi + 1, yi + 1, seed);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

/// Fractal sum of `octaves` value-noise octaves, normalised to `[0, 1)`.
pub(super) fn fbm(x: f64, y: f64, seed: u64, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut total, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value_noise(x * f, y * f, seed.wrapping_add(o as u64));
        total += amp;
        amp *= 0.5;
        f *= 2.0;
    }
    sum / total
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{generate, generate_with, SynthConfig};

    #[test]
    fn photo_textures_change_colour_not_geometry() {
        let tmp = tempfile::tempdir().unwrap();
        let photo = tmp.path().join("photo.png");
        image::RgbImage::from_fn(64, 48, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 5) as u8, ((x ^ y) * 8) as u8])
        })
        .save(&photo)
        .unwrap();
        let bank = TextureBank::from_images(&[photo], 32).unwrap();
        assert_eq!(bank.photos[0].0, 32, "64 px boxed down by 2");
        let cfg = SynthConfig {
            width: 40,
            height: 32,
            sources: 2,
            supersample: 1,
        };
        let plain = generate(&cfg, 9);
        assert_eq!(generate_with(&cfg, 9, None), plain);
        let photo = generate_with(&cfg, 9, Some(&bank));
        for (a, b) in plain.frames.iter().zip(&photo.frames) {
            assert_eq!((&a.depth, a.k, a.pose), (&b.depth, b.k, b.pose));
        }
        assert_ne!(plain.frames[0].rgb, photo.frames[0].rgb);
    }
}
