//! The weights of one layer as the kernels read them ([`LayerRef`]), and the
//! engine's layers looked up by name ([`Layers`]).

use crate::error::Error;
use crate::nn::conv::{ConvShape, FloatElem};
use crate::spec::{Layer, Output, MAX_LAYERS};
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

/// The layers of a spec in execution order, found by name.
pub struct Layers<'w> {
    list: heapless::Vec<LayerRef<'w>, MAX_LAYERS>,
}

impl<'w> Layers<'w> {
    /// No layers.
    pub(crate) fn new() -> Self {
        Layers {
            list: heapless::Vec::new(),
        }
    }

    /// Adds a layer (errors past [`MAX_LAYERS`]).
    pub(crate) fn push(&mut self, layer: LayerRef<'w>) -> Result<(), Error> {
        self.list.push(layer).map_err(|_| Error::BadWeights {
            tensor: layer.name,
            what: "more layers than MAX_LAYERS",
        })
    }

    /// The layer called `name`.
    pub fn get(&self, name: &'static str) -> Result<&LayerRef<'w>, Error> {
        self.list
            .iter()
            .find(|l| l.name == name)
            .ok_or(Error::BadWeights {
                tensor: name,
                what: "layer missing",
            })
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
