//! RAFT's correlation: the all-pairs pyramid of one pair ([`Pyramid`]) and its
//! radius-r lookup around the current flow, as `grid_sample` reads it.

use anyhow::{ensure, Result};
use candle_core::{Device, Tensor};

/// The pyramid levels of one pair: level `l` is `[n, h_l, w_l]` row-major.
pub(super) struct Pyramid {
    pub(super) levels: Vec<(Vec<f32>, usize, usize)>,
}

/// RAFT's `CorrBlock`: all-pairs `f1^T f2 / sqrt(D)`, then 3 average poolings.
pub(super) fn pyramid(f1: &Tensor, f2: &Tensor) -> Result<Pyramid> {
    let (_, d, h, w) = f1.dims4()?;
    let n = h * w;
    let a = f1.reshape((d, n))?.t()?;
    let b = f2.reshape((d, n))?;
    let mut level = (a.matmul(&b)? / (d as f64).sqrt())?.reshape((n, 1, h, w))?;
    let mut levels = Vec::new();
    for l in 0..4 {
        let (_, _, hl, wl) = level.dims4()?;
        levels.push((level.flatten_all()?.to_vec1::<f32>()?, hl, wl));
        if l < 3 {
            ensure!(hl >= 2 && wl >= 2, "a pyramid level of {wl}x{hl}");
            level = level
                .narrow(2, 0, hl / 2 * 2)?
                .narrow(3, 0, wl / 2 * 2)?
                .avg_pool2d(2)?;
        }
    }
    Ok(Pyramid { levels })
}

/// `grid_sample(align_corners=True)` of one map at `(x, y)`, zeros outside.
fn sample(map: &[f32], hl: usize, wl: usize, x: f32, y: f32) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let at = |xi: f32, yi: f32| -> f32 {
        if xi < 0.0 || yi < 0.0 || xi > (wl - 1) as f32 || yi > (hl - 1) as f32 {
            0.0
        } else {
            map[yi as usize * wl + xi as usize]
        }
    };
    at(x0, y0) * (1.0 - fx) * (1.0 - fy)
        + at(x0 + 1.0, y0) * fx * (1.0 - fy)
        + at(x0, y0 + 1.0) * (1.0 - fx) * fy
        + at(x0 + 1.0, y0 + 1.0) * fx * fy
}

/// The lookup at `coords0 + flow`: `[1, 4 (2r+1)^2, h, w]` in RAFT's channel order.
pub(super) fn lookup(p: &Pyramid, flow: &[f32], w: usize, h: usize, r: i64) -> Result<Tensor> {
    let n = w * h;
    let side = (2 * r + 1) as usize;
    let per = side * side;
    let channels = p.levels.len() * per;
    let mut out = vec![0.0f32; channels * n];
    for pixel in 0..n {
        let x = (pixel % w) as f32 + flow[pixel];
        let y = (pixel / w) as f32 + flow[n + pixel];
        for (l, (map, hl, wl)) in p.levels.iter().enumerate() {
            let scale = (1u32 << l) as f32;
            let one = &map[pixel * hl * wl..(pixel + 1) * hl * wl];
            let (cx, cy) = (x / scale, y / scale);
            for i in 0..side {
                for j in 0..side {
                    let (dx, dy) = ((i as i64 - r) as f32, (j as i64 - r) as f32);
                    let v = sample(one, *hl, *wl, cx + dx, cy + dy);
                    out[(l * per + i * side + j) * n + pixel] = v;
                }
            }
        }
    }
    Ok(Tensor::from_vec(out, (1, channels, h, w), &Device::Cpu)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `grid_sample(align_corners=True)`: exact at pixel centres, linear between,
    /// zeros outside (so half a pixel outside keeps half the border value).
    #[test]
    fn sampling_is_grid_samples() {
        let map = [1.0, 2.0, 3.0, 4.0]; // 2x2
        assert_eq!(sample(&map, 2, 2, 1.0, 0.0), 2.0);
        assert_eq!(sample(&map, 2, 2, 0.5, 0.5), 2.5);
        assert_eq!(sample(&map, 2, 2, -0.5, 0.0), 0.5);
        assert_eq!(sample(&map, 2, 2, 1.5, 1.0), 2.0);
        assert_eq!(sample(&map, 2, 2, 3.0, 0.0), 0.0);
    }

    /// Window channel `7 i + j` of level `l` samples `(x / 2^l + i - 3, y / 2^l + j - 3)`.
    #[test]
    fn lookup_channel_order_and_level_rule() {
        let (w, h) = (8usize, 8usize);
        // Every pixel's level-0 map is the ramp x + 100 y; level 1 is 4x4 of 2x + 1000 y.
        let ramp = |wl: usize, hl: usize, a: f32, b: f32| -> Vec<f32> {
            (0..w * h)
                .flat_map(|_| (0..hl * wl).map(move |q| a * (q % wl) as f32 + b * (q / wl) as f32))
                .collect()
        };
        let p = Pyramid {
            levels: vec![
                (ramp(8, 8, 1.0, 100.0), 8, 8),
                (ramp(4, 4, 2.0, 1000.0), 4, 4),
                (vec![0.0; w * h * 4], 2, 2),
                (vec![0.0; w * h], 1, 1),
            ],
        };
        let mut flow = vec![0.0f32; 2 * w * h];
        let pixel = 3 * w + 3; // (3, 3)
        flow[pixel] = 0.5; // x = 3.5
        let corr = lookup(&p, &flow, w, h, 3).unwrap();
        let v = corr.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let at = |c: usize| v[c * w * h + pixel];
        // Level 0, i = 4, j = 5: (3.5 + 1, 3 + 2) -> 4.5 + 500.
        assert_eq!(at(4 * 7 + 5), 504.5);
        // Level 1 (c / 2, RAFT's rule): centre (1.75, 1.5); i = 3, j = 4 -> (1.75, 2.5).
        assert_eq!(at(49 + 3 * 7 + 4), 2.0 * 1.75 + 1000.0 * 2.5);
    }
}
