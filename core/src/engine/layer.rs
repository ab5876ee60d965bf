//! The weights of one layer as the kernels read them ([`LayerRef`]; the engine
//! finds a layer by name with `Engine::layer`).

use crate::nn::conv::{ConvShape, FloatElem};
use crate::spec::{Layer, Output};
use half::f16;

/// Weight views of one layer (only the precision's fields are filled).
#[derive(Clone, Copy, Debug)]
pub struct LayerRef<'w> {
    /// Layer name.
    pub name: &'static str,
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel height.
    pub kh: usize,
    /// Kernel width.
    pub kw: usize,
    /// Stride.
    pub stride: usize,
    /// How the q8 output is stored (the spec's layer table).
    pub output: Output,
    pub(crate) w32: &'w [f32],
    pub(crate) b32: &'w [f32],
    pub(crate) w16: &'w [f16],
    pub(crate) b16: &'w [f16],
    pub(crate) w8: &'w [i8],
    pub(crate) bi: &'w [i32],
    pub(crate) rq: &'w [crate::nn::Requant],
    pub(crate) scale: &'w [f32],
    pub(crate) out_scale: f32,
    pub(crate) add: [i32; 2],
    pub(crate) add_scale: f32,
    /// q8 instance normalisation ([`crate::nn::norm::instance_norm_q8`]): the
    /// output rescale and per channel the epsilon term as (low, high) 32 bits;
    /// then the output's scale.
    pub(crate) norm: Option<(crate::nn::Requant, &'w [i32])>,
    pub(crate) norm_scale: f32,
}

impl LayerRef<'_> {
    /// A layer with no weights attached yet.
    pub(crate) fn new(l: &Layer) -> Self {
        LayerRef {
            name: l.name,
            cin: l.cin,
            cout: l.cout,
            kh: l.kh,
            kw: l.kw,
            stride: l.stride,
            output: l.output,
            w32: &[],
            b32: &[],
            w16: &[],
            b16: &[],
            w8: &[],
            bi: &[],
            rq: &[],
            scale: &[],
            out_scale: 0.0,
            add: [0; 2],
            add_scale: 0.0,
            norm: None,
            norm_scale: 0.0,
        }
    }

    /// The convolution shape over an `h x w` input.
    pub(crate) fn shape(&self, h: usize, w: usize) -> ConvShape {
        ConvShape {
            h,
            w,
            cin: self.cin,
            cout: self.cout,
            kh: self.kh,
            kw: self.kw,
            stride: self.stride,
        }
    }
}

/// `name + suffix` in a stack string (tensor names are < 48 bytes; a longer one
/// is cut and then not found, which is reported as a missing tensor).
pub(crate) fn tensor_name(name: &str, suffix: &str) -> heapless::String<64> {
    let mut s = heapless::String::new();
    for c in name.chars().chain(suffix.chars()) {
        if s.push(c).is_err() {
            break;
        }
    }
    s
}

/// `&[E]` as `&[f32]` when `E` is f32 (empty otherwise).
pub(crate) fn as_f32<E: FloatElem>(v: &[E]) -> &[f32] {
    crate::nn::conv::as_f32(v).unwrap_or(&[])
}
