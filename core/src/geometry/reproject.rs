//! Reprojection of a whole depth map into a source view.

use super::{Intrinsics, SourceView};
use crate::error::{check_len, Error};
use crate::kernel::Kernel;
use wide::f32x8;

/// Smallest camera-frame `z` (metres) at which a point counts as in front of a
/// camera.
pub const MIN_Z: f32 = 1e-6;

/// Projects every pixel of the `w` x `h` reference depth map `depth` (row-major,
/// metres) into `view`: `p_k ~ K_k (R K_ref^-1 d p + t)`.
///
/// Writes the source pixel coordinates interleaved `(x, y)` into `out_xy`
/// (`2 * w * h` values) and `1` into `out_front` for pixels whose depth is finite
/// and positive and whose point lies in front of the source camera (`z > MIN_Z`)
/// with finite coordinates; other pixels get `0` and coordinates `(0, 0)`.
/// Returns the number of pixels in front.
///
/// Both kernels evaluate the same expression in the same order without fused
/// multiply-adds, so they agree bit for bit.
pub fn reproject(
    kernel: Kernel,
    depth: &[f32],
    w: usize,
    h: usize,
    k_ref: &Intrinsics,
    view: &SourceView,
    out_xy: &mut [f32],
    out_front: &mut [u8],
) -> Result<usize, Error> {
    let (n, n2) = super::map_len(w, h)?;
    check_len("depth", depth, n)?;
    check_len("out_xy", out_xy, n2)?;
    check_len("out_front", out_front, n)?;
    k_ref.validate(0)?;
    view.k.validate(1)?;
    if view
        .rel
        .r
        .iter()
        .flatten()
        .chain(view.rel.t.iter())
        .any(|v| !v.is_finite())
    {
        return Err(Error::BadPose {
            view: 1,
            what: "non-finite relative pose",
        });
    }
    let mut count = 0;
    for y in 0..h {
        let row = y * w..(y + 1) * w;
        let d = &depth[row.clone()];
        let xy = &mut out_xy[2 * row.start..2 * row.end];
        let front = &mut out_front[row];
        count += match kernel {
            Kernel::Scalar => row_scalar(y, d, k_ref, view, xy, front),
            Kernel::Simd | Kernel::SimdDot(_) => row_simd(y, d, k_ref, view, xy, front),
        };
    }
    Ok(count)
}

#[inline]
fn store(u: f32, v: f32, d: f32, z: f32, xy: &mut [f32], front: &mut u8) -> usize {
    let ok = d.is_finite() && d > 0.0 && z > super::MIN_Z && u.is_finite() && v.is_finite();
    if ok {
        xy[0] = u;
        xy[1] = v;
        *front = 1;
        1
    } else {
        xy[0] = 0.0;
        xy[1] = 0.0;
        *front = 0;
        0
    }
}

fn row_scalar(
    y: usize,
    d: &[f32],
    k: &Intrinsics,
    view: &SourceView,
    xy: &mut [f32],
    front: &mut [u8],
) -> usize {
    row_scalar_from(y, 0, d, k, view, xy, front)
}

fn row_simd(
    y: usize,
    d: &[f32],
    k: &Intrinsics,
    view: &SourceView,
    xy: &mut [f32],
    front: &mut [u8],
) -> usize {
    let r = &view.rel.r;
    let t = &view.rel.t;
    let kk = &view.k;
    let s = f32x8::splat;
    let ry = s((y as f32 - k.cy) / k.fy);
    let (cx, fx) = (s(k.cx), s(k.fx));
    let (d_chunks, d_tail) = d.as_chunks::<8>();
    let mut count = 0;
    for (c, dc) in d_chunks.iter().enumerate() {
        let x0 = (c * 8) as f32;
        let xs = f32x8::new([
            x0,
            x0 + 1.0,
            x0 + 2.0,
            x0 + 3.0,
            x0 + 4.0,
            x0 + 5.0,
            x0 + 6.0,
            x0 + 7.0,
        ]);
        let dp = f32x8::new(*dc);
        let rx = (xs - cx) / fx;
        let (px, py, pz) = (rx * dp, ry * dp, dp);
        let qx = s(r[0][0]) * px + s(r[0][1]) * py + s(r[0][2]) * pz + s(t[0]);
        let qy = s(r[1][0]) * px + s(r[1][1]) * py + s(r[1][2]) * pz + s(t[1]);
        let qz = s(r[2][0]) * px + s(r[2][1]) * py + s(r[2][2]) * pz + s(t[2]);
        let u = (s(kk.fx) * (qx / qz) + s(kk.cx)).to_array();
        let v = (s(kk.fy) * (qy / qz) + s(kk.cy)).to_array();
        let z = qz.to_array();
        let base = c * 8;
        for i in 0..8 {
            count += store(
                u[i],
                v[i],
                dc[i],
                z[i],
                &mut xy[2 * (base + i)..],
                &mut front[base + i],
            );
        }
    }
    let done = d_chunks.len() * 8;
    count
        + row_scalar_from(
            y,
            done,
            d_tail,
            k,
            view,
            &mut xy[2 * done..],
            &mut front[done..],
        )
}

/// The scalar row kernel for the pixels `x0..` of a row (the SIMD kernel's tail).
fn row_scalar_from(
    y: usize,
    x0: usize,
    d: &[f32],
    k: &Intrinsics,
    view: &SourceView,
    xy: &mut [f32],
    front: &mut [u8],
) -> usize {
    let mut count = 0;
    let r = &view.rel.r;
    let t = &view.rel.t;
    let kk = &view.k;
    let ry = (y as f32 - k.cy) / k.fy;
    for (i, ((&dp, xy), f)) in d
        .iter()
        .zip(xy.chunks_exact_mut(2))
        .zip(front.iter_mut())
        .enumerate()
    {
        let rx = ((x0 + i) as f32 - k.cx) / k.fx;
        let (px, py, pz) = (rx * dp, ry * dp, dp);
        let qx = r[0][0] * px + r[0][1] * py + r[0][2] * pz + t[0];
        let qy = r[1][0] * px + r[1][1] * py + r[1][2] * pz + t[1];
        let qz = r[2][0] * px + r[2][1] * py + r[2][2] * pz + t[2];
        let u = kk.fx * (qx / qz) + kk.cx;
        let v = kk.fy * (qy / qz) + kk.cy;
        count += store(u, v, dp, qz, xy, f);
    }
    count
}
