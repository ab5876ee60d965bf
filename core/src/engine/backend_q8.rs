//! The q8 precision's kernels ([`Q8`]): int8 activations and correlation,
//! int16 GRU state, integer convolutions and lookups, float only where the
//! pipeline's geometry needs it.

use super::backend::{typed_mut, Backend, QParams, Quant, Q8};
use super::layer::{tensor_name, LayerRef};
use super::taps::TapData;
use crate::corr::{accumulate_patch, accumulate_scalar, CorrPyramid, Probe, CHANNELS};
use crate::error::Error;
use crate::kernel::Kernel;
use crate::nn::conv::{conv_q8, ConvShape, Part, QOut};
use crate::nn::ops;
use crate::nn::quant::{q15_to_i8, quantize_i8, tanh_q, Requant};
use crate::spec::{Layer, Output};
use crate::weights::{Precision, WeightsFile};

impl Backend for Q8 {
    type A = i8;
    type H = i16;
    type C = i8;
    const P: Precision = Precision::Q8;

    fn load<'w>(f: &WeightsFile<'w>, l: &Layer) -> Result<LayerRef<'w>, Error> {
        let mut r = LayerRef::new(l);
        let wlen = l.cout * l.kh * l.kw * l.cin;
        r.w8 = f.typed::<i8>(&tensor_name(l.name, ".weight"), l.name, wlen)?;
        r.bi = f.typed::<i32>(&tensor_name(l.name, ".bias"), l.name, l.cout)?;
        match l.output {
            Output::Head => {
                r.scale = f.typed::<f32>(&tensor_name(l.name, ".scale"), l.name, l.cout)?;
                if r.scale.iter().any(|v| !v.is_finite()) {
                    return Err(Error::BadWeights {
                        tensor: l.name,
                        what: "head output scales must be finite",
                    });
                }
            }
            _ => {
                let name = tensor_name(l.name, ".requant");
                let rq = f.typed::<i32>(&name, l.name, 2 * l.cout)?;
                r.rq = Requant::slice(rq);
                if r.rq.iter().any(|q| !q.is_valid()) {
                    return Err(Error::BadWeights {
                        tensor: l.name,
                        what: "requantization multiplier or shift out of range",
                    });
                }
                r.out_scale = f.find(&name).map(|t| t.scale).unwrap_or(0.0);
            }
        }
        let name = tensor_name(l.name, ".norm");
        if let Some(info) = f.find(&name) {
            // [cout + 1, 2]: the output rescale, then each channel's epsilon term.
            let v = f.typed::<i32>(&name, l.name, 2 * (l.cout + 1))?;
            let out = Requant { m: v[0], sh: v[1] };
            let too_large = v[2..].chunks_exact(2).any(|e| e[1] as u32 > 1 << 28);
            if !out.is_valid() || too_large {
                return Err(Error::BadWeights {
                    tensor: l.name,
                    what: "instance norm parameters out of range (rescale, or an epsilon term above 2^60)",
                });
            }
            r.norm = Some((out, &v[2..]));
            r.norm_scale = info.scale;
        }
        if l.output == Output::Residual {
            let name = tensor_name(l.name, ".add");
            let add = f.typed::<i32>(&name, l.name, 2)?;
            r.add = [add[0], add[1]];
            r.add_scale = f.find(&name).map(|t| t.scale).unwrap_or(0.0);
        }
        Ok(r)
    }

    fn conv(
        k: Kernel,
        l: &LayerRef<'_>,
        s: &ConvShape,
        parts: &[Part<'_, i8>],
        relu: bool,
        out: &mut [i8],
        col: &mut [u8],
    ) -> Result<(), Error> {
        conv_q8(
            k,
            s,
            parts,
            l.w8,
            l.bi,
            l.rq,
            QOut::I8 { out, relu },
            typed_mut(col)?,
        )
    }

    fn conv_gate(
        k: Kernel,
        l: &LayerRef<'_>,
        s: &ConvShape,
        parts: &[Part<'_, i8>],
        out: &mut [i16],
        col: &mut [u8],
    ) -> Result<(), Error> {
        conv_q8(
            k,
            s,
            parts,
            l.w8,
            l.bi,
            l.rq,
            QOut::I16 { out },
            typed_mut(col)?,
        )
    }

    fn conv_add_f32(
        k: Kernel,
        l: &LayerRef<'_>,
        s: &ConvShape,
        parts: &[Part<'_, i8>],
        out: &mut [f32],
        col: &mut [u8],
    ) -> Result<(), Error> {
        conv_q8(
            k,
            s,
            parts,
            l.w8,
            l.bi,
            &[],
            QOut::F32 {
                out,
                scale: l.scale,
                add: true,
            },
            typed_mut(col)?,
        )
    }

    fn residual(l: &LayerRef<'_>, x: &[i8], y: &mut [i8]) -> Result<(), Error> {
        ops::add_relu_q8(x, y, l.add[0], l.add[1])
    }

    /// [`crate::nn::norm::instance_norm_q8`] with the layer's `{name}.norm`
    /// parameters (saturating at -127: a relu after it clamps).
    fn instance_norm(l: &LayerRef<'_>, n: usize, c: usize, x: &mut [i8]) -> Result<(), Error> {
        let (out, eps) = l.norm.ok_or(Error::BadWeights {
            tensor: l.name,
            what: "normalised layer without its `.norm` parameters",
        })?;
        let eps = |ch: usize| match eps.get(2 * ch..2 * ch + 2) {
            Some(&[lo, hi]) => (lo as u32 as u64) | ((hi as u32 as u64) << 32),
            _ => 0,
        };
        crate::nn::norm::instance_norm_q8(n, c, x, eps, out, -127)
    }

    fn from_f32(q: &QParams, which: Quant, v: f32) -> i8 {
        quantize_i8(v, 1.0 / q.scale(which))
    }

    fn pixel(u: u8) -> i8 {
        (u as i16 - 128) as i8
    }

    fn relu(a: i8) -> i8 {
        a.max(0)
    }

    fn tanh_init(q: &QParams, which: usize, x: i8) -> (i16, i8) {
        let h = tanh_q(q.hidden_rq[which.min(1)].to_i16(x as i32));
        (h, q15_to_i8(h))
    }

    fn hidden_act(h: i16) -> i8 {
        q15_to_i8(h)
    }

    fn gates(h: &[i16], z: &mut [i16], r: &mut [i16], rh: &mut [i8]) -> Result<(), Error> {
        ops::gru_gates_q8(h, z, r, rh)
    }

    fn update(h: &mut [i16], z: &[i16], q: &[i16], h8: &mut [i8]) -> Result<(), Error> {
        ops::gru_update_q8(h, z, q, h8)
    }

    fn up2(h: usize, w: usize, c: usize, src: &[i8], dst: &mut [i8]) -> Result<(), Error> {
        ops::up2_i8(h, w, c, src, dst)
    }

    fn build(
        k: Kernel,
        q: &QParams,
        pyr: &mut CorrPyramid<'_, i8>,
        ref_feat: &[i8],
        src_feat: &[i8],
        scratch: &mut [u8],
        _: &mut [u8],
        _: &mut [u8],
    ) -> Result<(), Error> {
        pyr.build_q8(
            k,
            ref_feat,
            src_feat,
            &q.corr_rq,
            q.corr_scale,
            typed_mut(scratch)?,
        )
    }

    /// The integer lookup ([`crate::corr::accumulate_scalar`] or its bit-identical
    /// patch kernel, then [`LookupRescale::apply`](crate::corr::LookupRescale::apply)): q8 results do not depend on
    /// the kernel choice.
    fn lookup(
        k: Kernel,
        q: &QParams,
        which: Quant,
        probes: &[Probe<'_, '_, i8>],
        p: usize,
        out: &mut [i8; CHANNELS],
    ) {
        let accumulate = match k {
            Kernel::Scalar => accumulate_scalar,
            Kernel::Simd | Kernel::SimdDot(_) => accumulate_patch,
        };
        let mut sums = [0i32; CHANNELS];
        for probe in probes {
            accumulate(probe.pyramid, p, probe.x, probe.y, &mut sums);
        }
        let table = match which {
            Quant::DepthCorr => &q.depth_lookup,
            _ => &q.flow_lookup,
        };
        table.apply(&sums, probes.len(), out);
    }

    fn tap_act<'t>(a: &'t [i8], scale: f32) -> TapData<'t> {
        TapData::I8(a, scale)
    }

    fn tap_hidden(h: &[i16]) -> TapData<'_> {
        TapData::I16(h, 1.0 / 32768.0)
    }
}
