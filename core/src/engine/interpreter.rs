//! An encoder run straight from the spec's layer table ([`crate::spec::graph`]):
//! every layer of one encoder (`fnet.*` or `cnet.*`) and the layers that read
//! only its values (`small`'s `depth.ctx`), in table order, with the wiring's
//! inputs, instance normalisation, relu and residual sums.
//!
//! The values live in [`SLOTS`] equal buffers of the plan
//! ([`super::encoder::EncoderPlan`]); a value's slot is freed once no later
//! layer of the run reads it, and a value the rest of the pipeline needs is
//! copied out the moment it is made ([`Outputs`]). The bottleneck encoder of
//! [`crate::spec::Arch::RaftSmall`] holds at most three values at once (a
//! block's input, its middle convolution's output and the new value); `tiny`'s
//! plain encoder keeps its hand-written stage ([`super::encoder`]), whose
//! buffers are sized to each level.

use super::backend::Backend;
use super::taps::{show, At, Taps};
use super::Engine;
use crate::error::Error;
use crate::nn::conv::Part;
use crate::spec::{self, Norm};
use crate::weights::Precision;

/// Value buffers of an interpreted encoder.
pub const SLOTS: usize = 4;

/// Most values a layer's input concatenates.
const MAX_INPUTS: usize = 4;

/// A value held in a slot: its name and `h x w x c` shape (HWC).
#[derive(Clone, Copy)]
struct Held {
    name: &'static str,
    h: usize,
    w: usize,
    c: usize,
}

/// Values copied out of the run as they are made: (value name, destination of
/// exactly its size).
pub type Outputs<'o, A> = [(&'static str, &'o mut [A])];

const INTERNAL: Error = Error::BadParameter {
    what: "encoder wiring the interpreter cannot hold (internal error)",
};

/// Whether layer `name` with inputs `inputs` belongs to the run of `prefix`:
/// its name starts with `prefix.`, or every input does.
fn belongs(prefix: &str, name: &str, inputs: &[&str]) -> bool {
    let inside = |n: &str| n.strip_prefix(prefix).is_some_and(|r| r.starts_with('.'));
    inside(name) || (!inputs.is_empty() && inputs.iter().all(|n| inside(n)))
}

/// Runs the layers of `prefix` over `image` (the network's input as activations,
/// `height x width x 3`) with the values in `slots`; `outputs` receive their
/// values when made.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
pub fn run<B: Backend>(
    engine: &Engine<'_>,
    prefix: &str,
    image: &[B::A],
    slots: &mut [&mut [B::A]; SLOTS],
    col: &mut [u8],
    outputs: &mut Outputs<'_, B::A>,
    (at, taps): (At, &mut dyn Taps),
) -> Result<(), Error> {
    let s = engine.spec;
    let graph = spec::graph(&s);
    let run: heapless::Vec<usize, { spec::MAX_LAYERS }> = (0..graph.len())
        .filter(|&i| belongs(prefix, graph[i].0.name, graph[i].1.inputs))
        .collect();
    let (h, w) = (s.height as usize, s.width as usize);
    let input_image = Held {
        name: "image",
        h,
        w,
        c: 3,
    };
    let mut held: [Option<Held>; SLOTS] = [None; SLOTS];
    for (position, &i) in run.iter().enumerate() {
        let (layer, wiring) = graph[i];
        let free = held.iter().position(|v| v.is_none()).ok_or(INTERNAL)?;
        let (out, others) = split(slots, free);
        // The input parts, in wiring order.
        let mut parts: heapless::Vec<Part<'_, B::A>, MAX_INPUTS> = heapless::Vec::new();
        let mut shape = None;
        for &name in wiring.inputs {
            let (value, data) = if name == "image" {
                (input_image, image)
            } else {
                let slot = find(&held, name)?;
                (held[slot].ok_or(INTERNAL)?, others[slot])
            };
            if shape.is_some_and(|hw| hw != (value.h, value.w)) {
                return Err(INTERNAL);
            }
            shape = Some((value.h, value.w));
            let part = Part {
                data: data.get(..value.h * value.w * value.c).ok_or(INTERNAL)?,
                c: value.c,
            };
            parts.push(part).map_err(|_| INTERNAL)?;
        }
        let (ih, iw) = shape.ok_or(INTERNAL)?;
        let l = engine.layer::<B>(layer.name)?;
        let conv = l.shape(ih, iw);
        let (oh, ow) = (conv.out_h(), conv.out_w());
        let out = out.get_mut(..oh * ow * l.cout).ok_or(INTERNAL)?;
        let normed = wiring.norm == Norm::Instance;
        B::conv(
            engine.kernel,
            &l,
            &conv,
            &parts,
            wiring.relu && !normed,
            out,
            col,
        )?;
        let mut scale = l.out_scale;
        if normed {
            // The value before the norm, for q8 calibration (float runs only:
            // q8 stores it at a scale per channel, which a tap cannot carry).
            match spec::pre_norm_value(layer.name) {
                Some(pre) if B::P != Precision::Q8 => {
                    show(taps, pre, at, [oh, ow, l.cout], B::tap_act(out, scale));
                }
                _ => {}
            }
            B::instance_norm(&l, oh * ow, l.cout, out)?;
            if wiring.relu {
                out.iter_mut().for_each(|v| *v = B::relu(*v));
            }
            scale = l.norm_scale;
        }
        show(taps, l.name, at, [oh, ow, l.cout], B::tap_act(out, scale));
        let mut made = Held {
            name: layer.name,
            h: oh,
            w: ow,
            c: l.cout,
        };
        if let Some((skip, block)) = wiring.skip {
            let slot = find(&held, skip)?;
            let x = others[slot].get(..out.len()).ok_or(INTERNAL)?;
            B::residual(&l, x, out)?;
            show(
                taps,
                block,
                at,
                [oh, ow, l.cout],
                B::tap_act(out, l.add_scale),
            );
            if read_later(&graph, &run[position + 1..], layer.name) {
                return Err(INTERNAL);
            }
            made.name = block;
        }
        for (name, destination) in outputs.iter_mut() {
            if *name == made.name {
                if destination.len() != out.len() {
                    return Err(INTERNAL);
                }
                destination.copy_from_slice(out);
            }
        }
        held[free] = Some(made);
        for v in held.iter_mut() {
            if v.is_some_and(|v| !read_later(&graph, &run[position + 1..], v.name)) {
                *v = None;
            }
        }
    }
    Ok(())
}

/// The slot holding value `name`.
fn find(held: &[Option<Held>; SLOTS], name: &str) -> Result<usize, Error> {
    held.iter()
        .position(|v| v.is_some_and(|v| v.name == name))
        .ok_or(INTERNAL)
}

/// Whether any layer of `rest` (indices into `graph`) reads value `name`.
fn read_later(graph: &[(spec::Layer, spec::Wiring)], rest: &[usize], name: &str) -> bool {
    rest.iter().any(|&i| {
        let w = &graph[i].1;
        w.inputs.contains(&name) || w.skip.is_some_and(|(skip, _)| skip == name)
    })
}

/// Slot `index` as the output, and every slot as a shared view (the output's
/// view empty).
fn split<'s, A>(slots: &'s mut [&mut [A]; SLOTS], index: usize) -> (&'s mut [A], [&'s [A]; SLOTS]) {
    let mut out: &'s mut [A] = &mut [];
    let mut others: [&'s [A]; SLOTS] = [&[]; SLOTS];
    for (i, slot) in slots.iter_mut().enumerate() {
        if i == index {
            out = &mut **slot;
        } else {
            others[i] = &**slot;
        }
    }
    (out, others)
}
