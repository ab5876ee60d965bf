//! The update block (RAFT's update block, the paper's GRU refinement step),
//! written once and used by both the flow initialisation ([`FLOW`]) and the
//! depth refinement ([`DEPTH`]).
//!
//! One step, over the 1/8 grid, of a block with f32 state `x` (flow, 2 channels,
//! or log-depth, 1) and GRU hidden state `h`:
//! 1. **correlation encoder**: a 1x1 convolution of each pixel's 196 lookup
//!    values (never stored for the whole map), then its further convolutions;
//! 2. **auxiliary encoder**: convolutions of `x` as an activation;
//! 3. optionally a **fusion** convolution of both (RAFT's motion encoder), whose
//!    output goes to the GRU together with `x` itself; otherwise the GRU gets the
//!    two encoders' outputs;
//! 4. the **GRU**: `z = sigmoid(convz([h, in]))`, `r = sigmoid(convr([h, in]))`,
//!    `q = tanh(convq([r h, in]))`, `h = (1 - z) h + z q` with `in` = the encoder
//!    outputs and the context (one pass, or two for the separable GRU);
//! 5. the **head**: `x += conv2(relu(conv1(h)))`.

use super::backend::{Backend, Quant};
use super::plan::{Act, Buf, BufSet, Memory};
use super::taps::{show, At, TapData, Taps};
pub use super::update_plan::{plan_state, plan_step, BlockPlan, StatePlan, StepPlan, Widths};
use super::Engine;
use crate::corr::CHANNELS;
use crate::error::Error;
use crate::nn::conv::Part;
use crate::spec::{self, Arch, GruKind, Spec};

/// The layers and conventions of one update block.
pub struct Block {
    /// Correlation encoder: the per-pixel 1x1 convolution, then the rest.
    corr: &'static [&'static str],
    /// Auxiliary encoder of the state.
    aux: &'static [&'static str],
    /// The fusion convolution, if the block has one.
    fuse: Option<&'static str>,
    /// The GRU's `(convz, convr, convq)` of each pass.
    gru: [[&'static str; 3]; 2],
    /// The head's two convolutions.
    head: [&'static str; 2],
    /// q8 scale of the lookup values.
    lookup_quant: Quant,
    /// q8 scale of the state as an activation.
    state_quant: Quant,
    /// Which context convolution initialises `h` (see [`Backend::tanh_init`]).
    hidden_source: usize,
    /// Tap name of each pixel's lookup values.
    lookup_tap: &'static str,
    /// Tap name of the state after each step, and the state's value name in the
    /// layer table's wiring.
    state_tap: &'static str,
    /// The context's value name in the wiring.
    context: &'static str,
}

/// The flow initialisation's block (state: flow in 1/8 pixels, x then y).
pub const FLOW: Block = Block {
    corr: &["flow.menc.corr"],
    aux: &["flow.menc.flow"],
    fuse: Some("flow.menc.out"),
    gru: [
        ["flow.gru.convz1", "flow.gru.convr1", "flow.gru.convq1"],
        ["flow.gru.convz2", "flow.gru.convr2", "flow.gru.convq2"],
    ],
    head: ["flow.head.conv1", "flow.head.conv2"],
    lookup_quant: Quant::FlowCorr,
    state_quant: Quant::Flow,
    hidden_source: 1,
    lookup_tap: "flow.corr",
    state_tap: "flow",
    context: "flow.context",
};

/// The flow block of [`Arch::RaftSmall`]: RAFT-small's motion encoder, whose
/// flow branch has a second convolution (`flow.menc.flow2`).
pub const FLOW_RAFT_SMALL: Block = Block {
    aux: &["flow.menc.flow", "flow.menc.flow2"],
    ..FLOW
};

/// The flow block of `spec`'s arch.
pub const fn flow_block(spec: &Spec) -> &'static Block {
    match spec.arch {
        Arch::Plain => &FLOW,
        Arch::RaftSmall => &FLOW_RAFT_SMALL,
    }
}

/// The depth refinement's block (state: log-depth, log metres).
pub const DEPTH: Block = Block {
    corr: &["depth.cenc.conv1", "depth.cenc.conv2"],
    aux: &["depth.denc.conv1", "depth.denc.conv2"],
    fuse: None,
    gru: [
        ["depth.gru.convz1", "depth.gru.convr1", "depth.gru.convq1"],
        ["depth.gru.convz2", "depth.gru.convr2", "depth.gru.convq2"],
    ],
    head: ["depth.head.conv1", "depth.head.conv2"],
    lookup_quant: Quant::DepthCorr,
    state_quant: Quant::DepthLogd,
    hidden_source: 0,
    lookup_tap: "depth.corr",
    state_tap: "logd",
    context: "depth.context",
};

/// Receives each pixel's 196 lookup values as activations: `visit(pixel, values)`.
pub type Visit<'v, A> = dyn FnMut(usize, &[A; CHANNELS]) -> Result<(), Error> + 'v;

/// Where a block's lookup reads from, and how it samples each pixel.
pub trait Lookup<B: Backend> {
    /// The buffers it reads.
    type Bufs: BufSet<B>;
    /// Its buffers.
    fn bufs(&self) -> Self::Bufs;
    /// Calls `visit(pixel, values)` with the 196 lookup values of every pixel of
    /// the 1/8 grid, in order, for the state `state`: [`Backend::lookup`] with the
    /// engine's kernel and `which` lookup's scale.
    fn each(
        &self,
        engine: &Engine<'_>,
        which: Quant,
        bufs: <Self::Bufs as BufSet<B>>::Out<'_>,
        state: &[f32],
        visit: &mut Visit<'_, B::A>,
    ) -> Result<(), Error>;
}

/// Sets the GRU state from a context convolution's output `source`
/// (`hidden + context` channels): `h = tanh(hidden part)`, context = `relu(rest)`.
#[inline(never)]
pub fn init<B: Backend>(
    engine: &Engine<'_>,
    block: &Block,
    plan: &StatePlan,
    source: Buf<Act>,
    mem: &mut Memory<'_>,
) -> Result<(), Error> {
    let (source, hidden, hidden_act, context) =
        mem.take::<B, _>((source, plan.hidden, plan.hidden_act, plan.context))?;
    let hc = hidden.len() / engine.spec.low_pixels().max(1);
    let cc = context.len() / engine.spec.low_pixels().max(1);
    let pixels = source
        .chunks_exact(hc + cc)
        .zip(hidden.chunks_exact_mut(hc))
        .zip(hidden_act.chunks_exact_mut(hc))
        .zip(context.chunks_exact_mut(cc));
    for (((src, h), act), ctx) in pixels {
        for c in 0..hc {
            (h[c], act[c]) = B::tanh_init(&engine.q, block.hidden_source, src[c]);
        }
        for c in 0..cc {
            ctx[c] = B::relu(src[hc + c]);
        }
    }
    Ok(())
}

/// One step of `block` on the state `state` (iteration `at.iter` of view
/// `at.view`).
#[inline(never)]
pub fn step<B: Backend, L: Lookup<B>>(
    engine: &Engine<'_>,
    block: &Block,
    plan: &BlockPlan,
    lookup: &L,
    state: Buf<f32>,
    mem: &mut Memory<'_>,
    (at, taps): (At, &mut dyn Taps),
) -> Result<(), Error> {
    encode::<B, L>(
        engine,
        block,
        &plan.step,
        lookup,
        state,
        mem,
        (at, &mut *taps),
    )?;
    gru::<B>(engine, block, plan, mem, (at, &mut *taps))?;
    let step = &plan.step;
    let scratch = engine.plan.scratch;
    let (hidden_act, mid, x, col) =
        mem.take::<B, _>((plan.state.hidden_act, step.head, state, scratch))?;
    let grid = [engine.spec.low_h(), engine.spec.low_w()];
    let pixels = engine.spec.low_pixels().max(1);
    let parts = [Part {
        data: &*hidden_act,
        c: hidden_act.len() / pixels,
    }];
    engine.conv::<B>(block.head[0], grid, &parts, mid, col, taps, at)?;
    let head = engine.layer::<B>(block.head[1])?;
    let parts = [Part {
        data: &*mid,
        c: mid.len() / pixels,
    }];
    B::conv_add_f32(
        engine.kernel,
        &head,
        &head.shape(grid[0], grid[1]),
        &parts,
        x,
        col,
    )?;
    let channels = head.cout;
    show(
        taps,
        block.state_tap,
        at,
        [grid[0], grid[1], channels],
        TapData::F32(x),
    );
    Ok(())
}

/// Reference pixels per call of the lookup's fused 1x1 convolution (the q8
/// kernel's block on 32-bit Arm: one call per pixel would leave three of its four
/// pixel slots idle).
const LOOKUP_GROUP: usize = 4;

/// Steps 1-3: the encoders' outputs for the GRU.
#[inline(never)]
fn encode<B: Backend, L: Lookup<B>>(
    engine: &Engine<'_>,
    block: &Block,
    step: &StepPlan,
    lookup: &L,
    state: Buf<f32>,
    mem: &mut Memory<'_>,
    (at, taps): (At, &mut dyn Taps),
) -> Result<(), Error> {
    let bufs = (state, step.state_act, step.corr, step.aux, step.fused);
    let (sources, ((x, x_act, [corr_first, corr_last], [aux_first, aux_last], fused), col)) =
        mem.take::<B, _>((lookup.bufs(), (bufs, engine.plan.scratch)))?;
    let grid = [engine.spec.low_h(), engine.spec.low_w()];
    let pixels = engine.spec.low_pixels().max(1);
    let (k, q) = (engine.kernel, &engine.q);
    // 1. Each pixel's lookup through the 1x1 convolution, then the rest.
    let first = engine.layer::<B>(block.corr[0])?;
    let width = first.cout;
    let (first_out, second_out) = match block.corr.len() {
        1 => (corr_last, None),
        _ => (corr_first, Some(corr_last)),
    };
    // Pixels go through the convolution in groups of `LOOKUP_GROUP` (the lookup
    // visits them in order), so the q8 kernel's four-pixel block is full on 32-bit
    // Arm (two blocks of two elsewhere). This needs the first layer to be 1x1 with
    // stride 1 (every spec's `*.corr` layer is): each pixel's output then depends on
    // that pixel's values only, whatever the group.
    let mut values = [B::A::default(); CHANNELS * LOOKUP_GROUP];
    let (mut start, mut count) = (0usize, 0usize);
    let total = pixels;
    let lookup_scale = q.scale(block.lookup_quant);
    lookup.each(
        engine,
        block.lookup_quant,
        sources,
        x,
        &mut |pixel, lookups| {
            show(
                taps,
                block.lookup_tap,
                at,
                [1, 1, CHANNELS],
                B::tap_act(lookups, lookup_scale),
            );
            if count == 0 {
                start = pixel;
            }
            let slot: Result<&mut [B::A; CHANNELS], _> =
                (&mut values[count * CHANNELS..(count + 1) * CHANNELS]).try_into();
            if pixel != start + count || slot.is_err() {
                return Err(Error::BadParameter {
                    what: "lookup pixels out of order (internal error)",
                });
            }
            if let Ok(slot) = slot {
                slot.copy_from_slice(lookups);
            }
            count += 1;
            if count < LOOKUP_GROUP && pixel + 1 < total {
                return Ok(());
            }
            let out = first_out
                .get_mut(start * width..(start + count) * width)
                .ok_or(Error::BadParameter {
                    what: "lookup pixel past the grid (internal error)",
                })?;
            let parts = [Part {
                data: &values[..count * CHANNELS],
                c: CHANNELS,
            }];
            let group = first.shape(1, count);
            count = 0;
            B::conv(k, &first, &group, &parts, true, out, col)
        },
    )?;
    if count != 0 {
        return Err(Error::BadParameter {
            what: "lookup ended before the last pixel (internal error)",
        });
    }
    let shape = [grid[0], grid[1], width];
    show(
        taps,
        first.name,
        at,
        shape,
        B::tap_act(first_out, first.out_scale),
    );
    let corr_last = match (second_out, block.corr) {
        (Some(out), &[_, second]) => {
            let parts = [Part {
                data: &*first_out,
                c: width,
            }];
            engine.conv::<B>(second, grid, &parts, out, col, taps, at)?;
            out
        }
        _ => first_out,
    };
    // 2. The state through the auxiliary encoder.
    for (o, &v) in x_act.iter_mut().zip(x.iter()) {
        *o = B::from_f32(q, block.state_quant, v);
    }
    let state_channels = x.len() / pixels;
    let parts = [Part {
        data: &*x_act,
        c: state_channels,
    }];
    match *block.aux {
        [only] => engine.conv::<B>(only, grid, &parts, aux_last, col, taps, at)?,
        [aux1, aux2] => {
            engine.conv::<B>(aux1, grid, &parts, aux_first, col, taps, at)?;
            let c = engine.layer::<B>(aux1)?.cout;
            let parts = [Part {
                data: &*aux_first,
                c,
            }];
            engine.conv::<B>(aux2, grid, &parts, aux_last, col, taps, at)?;
        }
        _ => {
            return Err(Error::BadParameter {
                what: "an update block has one or two auxiliary convolutions",
            })
        }
    }
    // 3. The fusion.
    if let Some(fuse) = block.fuse {
        let corr_c = corr_last.len() / pixels;
        let aux_c = aux_last.len() / pixels;
        let parts = [
            Part {
                data: &*corr_last,
                c: corr_c,
            },
            Part {
                data: &*aux_last,
                c: aux_c,
            },
        ];
        engine.conv::<B>(fuse, grid, &parts, fused, col, taps, at)?;
    }
    Ok(())
}

/// Step 4: the GRU passes.
#[inline(never)]
fn gru<B: Backend>(
    engine: &Engine<'_>,
    block: &Block,
    plan: &BlockPlan,
    mem: &mut Memory<'_>,
    (at, taps): (At, &mut dyn Taps),
) -> Result<(), Error> {
    let inputs = gru_inputs(engine, block, plan)?;
    let state = &plan.state;
    let step = &plan.step;
    let (hidden, hidden_act, [first, second, third], [z, r], reset_hidden, col) = mem
        .take::<B, _>((
            state.hidden,
            state.hidden_act,
            inputs,
            step.gates,
            step.reset_hidden,
            engine.plan.scratch,
        ))?;
    let grid = [engine.spec.low_h(), engine.spec.low_w()];
    let pixels = engine.spec.low_pixels().max(1);
    let c = hidden.len() / pixels;
    let x = [&*first, &*second, &*third].map(|data| Part {
        data,
        c: data.len() / pixels,
    });
    let passes = match engine.spec.gru {
        GruKind::Conv => &block.gru[..1],
        GruKind::SepConv => &block.gru[..],
    };
    let k = engine.kernel;
    for &[convz, convr, convq] in passes {
        let (layer_z, layer_r, layer_q) = (
            engine.layer::<B>(convz)?,
            engine.layer::<B>(convr)?,
            engine.layer::<B>(convq)?,
        );
        let shape = layer_z.shape(grid[0], grid[1]);
        let parts = [
            Part {
                data: &*hidden_act,
                c,
            },
            x[0],
            x[1],
            x[2],
        ];
        B::conv_gate(k, &layer_z, &shape, &parts, z, col)?;
        B::conv_gate(k, &layer_r, &shape, &parts, r, col)?;
        B::gates(hidden, z, r, reset_hidden)?;
        let parts = [
            Part {
                data: &*reset_hidden,
                c,
            },
            x[0],
            x[1],
            x[2],
        ];
        // q's pre-activation goes into r (dead after r h).
        B::conv_gate(k, &layer_q, &shape, &parts, r, col)?;
        B::update(hidden, z, r, hidden_act)?;
        show(
            taps,
            convq,
            at,
            [grid[0], grid[1], c],
            B::tap_hidden(hidden),
        );
    }
    Ok(())
}

/// The buffers of the GRU's input after the hidden state, in the order the
/// layer table's wiring of the block's first gate lists them (the encoders'
/// outputs, the state, the context).
fn gru_inputs(
    engine: &Engine<'_>,
    block: &Block,
    plan: &BlockPlan,
) -> Result<[Buf<Act>; 3], Error> {
    let wiring_error = Error::BadParameter {
        what: "a GRU gate's wiring names a value the update block does not make (internal error)",
    };
    let gate = block.gru[0][0];
    let wiring = spec::wiring(&engine.spec, gate).ok_or(Error::BadWeights {
        tensor: gate,
        what: "layer missing",
    })?;
    let step = &plan.step;
    fn last(names: &[&'static str]) -> Option<&'static str> {
        names.last().copied()
    }
    let source = |name: &str| -> Result<Buf<Act>, Error> {
        if Some(name) == block.fuse {
            Ok(step.fused)
        } else if block.fuse.is_none() && Some(name) == last(block.corr) {
            Ok(step.corr[1])
        } else if block.fuse.is_none() && Some(name) == last(block.aux) {
            Ok(step.aux[1])
        } else if name == block.state_tap {
            Ok(step.state_act)
        } else if name == block.context {
            Ok(plan.state.context)
        } else {
            Err(wiring_error)
        }
    };
    match wiring.inputs {
        [_hidden, a, b, c] => Ok([source(a)?, source(b)?, source(c)?]),
        _ => Err(wiring_error),
    }
}
