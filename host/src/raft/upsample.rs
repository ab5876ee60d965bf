//! RAFT's flow upsampling to full resolution: bilinear (`upflow8`, the flow
//! initialisation) and convex, with the mask the update block predicts.

use anyhow::Result;
use candle_core::Tensor;

/// RAFT's `upflow8`: `8 * interpolate(flow, 8x, bilinear, align_corners=True)`.
pub(super) fn upflow8(flow: &[f32], w: usize, h: usize) -> Vec<f32> {
    let (ow, oh) = (8 * w, 8 * h);
    let coord = |o: usize, out: usize, inp: usize| -> (usize, usize, f32) {
        let s = if out > 1 {
            o as f32 * (inp - 1) as f32 / (out - 1) as f32
        } else {
            0.0
        };
        let i0 = (s.floor() as usize).min(inp - 1);
        let i1 = (i0 + 1).min(inp - 1);
        (i0, i1, s - i0 as f32)
    };
    let mut up = vec![0.0f32; 2 * ow * oh];
    for c in 0..2 {
        let plane = &flow[c * w * h..(c + 1) * w * h];
        for oy in 0..oh {
            let (y0, y1, fy) = coord(oy, oh, h);
            for ox in 0..ow {
                let (x0, x1, fx) = coord(ox, ow, w);
                let top = plane[y0 * w + x0] * (1.0 - fx) + plane[y0 * w + x1] * fx;
                let bottom = plane[y1 * w + x0] * (1.0 - fx) + plane[y1 * w + x1] * fx;
                up[c * ow * oh + oy * ow + ox] = 8.0 * (top * (1.0 - fy) + bottom * fy);
            }
        }
    }
    up
}

/// RAFT's `upsample_flow`: each output pixel a softmax-weighted (over 9) convex
/// combination of `8 * flow` in the 3x3 neighbourhood (zeros outside).
pub(super) fn convex_upsample(flow: &[f32], mask: &Tensor, w: usize, h: usize) -> Result<Vec<f32>> {
    let mask = mask.flatten_all()?.to_vec1::<f32>()?; // [9, 8, 8, h, w]
    let n = w * h;
    let (ow, oh) = (8 * w, 8 * h);
    let mut up = vec![0.0f32; 2 * ow * oh];
    for y in 0..h {
        for x in 0..w {
            for sy in 0..8 {
                for sx in 0..8 {
                    let at = |k: usize| mask[((k * 8 + sy) * 8 + sx) * n + y * w + x];
                    let peak = (0..9).map(at).fold(f32::NEG_INFINITY, f32::max);
                    let weights: Vec<f32> = (0..9).map(|k| (at(k) - peak).exp()).collect();
                    let total: f32 = weights.iter().sum();
                    for c in 0..2 {
                        let mut v = 0.0f32;
                        for (k, wk) in weights.iter().enumerate() {
                            let (nx, ny) =
                                (x as i64 + k as i64 % 3 - 1, y as i64 + k as i64 / 3 - 1);
                            if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
                                v += wk / total * 8.0 * flow[c * n + ny as usize * w + nx as usize];
                            }
                        }
                        up[c * ow * oh + (8 * y + sy) * ow + 8 * x + sx] = v;
                    }
                }
            }
        }
    }
    Ok(up)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// `upflow8`: 8x the flow, corners kept (align_corners=True), linear between.
    #[test]
    fn upflow8_is_align_corners_bilinear() {
        let (w, h) = (2usize, 2usize);
        let flow = [0.0, 1.0, 2.0, 3.0, 5.0, 5.0, 5.0, 5.0];
        let up = upflow8(&flow, w, h);
        let (ow, oh) = (16usize, 16usize);
        assert_eq!(up[0], 0.0);
        assert_eq!(up[ow - 1], 8.0);
        assert_eq!(up[(oh - 1) * ow], 16.0);
        assert_eq!(up[ow * oh - 1], 24.0);
        let mid = up[5 * ow + 10];
        let expect = 8.0 * (10.0 / 15.0 + 2.0 * 5.0 / 15.0);
        assert!((mid - expect).abs() < 1e-5, "{mid} {expect}");
        assert!(up[ow * oh..].iter().all(|&v| v == 40.0));
    }

    /// With a zero mask the convex upsampling is 8x the 3x3 mean (zeros outside).
    #[test]
    fn convex_upsampling_with_uniform_mask() {
        let (w, h) = (3usize, 3usize);
        let flow: Vec<f32> = (0..2 * w * h).map(|i| i as f32).collect();
        let mask = Tensor::zeros((1, 576, h, w), candle_core::DType::F32, &Device::Cpu).unwrap();
        let up = convex_upsample(&flow, &mask, w, h).unwrap();
        let ow = 8 * w;
        // Centre cell (1, 1) of the x plane: mean of 0..9 = 4.
        assert!((up[8 * ow + 8] - 8.0 * 4.0).abs() < 1e-4);
        // Corner cell (0, 0): 4 of its 9 neighbours inside (0, 1, 3, 4) / 9.
        assert!((up[0] - 8.0 * 8.0 / 9.0).abs() < 1e-4);
    }

    /// The mask's layout `[9, 8, 8, h, w]` (neighbour k, sub-row, sub-column): a
    /// one-hot weight on neighbour k of one sub-pixel takes exactly that
    /// neighbour's flow there.
    #[test]
    fn convex_upsampling_mask_layout() {
        let (w, h) = (3usize, 3usize);
        let n = w * h;
        let flow: Vec<f32> = (0..2 * n).map(|i| i as f32).collect();
        let mut mask = vec![0.0f32; 576 * n];
        let (k, sy, sx) = (5usize, 2usize, 6usize); // k = 5: the right neighbour
        mask[((k * 8 + sy) * 8 + sx) * n + w + 1] = 100.0; // cell (1, 1)
        let mask = Tensor::from_vec(mask, (1, 576, h, w), &Device::Cpu).unwrap();
        let up = convex_upsample(&flow, &mask, w, h).unwrap();
        let ow = 8 * w;
        // Cell (1, 1) sub-pixel (2, 6) = output (10, 14): 8 x flow of cell (1, 2).
        assert!(
            (up[10 * ow + 14] - 8.0 * 5.0).abs() < 1e-3,
            "{}",
            up[10 * ow + 14]
        );
        // The transposed sub-pixel (6, 2) stays the uniform mean, 8 x 4.
        assert!((up[14 * ow + 10] - 8.0 * 4.0).abs() < 1e-3);
    }
}
