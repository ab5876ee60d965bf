//! The three precisions behind one interface: the pipeline in [`super`] is written
//! once over [`Backend`]; `Float<f32>`, `Float<f16>` and [`Q8`] supply the storage
//! types and the kernels.

use super::layer::{as_f32, tensor_name, LayerRef};
use super::taps::TapData;
use crate::arena::Element;
use crate::corr::{
    fuse, sample_scalar, sample_simd, CorrElem, CorrPyramid, Fusion, LookupRescale, Probe, Sampler,
    Scales, CHANNELS, LEVELS,
};
use crate::error::Error;
use crate::kernel::Kernel;
use crate::nn::conv::{conv_float, ConvShape, FloatElem, Part};
use crate::nn::ops;
use crate::nn::quant::Requant;
use crate::spec::Layer;
use crate::weights::{Precision, TensorElem, WeightsFile};
use core::marker::PhantomData;
use half::f16;

/// Per-tensor quantities a q8 run reads from the weights file once.
#[derive(Clone, Copy, Debug, Default)]
pub struct QParams {
    /// Lookup values of the flow stage (`act.flow.corr`).
    pub flow_corr: f32,
    /// Flow as a convolution input (`act.flow.flow`).
    pub flow_flow: f32,
    /// Fused lookup of the depth stage (`act.depth.corr`).
    pub depth_corr: f32,
    /// Log-depth input of the depth encoder (`act.depth.logd`).
    pub depth_logd: f32,
    /// Upsampled log-depth input of each upsampling stage (`act.up.sN.logd`).
    pub up_logd: [f32; 3],
    /// Pyramid level scales (`corr.scale`) and build requantization (`corr.requant`).
    pub corr_scale: [f32; LEVELS],
    /// See `corr_scale`.
    pub corr_rq: [Requant; LEVELS],
    /// The integer lookups' rescales to `flow_corr` and `depth_corr`.
    pub flow_lookup: LookupRescale,
    /// See `flow_lookup`.
    pub depth_lookup: LookupRescale,
    /// int8 -> Q3.12 for the initial hidden states (`cnet.hidden`, `flow.hidden`).
    pub hidden_rq: [Requant; 2],
}

impl QParams {
    /// The int8 scale of the tensor `which` converts to.
    pub fn scale(&self, which: Quant) -> f32 {
        match which {
            Quant::FlowCorr => self.flow_corr,
            Quant::Flow => self.flow_flow,
            Quant::DepthCorr => self.depth_corr,
            Quant::DepthLogd => self.depth_logd,
            Quant::UpLogd(i) => self.up_logd[i.min(2)],
        }
    }
}

/// Reads the q8 parameters of a file.
pub fn read_qparams(f: &WeightsFile<'_>) -> Result<QParams, Error> {
    let sc = |name: &str, label: &'static str| f.scale(name, label);
    let rq = |name: &str, label: &'static str, n: usize| -> Result<&[Requant], Error> {
        let v = f.typed::<i32>(name, label, 2 * n)?;
        let r = Requant::slice(v);
        if r.iter().any(|r| !r.is_valid()) {
            return Err(Error::BadWeights {
                tensor: label,
                what: "requantization multiplier or shift out of range",
            });
        }
        Ok(r)
    };
    let mut q = QParams {
        flow_corr: sc("act.flow.corr", "act.flow.corr")?,
        flow_flow: sc("act.flow.flow", "act.flow.flow")?,
        depth_corr: sc("act.depth.corr", "act.depth.corr")?,
        depth_logd: sc("act.depth.logd", "act.depth.logd")?,
        up_logd: [
            sc("act.up.s1.logd", "act.up.s1.logd")?,
            sc("act.up.s2.logd", "act.up.s2.logd")?,
            sc("act.up.s3.logd", "act.up.s3.logd")?,
        ],
        ..QParams::default()
    };
    let cs = f.typed::<f32>("corr.scale", "corr.scale", LEVELS)?;
    for (d, s) in q.corr_scale.iter_mut().zip(cs) {
        if !(s.is_finite() && *s > 0.0) {
            return Err(Error::BadWeights {
                tensor: "corr.scale",
                what: "pyramid scales must be finite and > 0",
            });
        }
        *d = *s;
    }
    q.corr_rq
        .copy_from_slice(rq("corr.requant", "corr.requant", LEVELS)?);
    q.flow_lookup = LookupRescale::new(q.corr_scale, q.flow_corr, "act.flow.corr")?;
    q.depth_lookup = LookupRescale::new(q.corr_scale, q.depth_corr, "act.depth.corr")?;
    q.hidden_rq[0] = rq("cnet.hidden.requant", "cnet.hidden.requant", 1)?[0];
    q.hidden_rq[1] = rq("flow.hidden.requant", "flow.hidden.requant", 1)?[0];
    Ok(q)
}

/// Which of the q8 per-tensor input scales a float -> activation conversion uses.
#[derive(Clone, Copy, Debug)]
pub enum Quant {
    /// Flow lookup values.
    FlowCorr,
    /// Flow.
    Flow,
    /// Depth lookup values.
    DepthCorr,
    /// Log-depth into the depth encoder.
    DepthLogd,
    /// Log-depth into upsampling stage `i` (0-based).
    UpLogd(usize),
}

/// One precision: storage types and kernels.
pub trait Backend {
    /// Activation storage.
    type A: Element + Default + Copy;
    /// GRU hidden state and gate storage.
    type H: Element + Copy;
    /// Pyramid storage.
    type C: CorrElem;
    /// The precision.
    const P: Precision;

    /// Checks that layer `l` has its tensors in `f` and returns their views.
    fn load<'w>(f: &WeightsFile<'w>, l: &Layer) -> Result<LayerRef<'w>, Error>;

    /// Convolution to activations (ReLU optional).
    fn conv(
        k: Kernel,
        l: &LayerRef<'_>,
        s: &ConvShape,
        parts: &[Part<'_, Self::A>],
        relu: bool,
        out: &mut [Self::A],
        col: &mut [u8],
    ) -> Result<(), Error>;

    /// Convolution to GRU pre-activations.
    fn conv_gate(
        k: Kernel,
        l: &LayerRef<'_>,
        s: &ConvShape,
        parts: &[Part<'_, Self::A>],
        out: &mut [Self::H],
        col: &mut [u8],
    ) -> Result<(), Error>;

    /// Convolution head to f32, added to `out`.
    fn conv_add_f32(
        k: Kernel,
        l: &LayerRef<'_>,
        s: &ConvShape,
        parts: &[Part<'_, Self::A>],
        out: &mut [f32],
        col: &mut [u8],
    ) -> Result<(), Error>;

    /// Residual output `y = relu(x + y)`; `l` is the block's `conv2`.
    fn residual(l: &LayerRef<'_>, x: &[Self::A], y: &mut [Self::A]) -> Result<(), Error>;

    /// Instance normalisation in place of layer `l`'s output `x` (`n` pixels of
    /// `c` channels, HWC; [`crate::nn::norm`]).
    fn instance_norm(l: &LayerRef<'_>, n: usize, c: usize, x: &mut [Self::A]) -> Result<(), Error>;

    /// An f32 value as an activation (q8: quantized with the scale `q`).
    fn from_f32(q: &QParams, which: Quant, v: f32) -> Self::A;

    /// An image byte as the network's input `2 u / 255 - 1` (q8: `u - 128`, scale
    /// `1 / 127.5`; the stem's bias absorbs the half-step offset).
    fn pixel(u: u8) -> Self::A;

    /// `relu` of an activation.
    fn relu(a: Self::A) -> Self::A;

    /// The initial hidden state `tanh(x)` of an activation `x` of the context
    /// conv `which` (0 = `cnet.out`, 1 = `flow.ctx`), and its activation copy.
    fn tanh_init(q: &QParams, which: usize, x: Self::A) -> (Self::H, Self::A);

    /// The hidden state as a convolution input.
    fn hidden_act(h: Self::H) -> Self::A;

    /// GRU gates: `z`, `r` pre-activations to gates in place, `rh = r h`.
    fn gates(
        h: &[Self::H],
        z: &mut [Self::H],
        r: &mut [Self::H],
        rh: &mut [Self::A],
    ) -> Result<(), Error>;

    /// GRU update `h += z (tanh(q) - h)`; `h8` gets the activation copy.
    fn update(
        h: &mut [Self::H],
        z: &[Self::H],
        q: &[Self::H],
        h8: &mut [Self::A],
    ) -> Result<(), Error>;

    /// Bilinear 2x upsampling of activations.
    fn up2(h: usize, w: usize, c: usize, src: &[Self::A], dst: &mut [Self::A])
        -> Result<(), Error>;

    /// Builds one pyramid; `scratch`, `ref32`, `src32` are the plan's build buffers.
    #[allow(clippy::too_many_arguments)]
    fn build(
        k: Kernel,
        q: &QParams,
        pyr: &mut CorrPyramid<'_, Self::C>,
        ref_feat: &[Self::A],
        src_feat: &[Self::A],
        scratch: &mut [u8],
        ref32: &mut [u8],
        src32: &mut [u8],
    ) -> Result<(), Error>;

    /// One reference pixel `p`'s lookup in the views in front of it (`probes`),
    /// fused by the mean over them, as the input activations of the lookup's
    /// convolution (`which`: the flow or the depth lookup's scale). Float: the
    /// scalar or SIMD float sampler ([`crate::corr::fuse`]), then each value
    /// converted. q8 overrides it with the integer lookup.
    fn lookup(
        k: Kernel,
        q: &QParams,
        which: Quant,
        probes: &[Probe<'_, '_, Self::C>],
        p: usize,
        out: &mut [Self::A; CHANNELS],
    ) {
        let sampler: Sampler<Self::C> = match k {
            Kernel::Scalar => sample_scalar,
            Kernel::Simd | Kernel::SimdDot(_) => sample_simd,
        };
        let mut values = [0.0f32; CHANNELS];
        fuse(sampler, probes, Fusion::Mean, p, &mut values);
        for (o, &v) in out.iter_mut().zip(&values) {
            *o = Self::from_f32(q, which, v);
        }
    }

    /// A tap view of activations with the layer's output scale.
    fn tap_act<'t>(a: &'t [Self::A], scale: f32) -> TapData<'t>;

    /// A tap view of hidden states.
    fn tap_hidden(h: &[Self::H]) -> TapData<'_>;
}

/// Views a byte region as `T` (the plan's regions are aligned and sized for it).
pub(crate) fn typed_mut<T: Element>(b: &mut [u8]) -> Result<&mut [T], Error> {
    let n = b.len() / core::mem::size_of::<T>();
    crate::arena::cast_mut::<T>(b, n)
}

/// f32 or f16 storage throughout.
pub struct Float<E>(PhantomData<E>);

/// Float element types the float backend runs on.
pub trait FloatSel: FloatElem + CorrElem + TensorElem + Default {
    /// Weight and bias views of a layer.
    fn wb<'w>(l: &LayerRef<'w>) -> (&'w [Self], &'w [Self]);
    /// The precision.
    const P: Precision;
    /// A tap view.
    fn tap(a: &[Self]) -> TapData<'_>;
}

impl FloatSel for f32 {
    fn wb<'w>(l: &LayerRef<'w>) -> (&'w [f32], &'w [f32]) {
        (l.w32, l.b32)
    }
    const P: Precision = Precision::F32;
    fn tap(a: &[f32]) -> TapData<'_> {
        TapData::F32(a)
    }
}

impl FloatSel for f16 {
    fn wb<'w>(l: &LayerRef<'w>) -> (&'w [f16], &'w [f16]) {
        (l.w16, l.b16)
    }
    const P: Precision = Precision::F16;
    fn tap(a: &[f16]) -> TapData<'_> {
        TapData::F16(a)
    }
}

impl<E: FloatSel> Backend for Float<E> {
    type A = E;
    type H = E;
    type C = E;
    const P: Precision = E::P;

    fn load<'w>(f: &WeightsFile<'w>, l: &Layer) -> Result<LayerRef<'w>, Error> {
        let mut r = LayerRef::new(l);
        let wlen = l.cout * l.kh * l.kw * l.cin;
        let w = f.typed::<E>(&tensor_name(l.name, ".weight"), l.name, wlen)?;
        let b = f.typed::<E>(&tensor_name(l.name, ".bias"), l.name, l.cout)?;
        if w.iter().chain(b).any(|v| !v.to_f32().is_finite()) {
            return Err(Error::BadWeights {
                tensor: l.name,
                what: "weights contain a non-finite value",
            });
        }
        // SAFETY-free dispatch: exactly one of the two pairs is filled.
        match E::P {
            Precision::F32 => {
                r.w32 = f.typed::<f32>(&tensor_name(l.name, ".weight"), l.name, wlen)?;
                r.b32 = f.typed::<f32>(&tensor_name(l.name, ".bias"), l.name, l.cout)?;
            }
            _ => {
                r.w16 = f.typed::<f16>(&tensor_name(l.name, ".weight"), l.name, wlen)?;
                r.b16 = f.typed::<f16>(&tensor_name(l.name, ".bias"), l.name, l.cout)?;
            }
        }
        Ok(r)
    }

    fn conv(
        k: Kernel,
        l: &LayerRef<'_>,
        s: &ConvShape,
        parts: &[Part<'_, E>],
        relu: bool,
        out: &mut [E],
        col: &mut [u8],
    ) -> Result<(), Error> {
        let (w, b) = E::wb(l);
        conv_float(k, s, parts, w, b, relu, out, typed_mut::<f32>(col)?)
    }

    fn conv_gate(
        k: Kernel,
        l: &LayerRef<'_>,
        s: &ConvShape,
        parts: &[Part<'_, E>],
        out: &mut [E],
        col: &mut [u8],
    ) -> Result<(), Error> {
        Self::conv(k, l, s, parts, false, out, col)
    }

    fn conv_add_f32(
        k: Kernel,
        l: &LayerRef<'_>,
        s: &ConvShape,
        parts: &[Part<'_, E>],
        out: &mut [f32],
        col: &mut [u8],
    ) -> Result<(), Error> {
        let (w, b) = E::wb(l);
        // The heads have 1 or 2 output channels: a small f32 staging per row.
        let (oh, ow) = (s.out_h(), s.out_w());
        if out.len() != oh * ow * s.cout {
            return Err(Error::BufferSize {
                buffer: "head output",
                expected: oh * ow * s.cout,
                got: out.len(),
            });
        }
        let col = typed_mut::<f32>(col)?;
        crate::nn::conv::conv_float_add(k, s, parts, w, b, out, col)
    }

    fn residual(_: &LayerRef<'_>, x: &[E], y: &mut [E]) -> Result<(), Error> {
        ops::add_relu_float(x, y)
    }

    fn instance_norm(_: &LayerRef<'_>, n: usize, c: usize, x: &mut [E]) -> Result<(), Error> {
        crate::nn::norm::instance_norm_float(n, c, x)
    }

    fn from_f32(_: &QParams, _: Quant, v: f32) -> E {
        E::from_f32(v)
    }

    fn pixel(u: u8) -> E {
        E::from_f32(u as f32 / 255.0 * 2.0 - 1.0)
    }

    fn relu(a: E) -> E {
        E::from_f32(a.to_f32().max(0.0))
    }

    fn tanh_init(_: &QParams, _: usize, x: E) -> (E, E) {
        let h = E::from_f32(libm::tanhf(x.to_f32()));
        (h, h)
    }

    fn hidden_act(h: E) -> E {
        h
    }

    fn gates(h: &[E], z: &mut [E], r: &mut [E], rh: &mut [E]) -> Result<(), Error> {
        ops::gru_gates_float(h, z, r, rh)
    }

    fn update(h: &mut [E], z: &[E], q: &[E], h8: &mut [E]) -> Result<(), Error> {
        ops::gru_update_float(h, z, q)?;
        h8.copy_from_slice(h);
        Ok(())
    }

    fn up2(h: usize, w: usize, c: usize, src: &[E], dst: &mut [E]) -> Result<(), Error> {
        ops::up2_float(h, w, c, src, dst)
    }

    fn build(
        k: Kernel,
        _: &QParams,
        pyr: &mut CorrPyramid<'_, E>,
        ref_feat: &[E],
        src_feat: &[E],
        scratch: &mut [u8],
        ref32: &mut [u8],
        src32: &mut [u8],
    ) -> Result<(), Error> {
        let scratch = typed_mut::<f32>(scratch)?;
        if E::P == Precision::F32 {
            let r = as_f32(ref_feat);
            let s = as_f32(src_feat);
            pyr.build(r, s, Scales::Measure, k, scratch)
        } else {
            let n = ref_feat.len();
            let r = &mut typed_mut::<f32>(ref32)?[..n];
            let s = &mut typed_mut::<f32>(src32)?[..n];
            E::widen(ref_feat, r);
            E::widen(src_feat, s);
            pyr.build(r, s, Scales::Measure, k, scratch)
        }
    }

    fn tap_act<'t>(a: &'t [E], _: f32) -> TapData<'t> {
        E::tap(a)
    }

    fn tap_hidden(h: &[E]) -> TapData<'_> {
        E::tap(h)
    }
}

/// int8 activations, int16 GRU state.
pub struct Q8;
