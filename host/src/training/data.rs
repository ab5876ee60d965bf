//! What `corrdepth train` trains on: synthetic scenes rendered on the fly
//! ([`crate::training::step::train_example`]) mixed with real tuples from imported scenes.
//!
//! # Real tuples
//! A real example is a tuple of an imported scene ([`crate::datasets`]): its reference
//! and `views` sources drawn at random from the tuple's candidate sources, each
//! fitted to the spec's size ([`crate::io::View::fit`]), with the same photometric
//! augmentation as the synthetic images. The scene's depth supervises the depth and,
//! through depth and poses, the flow; pixels without depth (0) are masked out of both
//! terms of the loss ([`crate::training::step::loss`]).
//!
//! # Mix
//! Example `i` of a run is real with probability `ratio`, decided by its own random
//! stream (`Rng::new(seed ^ MIX_STREAM, i)`), so a run with `ratio` 0 draws exactly
//! the synthetic examples of a run without real data. Real scenes are drawn in
//! proportion to their number of tuples.
//!
//! # Photo textures
//! Optionally (`--photo-textures`) synthetic surfaces show photographs: the
//! reference images of the real training tuples (at most [`MAX_TEXTURES`] of them,
//! evenly spaced) and every image in `--texture-dir` folders.
//!
//! # Sensor effects
//! Optionally (`--sensor-effects`) every synthetic image gets what a real camera adds:
//! exposure gain 0.6-1.4, vignetting `1 - v r^2` with `v` in 0-0.4 (`r` = distance to
//! the image centre over the half-diagonal), a Gaussian blur of sigma 0-1 px and
//! signal-dependent noise (sigma `0.01 sqrt(x)` on top of the augmentation's).
//!
//! # Geometric augmentation
//! Optionally (`--geometric-augment`) every example, real or synthetic, is mirrored
//! left-right with probability 1/2 and its whole scene scaled by `s` (log-uniform in
//! [`SCALE_RANGE`]); see [`geometric_augment`]. Both keep the example exactly
//! consistent: the same multi-view geometry, seen in a mirror or at another size.

use crate::corenet::to_rgb8;
use crate::datasets::open_scene;
use crate::io::{load_view, Manifest};
use crate::rng::Rng;
use crate::synth::TextureBank;
use crate::training::step::{augment, train_example_with, Example};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// Most real training frames used as photo textures.
pub const MAX_TEXTURES: usize = 200;

/// Stream separating the real/synthetic draw from the synthetic scene draw.
pub const MIX_STREAM: u64 = 0x00BE_A1DA_7A00;

/// An imported scene whose tuples are training examples.
pub struct RealSet {
    /// Where it was opened from.
    pub path: PathBuf,
    manifest: Manifest,
    dir: PathBuf,
}

impl RealSet {
    /// Opens a scene (manifest or dataset folder); it must have tuples with depth.
    pub fn open(path: &Path) -> Result<RealSet> {
        let (manifest, dir) = open_scene(path)?;
        if manifest.tuples.is_empty() {
            bail!("{} has no tuples", path.display());
        }
        Ok(RealSet {
            path: path.to_path_buf(),
            manifest,
            dir,
        })
    }

    /// Number of tuples.
    pub fn len(&self) -> usize {
        self.manifest.tuples.len()
    }

    /// Whether the set has no tuple.
    pub fn is_empty(&self) -> bool {
        self.manifest.tuples.is_empty()
    }

    /// Tuple `t` with sources `sources` (indices into its source list), fitted to
    /// `width x height`, without augmentation: images in [0, 1].
    pub fn example(
        &self,
        t: usize,
        sources: &[usize],
        width: usize,
        height: usize,
    ) -> Result<Example> {
        let tuple = &self.manifest.tuples[t];
        let ids: Vec<usize> = std::iter::once(tuple.reference)
            .chain(sources.iter().map(|&s| tuple.sources[s]))
            .collect();
        let views = ids
            .iter()
            .map(|&i| Ok(load_view(&self.manifest, &self.dir, i)?.fit(width, height)))
            .collect::<Result<Vec<_>>>()
            .with_context(|| format!("{} tuple {t}", self.path.display()))?;
        let depth = views[0].depth.clone().with_context(|| {
            format!(
                "{} tuple {t}: the reference has no depth",
                self.path.display()
            )
        })?;
        Ok(Example {
            images: views.iter().map(|v| v.rgb.clone()).collect(),
            k: views.iter().map(|v| v.k).collect(),
            poses: views.iter().map(|v| v.pose).collect(),
            depth,
        })
    }

    /// The image files of the tuples' reference frames, every `step`-th (photo textures).
    pub fn reference_images(&self, step: usize) -> Vec<PathBuf> {
        self.manifest
            .tuples
            .iter()
            .step_by(step.max(1))
            .map(|t| self.dir.join(&self.manifest.frames[t.reference].image))
            .collect()
    }

    /// Every tuple with its first `views` sources, unaugmented (validation).
    pub fn eval_examples(&self, views: usize, width: usize, height: usize) -> Result<Vec<Example>> {
        let first: Vec<usize> = (0..views).collect();
        (0..self.len())
            .filter(|&t| self.manifest.tuples[t].sources.len() >= views)
            .map(|t| self.example(t, &first, width, height))
            .collect()
    }
}

/// The training data of a run.
pub struct DataMix {
    /// Spec input width, pixels.
    pub width: usize,
    /// Spec input height, pixels.
    pub height: usize,
    /// Source views per example.
    pub views: usize,
    /// Run seed.
    pub seed: u64,
    /// Probability that an example is real.
    pub ratio: f64,
    /// Real training scenes.
    pub real: Vec<RealSet>,
    /// Sensor effects on synthetic images.
    pub sensor_effects: bool,
    /// Mirror and scale augmentation ([`geometric_augment`]) on every example.
    pub geometric: bool,
    /// Photographs on synthetic surfaces ([`crate::synth::generate_with`]).
    pub textures: Option<TextureBank>,
}

impl DataMix {
    /// Example `i` of the run (deterministic in the seed and `i`).
    pub fn example(&self, i: u64) -> Result<Example> {
        let mut mix = Rng::new(self.seed ^ MIX_STREAM, i);
        let total: usize = self.real.iter().map(RealSet::len).sum();
        let mut ex = if total > 0 && mix.f64() < self.ratio {
            self.real_example(&mut mix, total)?
        } else {
            let bank = self.textures.as_ref();
            let mut ex =
                train_example_with(self.width, self.height, self.views, self.seed, i, bank);
            if self.sensor_effects {
                for img in &mut ex.images {
                    sensor_effects(img, self.width, self.height, &mut mix);
                }
            }
            ex
        };
        if self.geometric {
            let mirror = mix.f64() < 0.5;
            let scale = mix.range(SCALE_RANGE.0.ln(), SCALE_RANGE.1.ln()).exp();
            geometric_augment(&mut ex, self.width, mirror, scale);
        }
        Ok(ex)
    }

    fn real_example(&self, rng: &mut Rng, total: usize) -> Result<Example> {
        let mut pick = rng.below(total);
        let set = self
            .real
            .iter()
            .find(|s| {
                let here = pick < s.len();
                if !here {
                    pick -= s.len();
                }
                here
            })
            .context("no real set")?;
        let tuple = &set.manifest.tuples[pick];
        let n = tuple.sources.len();
        if n < self.views {
            bail!(
                "{} tuple {pick} has {n} sources, the spec needs {}",
                set.path.display(),
                self.views
            );
        }
        let mut order: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            order.swap(i, rng.below(i + 1));
        }
        let mut ex = set.example(pick, &order[..self.views], self.width, self.height)?;
        for img in &mut ex.images {
            *img = augment(&to_rgb8(img), rng);
        }
        Ok(ex)
    }
}

/// Range of the scene scale of [`geometric_augment`] (drawn log-uniformly).
pub const SCALE_RANGE: (f64, f64) = (0.7, 1.4);

/// Mirrors an example left-right (when `mirror`) and scales its scene by `scale`.
///
/// Mirror: with `F = diag(-1, 1, 1)` applied to every camera frame and to the world,
/// an image column `x` becomes `width - 1 - x` (pixel centres at integers), so
/// `cx' = width - 1 - cx`, and a camera-to-world pose `P = [R | t]` becomes
/// `F P F` (`R' = F R F` stays a rotation, `t' = F t`). Scale: depth and camera
/// positions times `scale`; rotations, intrinsics and images unchanged. Either
/// way every pixel's match in every source moves exactly as the image does.
pub fn geometric_augment(ex: &mut Example, width: usize, mirror: bool, scale: f64) {
    if mirror {
        for img in &mut ex.images {
            mirror_rows(img, width, 3);
        }
        mirror_rows(&mut ex.depth, width, 1);
        for k in &mut ex.k {
            k[2] = (width - 1) as f64 - k[2];
        }
        for pose in &mut ex.poses {
            for (i, row) in pose.iter_mut().enumerate().take(3) {
                for (j, v) in row.iter_mut().enumerate() {
                    // F P F: flip the sign where exactly one of row and column is x.
                    if (i == 0) != (j == 0) {
                        *v = -*v;
                    }
                }
            }
        }
    }
    for pose in &mut ex.poses {
        for row in pose.iter_mut().take(3) {
            row[3] *= scale;
        }
    }
    for d in &mut ex.depth {
        *d = (*d as f64 * scale) as f32;
    }
}

/// Reverses every row of an interleaved `channels`-per-pixel image `width` wide.
fn mirror_rows<T: Copy>(img: &mut [T], width: usize, channels: usize) {
    for row in img.chunks_exact_mut(width * channels) {
        for x in 0..width / 2 {
            for c in 0..channels {
                row.swap(x * channels + c, (width - 1 - x) * channels + c);
            }
        }
    }
}

/// Applies the module docs' sensor effects to an RGB `[0, 1]` HWC image.
pub fn sensor_effects(img: &mut [f32], width: usize, height: usize, rng: &mut Rng) {
    let gain = rng.range(0.6, 1.4) as f32;
    let vignette = rng.range(0.0, 0.4) as f32;
    let sigma = rng.range(0.0, 1.0) as f32;
    blur(img, width, height, sigma);
    let (cx, cy) = ((width as f32 - 1.0) / 2.0, (height as f32 - 1.0) / 2.0);
    let half_diagonal2 = cx * cx + cy * cy;
    for y in 0..height {
        for x in 0..width {
            let r2 = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)) / half_diagonal2.max(1.0);
            let f = gain * (1.0 - vignette * r2);
            for c in 0..3 {
                let v = &mut img[(y * width + x) * 3 + c];
                let lit = (*v * f).clamp(0.0, 1.0);
                *v = (lit + 0.01 * lit.sqrt() * rng.normal() as f32).clamp(0.0, 1.0);
            }
        }
    }
}

/// Separable 3-tap Gaussian blur of standard deviation `sigma` pixels (borders
/// clamped); `sigma` near 0 leaves the image as it is.
fn blur(img: &mut [f32], width: usize, height: usize, sigma: f32) {
    if sigma < 0.05 {
        return;
    }
    let side = (-0.5 / (sigma * sigma)).exp();
    let (w0, w1) = (1.0 / (1.0 + 2.0 * side), side / (1.0 + 2.0 * side));
    let at = |v: &[f32], x: usize, y: usize, c: usize| v[(y * width + x) * 3 + c];
    let src = img.to_vec();
    let mut tmp = vec![0.0f32; src.len()];
    for y in 0..height {
        for x in 0..width {
            for c in 0..3 {
                let l = at(&src, x.saturating_sub(1), y, c);
                let r = at(&src, (x + 1).min(width - 1), y, c);
                tmp[(y * width + x) * 3 + c] = w0 * at(&src, x, y, c) + w1 * (l + r);
            }
        }
    }
    for y in 0..height {
        for x in 0..width {
            for c in 0..3 {
                let u = at(&tmp, x, y.saturating_sub(1), c);
                let d = at(&tmp, x, (y + 1).min(height - 1), c);
                img[(y * width + x) * 3 + c] = w0 * at(&tmp, x, y, c) + w1 * (u + d);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::write_scene;
    use crate::synth::{generate, SynthConfig};

    fn mix(ratio: f64, real: Vec<RealSet>, sensor_effects: bool) -> DataMix {
        DataMix {
            width: 32,
            height: 24,
            views: 2,
            seed: 3,
            ratio,
            real,
            sensor_effects,
            geometric: false,
            textures: None,
        }
    }

    #[test]
    fn no_real_data_draws_the_synthetic_examples_unchanged() {
        let m = mix(0.5, Vec::new(), false);
        for i in 0..3 {
            let a = m.example(i).unwrap();
            let b = crate::training::step::train_example(32, 24, 2, 3, i);
            assert_eq!(a.images, b.images);
            assert_eq!(a.depth, b.depth);
        }
        // Sensor effects change the images, not the geometry.
        let s = mix(0.0, Vec::new(), true).example(0).unwrap();
        let b = crate::training::step::train_example(32, 24, 2, 3, 0);
        assert_ne!(s.images, b.images);
        assert_eq!((s.depth, s.poses), (b.depth, b.poses));
        assert!(s.images.iter().flatten().all(|v| (0.0..=1.0).contains(v)));
    }

    /// The mirrored, scaled example's matches are the original's, mirrored: every
    /// valid pixel `(x, y)` matching `(u, v)` in a source becomes pixel
    /// `(W-1-x, y)` matching `(W-1-u, v)`. Matches are computed through f32 cameras
    /// (`cameras`), so they agree to about 1e-5 relative of ~30 px: 1e-3 px.
    #[test]
    fn mirror_and_scale_keep_every_match_consistent() {
        use crate::reference::cameras;
        use crate::training::step::train_example;
        use crate::training::supervision::matches_from_depth;
        let (w, h) = (32, 24);
        let matches = |ex: &Example| {
            let cams = cameras(&ex.k, &ex.poses).unwrap();
            let s = &cams.sources[0];
            matches_from_depth(&ex.depth, w, h, &cams.k_ref, &s.k, &s.rel)
        };
        let ex = train_example(w, h, 2, 3, 0);
        let before = matches(&ex);
        let mut aug = train_example(w, h, 2, 3, 0);
        geometric_augment(&mut aug, w, true, 1.3);
        let after = matches(&aug);
        let mut checked = 0;
        for y in 0..h {
            for x in 0..w {
                let (i, j) = (y * w + x, y * w + (w - 1 - x));
                assert!((aug.depth[j] - 1.3 * ex.depth[i]).abs() <= 1e-5 * ex.depth[i]);
                if before[2 * i].is_finite() {
                    let u = (w - 1) as f32 - before[2 * i];
                    assert!((after[2 * j] - u).abs() < 1e-3, "x {x} y {y}");
                    assert!((after[2 * j + 1] - before[2 * i + 1]).abs() < 1e-3);
                    checked += 1;
                }
            }
        }
        assert!(checked > w * h / 2, "{checked}");
        // Mirroring twice at scale 1 gives the example back.
        let mut twice = train_example(w, h, 2, 3, 0);
        geometric_augment(&mut twice, w, true, 1.0);
        geometric_augment(&mut twice, w, true, 1.0);
        assert_eq!(
            (twice.images, twice.depth, twice.poses),
            (ex.images, ex.depth, ex.poses)
        );
    }

    #[test]
    fn real_tuples_come_from_the_scene_with_its_depth() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = SynthConfig {
            width: 32,
            height: 24,
            sources: 3,
            supersample: 1,
        };
        let scene = generate(&cfg, 11);
        write_scene(&scene, &tmp.path().join("s"), false).unwrap();
        let set = RealSet::open(&tmp.path().join("s")).unwrap();
        assert_eq!(set.len(), 1);
        let m = mix(1.0, vec![set], false);
        let ex = m.example(5).unwrap();
        assert_eq!(ex.images.len(), 3);
        assert_eq!(ex.depth, scene.frames[0].depth);
        // The sources are two distinct ones of the three, by pose (the manifest's JSON
        // keeps poses to the last digit or so, not bit for bit).
        let close = |a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]| {
            a.iter()
                .flatten()
                .zip(b.iter().flatten())
                .all(|(x, y)| (x - y).abs() < 1e-12)
        };
        let ids: Vec<usize> = ex.poses[1..]
            .iter()
            .map(|p| scene.frames.iter().position(|f| close(&f.pose, p)).unwrap())
            .collect();
        assert!(
            ids.iter().all(|&i| (1..=3).contains(&i)) && ids[0] != ids[1],
            "{ids:?}"
        );
        let val = m.real[0].eval_examples(2, 32, 24).unwrap();
        assert_eq!(val.len(), 1);
        assert!(close(&val[0].poses[1], &scene.frames[1].pose));
    }
}
