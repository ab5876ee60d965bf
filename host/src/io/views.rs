//! Views: a frame's files checked from their headers, loaded, and fitted to the
//! network's input size.

use anyhow::{bail, ensure, Context, Result};
use corrdepth_core::geometry::{scale_coord, unscale_coord};
use std::fs;
use std::path::Path;

use super::depth::read_depth;
use super::images::{is_truncated_jpeg, is_truncated_png, read_rgb8};
use super::manifest::{FrameEntry, Manifest};

/// Checks a frame's files from their headers, without decoding them: the image
/// is `size` (the set's), complete (a PNG ends with its end chunk, a JPEG with
/// its end marker); a PNG or PGM depth map is 16-bit grey and, unless it has
/// intrinsics of its own (`depth_k`), the image's size. Errors name the file.
pub fn check_frame_files(frame: &FrameEntry, dir: &Path, size: (usize, usize)) -> Result<()> {
    let image = dir.join(&frame.image);
    let dims = image::ImageReader::open(&image)
        .and_then(|r| r.with_guessed_format())
        .with_context(|| format!("cannot read image {}", image.display()))?
        .into_dimensions()
        .with_context(|| format!("cannot read image {}", image.display()))?;
    ensure!(
        (dims.0 as usize, dims.1 as usize) == size,
        "image {} is {}x{}, the set's images are {}x{}",
        image.display(),
        dims.0,
        dims.1,
        size.0,
        size.1
    );
    ensure!(
        !is_truncated_png(&image)?,
        "image {} is a truncated PNG (no end chunk)",
        image.display()
    );
    let bytes_tail = {
        let b = fs::read(&image).with_context(|| format!("cannot read {}", image.display()))?;
        is_truncated_jpeg(&b)
    };
    ensure!(
        !bytes_tail,
        "image {} is a truncated JPEG (no end-of-image marker)",
        image.display()
    );
    let Some(depth) = &frame.depth else {
        return Ok(());
    };
    let depth = dir.join(depth);
    let ext = depth
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if ext == "npy" || ext == "pfm" {
        return Ok(());
    }
    ensure!(
        !is_truncated_png(&depth)?,
        "depth {} is a truncated PNG (no end chunk)",
        depth.display()
    );
    let decoder = image::ImageReader::open(&depth)
        .and_then(|r| r.with_guessed_format())
        .with_context(|| format!("cannot read depth {}", depth.display()))?
        .into_decoder()
        .with_context(|| format!("cannot read depth {}", depth.display()))?;
    use image::ImageDecoder;
    let (colour, (w, h)) = (decoder.color_type(), decoder.dimensions());
    ensure!(
        colour == image::ColorType::L16,
        "depth {} is {colour:?}, depth maps must be 16-bit grey",
        depth.display()
    );
    ensure!(
        frame.depth_k.is_some() || (w as usize, h as usize) == size,
        "depth {} is {w}x{h}, its image {}x{}",
        depth.display(),
        size.0,
        size.1
    );
    Ok(())
}

/// A loaded view: image as f32 RGB in `[0, 1]` (HWC), optional depth, camera.
#[derive(Clone, Debug)]
pub struct View {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// RGB in `[0, 1]`, row-major HWC.
    pub rgb: Vec<f32>,
    /// Depth in metres (0 = no value), if the frame has ground truth.
    pub depth: Option<Vec<f32>>,
    /// Intrinsics `(fx, fy, cx, cy)`.
    pub k: [f64; 4],
    /// Camera-to-world.
    pub pose: [[f64; 4]; 4],
}

/// Loads frame `i` of a manifest whose folder is `dir`.
pub fn load_view(m: &Manifest, dir: &Path, i: usize) -> Result<View> {
    let f = m.frames.get(i).with_context(|| format!("no frame {i}"))?;
    let (w, h, rgb) = read_rgb8(&dir.join(&f.image))?;
    ensure!(
        (w, h) == (m.width, m.height),
        "frame {i}: the image {} is {w}x{h} but the manifest says {}x{} (its intrinsics are \
         for that size)",
        f.image,
        m.width,
        m.height
    );
    let depth = match &f.depth {
        Some(p) => {
            let (dw, dh, mut d) = read_depth(&dir.join(p), f.depth_scale, f.depth_invalid)?;
            if let Some([fb, doffs]) = f.depth_from_disparity {
                for v in &mut d {
                    let z = fb / (*v as f64 + doffs);
                    *v = if *v > 0.0 && z.is_finite() && z > 0.0 {
                        z as f32
                    } else {
                        0.0
                    };
                }
            }
            if let Some([near, far]) = f.depth_range {
                for v in &mut d {
                    if !((near as f32..=far as f32).contains(v)) {
                        *v = 0.0;
                    }
                }
            }
            match f.depth_k {
                Some(dk) => Some(resample_depth(&d, dw, dh, &dk, w, h, &f.k)),
                None if (dw, dh) == (w, h) => Some(d),
                None => bail!("frame {i}: the depth map {p} is {dw}x{dh} but its image {} is {w}x{h} (and the frame has no depth_k)", f.image),
            }
        }
        None => None,
    };
    Ok(View {
        width: w,
        height: h,
        rgb: rgb.into_iter().map(|v| v as f32 / 255.0).collect(),
        depth,
        k: f.k,
        pose: f.pose,
    })
}

/// Resamples a `dw x dh` depth map with intrinsics `dk` onto a `w x h` grid with
/// intrinsics `k` of the same camera (same centre and orientation): image pixel
/// `(u, v)` takes the nearest depth pixel on its ray, `dk (K^-1 (u, v, 1))`; rays that
/// leave the depth map get 0 (no value).
pub fn resample_depth(
    d: &[f32],
    dw: usize,
    dh: usize,
    dk: &[f64; 4],
    w: usize,
    h: usize,
    k: &[f64; 4],
) -> Vec<f32> {
    let mut out = vec![0.0f32; w * h];
    for v in 0..h {
        for u in 0..w {
            let x = (u as f64 - k[2]) / k[0] * dk[0] + dk[2];
            let y = (v as f64 - k[3]) / k[1] * dk[1] + dk[3];
            let (xi, yi) = (x.round(), y.round());
            if xi >= 0.0 && yi >= 0.0 && (xi as usize) < dw && (yi as usize) < dh {
                out[v * w + u] = d[yi as usize * dw + xi as usize];
            }
        }
    }
    out
}

impl View {
    /// Resizes and centre-crops to `width x height`, adjusting the intrinsics by
    /// the project's pixel-centre rule (`x' = (x + 0.5) / s - 0.5`, then minus the
    /// crop offset). The image is scaled uniformly so that it covers the target, then
    /// cropped. Colour is resampled bilinearly (area-averaged when shrinking by 2 or
    /// more); depth takes the nearest source pixel so that no depth is invented
    /// across an edge.
    pub fn fit(&self, width: usize, height: usize) -> View {
        let s = (self.width as f64 / width as f64).min(self.height as f64 / height as f64);
        // Size after scaling, then the crop offset in scaled pixels.
        let sw = self.width as f64 / s;
        let sh = self.height as f64 / s;
        let ox = ((sw - width as f64) / 2.0).floor();
        let oy = ((sh - height as f64) / 2.0).floor();
        // The project's one scaling rule: target pixel x (plus the crop offset) to
        // source pixel, and the principal point the other way.
        let to_src = |x: f64, o: f64| unscale_coord((x + o) as f32, s as f32) as f64;
        let mut rgb = vec![0.0f32; width * height * 3];
        let mut depth = self.depth.as_ref().map(|_| vec![0.0f32; width * height]);
        let taps = (s.floor() as usize).max(1);
        for y in 0..height {
            for x in 0..width {
                let (sx, sy) = (to_src(x as f64, ox), to_src(y as f64, oy));
                let mut acc = [0.0f64; 3];
                for ty in 0..taps {
                    for tx in 0..taps {
                        let px = sx + (tx as f64 + 0.5) / taps as f64 * s - s / 2.0;
                        let py = sy + (ty as f64 + 0.5) / taps as f64 * s - s / 2.0;
                        let c = self.bilinear(px, py);
                        for ch in 0..3 {
                            acc[ch] += c[ch];
                        }
                    }
                }
                for ch in 0..3 {
                    rgb[(y * width + x) * 3 + ch] = (acc[ch] / (taps * taps) as f64) as f32;
                }
                if let (Some(out), Some(src)) = (depth.as_mut(), self.depth.as_ref()) {
                    let xi = (sx.round().max(0.0) as usize).min(self.width - 1);
                    let yi = (sy.round().max(0.0) as usize).min(self.height - 1);
                    out[y * width + x] = src[yi * self.width + xi];
                }
            }
        }
        let [fx, fy, cx, cy] = self.k;
        View {
            width,
            height,
            rgb,
            depth,
            k: [
                fx / s,
                fy / s,
                scale_coord(cx as f32, s as f32) as f64 - ox,
                scale_coord(cy as f32, s as f32) as f64 - oy,
            ],
            pose: self.pose,
        }
    }

    fn bilinear(&self, x: f64, y: f64) -> [f64; 3] {
        let x = x.clamp(0.0, (self.width - 1) as f64);
        let y = y.clamp(0.0, (self.height - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let px = |xx: usize, yy: usize, c: usize| self.rgb[(yy * self.width + xx) * 3 + c] as f64;
        let mut o = [0.0; 3];
        for (c, oc) in o.iter_mut().enumerate() {
            *oc = (1.0 - fx) * (1.0 - fy) * px(x0, y0, c)
                + fx * (1.0 - fy) * px(x1, y0, c)
                + (1.0 - fx) * fy * px(x0, y1, c)
                + fx * fy * px(x1, y1, c);
        }
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_keeps_the_pixel_centre_rule() {
        // A 640x480 view fitted to 160x128: s = 4 (width-limited: 480/128 = 3.75
        // is smaller, so s = 3.75 and the width is cropped).
        let v = View {
            width: 640,
            height: 480,
            rgb: vec![0.5; 640 * 480 * 3],
            depth: Some(vec![2.0; 640 * 480]),
            k: [500.0, 500.0, 319.5, 239.5],
            pose: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
        };
        let f = v.fit(160, 128);
        let s = 3.75;
        assert!((f.k[0] - 500.0 / s).abs() < 1e-9);
        // The principal point at the centre stays at the centre.
        assert!(
            (f.k[2] - 79.5).abs() < 0.5 && (f.k[3] - 63.5).abs() < 1e-9,
            "{:?}",
            f.k
        );
        assert!(f.depth.unwrap().iter().all(|&d| d == 2.0));
        assert!(f.rgb.iter().all(|&c| (c - 0.5).abs() < 1e-6));
    }
}

#[cfg(test)]
mod header_tests {
    use super::*;
    use crate::io::*;

    fn frame(image: &str, depth: Option<&str>) -> FrameEntry {
        FrameEntry {
            image: image.into(),
            depth: depth.map(Into::into),
            depth_scale: 0.001,
            depth_invalid: None,
            depth_k: None,
            depth_from_disparity: None,
            depth_range: None,
            k: [10.0, 10.0, 8.0, 4.0],
            pose: [[0.0; 4]; 4],
        }
    }

    /// Header checks at import: the right size and kind pass; another size, an
    /// 8-bit depth map and a PNG cut short fail, naming the file.
    #[test]
    fn frame_files_are_checked_from_their_headers() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let rgb = image::RgbImage::from_pixel(16, 8, image::Rgb([10, 20, 30]));
        rgb.save(d.join("a.png")).unwrap();
        image::RgbImage::new(8, 8)
            .save(d.join("small.png"))
            .unwrap();
        image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(16, 8, image::Luma([1000u16]))
            .save(d.join("depth.png"))
            .unwrap();
        image::GrayImage::new(16, 8)
            .save(d.join("depth8.png"))
            .unwrap();
        let bytes = fs::read(d.join("a.png")).unwrap();
        fs::write(d.join("cut.png"), &bytes[..bytes.len() - 20]).unwrap();
        let check = |f: FrameEntry| check_frame_files(&f, d, (16, 8));
        check(frame("a.png", Some("depth.png"))).unwrap();
        for (f, name) in [
            (frame("small.png", None), "small.png"),
            (frame("a.png", Some("depth8.png")), "depth8.png"),
            (frame("cut.png", None), "cut.png"),
        ] {
            let err = format!("{:#}", check(f).unwrap_err());
            assert!(err.contains(name), "{err}");
        }
    }
}
