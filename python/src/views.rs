//! Fitting the caller's images to the network's input size, as the command
//! line does (`View::fit`: scale to cover, centre-crop, intrinsics adjusted).

use crate::arrays::Image;
use corrdepth_core::spec::Spec;
use corrdepth_host::corenet::to_rgb8;
use corrdepth_host::io::View;
use std::borrow::Cow;

/// An image at the spec's size (RGB8 HWC) and its intrinsics `[fx, fy, cx, cy]`.
pub type Fitted<'a> = (Cow<'a, [u8]>, [f64; 4]);

/// `image` seen with intrinsics `k`, fitted to `spec`'s input size. An image
/// already at that size is passed on as it is (borrowed from NumPy when
/// C-contiguous): fitting it would give the same bytes.
pub fn fit<'a>(image: &'a Image<'_>, k: [f64; 4], spec: &Spec) -> Fitted<'a> {
    let (width, height) = (spec.width as usize, spec.height as usize);
    if image.size() == (width, height) {
        return (image.pixels(), k);
    }
    let view = fitted_view(image, k, width, height);
    (Cow::Owned(to_rgb8(&view.rgb)), view.k)
}

/// `image` with intrinsics `k` as the loaders' [`View`] (RGB in `[0, 1]`),
/// fitted to `width x height`.
pub fn fitted_view(image: &Image<'_>, k: [f64; 4], width: usize, height: usize) -> View {
    let (w, h) = image.size();
    let view = View {
        width: w,
        height: h,
        rgb: image.pixels().iter().map(|&v| v as f32 / 255.0).collect(),
        depth: None,
        k,
        pose: [[0.0; 4]; 4],
    };
    view.fit(width, height)
}
