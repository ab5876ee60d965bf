//! Flow initialisation (the paper's first stage): per source view, the flow
//! update block ([`super::update::flow_block`]) iterates the 1/8 flow from zero over
//! that view's pyramid; the matches (pixel + flow) of all views are then
//! triangulated in closed form into the initial depth ([`crate::geometry`]).

use super::backend::{Backend, Quant};
use super::fork::{copy, Split};
use super::plan::{mul, Buf, Corr, Memory, Stack};
use super::pyramid::{corr_shape, Scales};
use super::taps::{show, At, NoTaps, TapData, Taps};
use super::update::{self, flow_block, BlockPlan, Lookup, Visit, Widths};
use super::Engine;
use crate::corr::{CorrPyramid, Probe, Shape, CHANNELS};
use crate::error::Error;
use crate::geometry::{
    triangulate_map, Cameras, TriangulationConfig, TriangulationStats, MAX_SOURCE_VIEWS,
};
use crate::spec::Spec;

/// The flow initialisation's buffers (all on the low stack, popped by the caller
/// together with the flow context).
#[derive(Clone, Copy)]
pub struct FlowPlan {
    /// Per source view, the match of each reference pixel (x, y in 1/8 pixels).
    matches: [Buf<f32>; MAX_SOURCE_VIEWS],
    /// The flow of the view being iterated (x, y per pixel).
    flow: Buf<f32>,
    /// The update block's.
    block: BlockPlan,
}

/// Pushes the flow stage's buffers; everything but the matches is popped.
pub const fn plan(s: &Spec, stack: &mut Stack) -> FlowPlan {
    let n = s.low_pixels();
    let mut matches = [Buf::EMPTY; MAX_SOURCE_VIEWS];
    let mut v = 0;
    while v < s.views as usize {
        matches[v] = stack.lo::<f32>(mul(2, n));
        v += 1;
    }
    let view = stack.mark();
    let flow = stack.lo::<f32>(mul(2, n));
    let state = update::plan_state(Widths::flow(s), n, stack);
    let step = update::plan_step(Widths::flow(s), n, stack);
    stack.release_lo(view);
    FlowPlan {
        matches,
        flow,
        block: BlockPlan { state, step },
    }
}

/// The flow block's lookup: one view's pyramid at `pixel + flow`.
struct ViewAtFlow {
    pyramid: Buf<Corr>,
    scales: [f32; crate::corr::LEVELS],
    shape: Shape,
}

impl<B: Backend> Lookup<B> for ViewAtFlow {
    type Bufs = Buf<Corr>;

    fn bufs(&self) -> Buf<Corr> {
        self.pyramid
    }

    fn each(
        &self,
        engine: &Engine<'_>,
        which: Quant,
        storage: &mut [B::C],
        flow: &[f32],
        visit: &mut Visit<'_, B::A>,
    ) -> Result<(), Error> {
        let pyramid = CorrPyramid::from_parts(self.shape, storage, self.scales)?
            .with_rule(engine.spec.level_rule());
        let mut values = [B::A::default(); CHANNELS];
        let w = self.shape.w;
        for (pixel, f) in flow.chunks_exact(2).enumerate() {
            let probe = Probe {
                pyramid: &pyramid,
                x: (pixel % w) as f32 + f[0],
                y: (pixel / w) as f32 + f[1],
            };
            let probes = core::slice::from_ref(&probe);
            B::lookup(engine.kernel, &engine.q, which, probes, pixel, &mut values);
            visit(pixel, &values)?;
        }
        Ok(())
    }
}

/// Iterates every view's flow and triangulates the matches into the log-depth
/// of the engine's plan (and its validity flags).
#[inline(never)]
pub fn run<B: Backend>(
    engine: &Engine<'_>,
    scales: &Scales,
    low: &Cameras,
    mem: &mut Memory<'_>,
    taps: &mut dyn Taps,
) -> Result<TriangulationStats, Error> {
    for view in 0..engine.spec.views as usize {
        iterate_view::<B>(engine, scales, view, mem, taps)?;
    }
    triangulate::<B>(engine, low, mem, taps)
}

/// [`run`] with the views `ceil(views / 2)..` iterated in the helper's arena by
/// the fork's second job ([`super::fork`]); no taps.
#[inline(never)]
pub(crate) fn run_split<B: Backend>(
    engine: &Engine<'_>,
    scales: &Scales,
    low: &Cameras,
    mem: &mut Memory<'_>,
    split: &mut Split<'_, '_>,
) -> Result<TriangulationStats, Error> {
    let views = engine.spec.views as usize;
    let half = views.div_ceil(2);
    let plan = &engine.plan;
    let other = &mut split.other;
    copy::<B, _>(mem, other, plan.encoder.flow_context, ..)?;
    for view in half..views {
        copy::<B, _>(mem, other, plan.pyramid.pyramids[view], ..)?;
    }
    let (mut here, mut there) = (Ok(()), Ok(()));
    split.fork.join(
        &mut || {
            here =
                (0..half).try_for_each(|v| iterate_view::<B>(engine, scales, v, mem, &mut NoTaps))
        },
        &mut || {
            there = (half..views)
                .try_for_each(|v| iterate_view::<B>(engine, scales, v, other, &mut NoTaps))
        },
    );
    here?;
    there?;
    for view in half..views {
        copy::<B, _>(other, mem, plan.flow.matches[view], ..)?;
    }
    triangulate::<B>(engine, low, mem, &mut NoTaps)
}

/// One view's flow iterations from zero, its matches (pixel + flow) stored.
fn iterate_view<B: Backend>(
    engine: &Engine<'_>,
    scales: &Scales,
    view: usize,
    mem: &mut Memory<'_>,
    taps: &mut dyn Taps,
) -> Result<(), Error> {
    let plan = &engine.plan.flow;
    let s = &engine.spec;
    let w = s.low_w();
    let block_layers = flow_block(s);
    let context = engine.plan.encoder.flow_context;
    update::init::<B>(engine, block_layers, &plan.block.state, context, mem)?;
    mem.take::<B, _>(plan.flow)?.fill(0.0);
    let lookup = ViewAtFlow {
        pyramid: engine.plan.pyramid.pyramids[view],
        scales: scales[view],
        shape: corr_shape(s),
    };
    for iter in 0..s.flow_iters as usize {
        let at = At { view, iter };
        let (block, flow) = (&plan.block, plan.flow);
        update::step::<B, _>(
            engine,
            block_layers,
            block,
            &lookup,
            flow,
            mem,
            (at, &mut *taps),
        )?;
    }
    let (flow, matches) = mem.take::<B, _>((plan.flow, plan.matches[view]))?;
    for (pixel, (m, f)) in matches
        .chunks_exact_mut(2)
        .zip(flow.chunks_exact(2))
        .enumerate()
    {
        m[0] = (pixel % w) as f32 + f[0];
        m[1] = (pixel / w) as f32 + f[1];
    }
    Ok(())
}

/// The matches to the initial depth, stored as log-depth.
#[inline(never)]
fn triangulate<B: Backend>(
    engine: &Engine<'_>,
    low: &Cameras,
    mem: &mut Memory<'_>,
    taps: &mut dyn Taps,
) -> Result<TriangulationStats, Error> {
    let s = &engine.spec;
    let plan = &engine.plan;
    let (matches, log_depth, valid) =
        mem.take::<B, _>((plan.flow.matches, plan.log_depth, plan.valid))?;
    let mut views: heapless::Vec<&[f32], MAX_SOURCE_VIEWS> = heapless::Vec::new();
    for m in matches.iter().take(s.views as usize) {
        views.push(&**m).map_err(|_| Error::ViewCount {
            got: s.views as usize,
            min: 1,
            max: MAX_SOURCE_VIEWS,
        })?;
    }
    let (w, h) = (s.low_w(), s.low_h());
    let config = TriangulationConfig::default();
    let stats = triangulate_map(
        engine.kernel,
        w,
        h,
        &low.k_ref,
        &low.sources,
        &views,
        &config,
        log_depth,
        valid,
    )?;
    show(
        taps,
        "depth.init",
        At::default(),
        [h, w, 1],
        TapData::F32(log_depth),
    );
    for v in log_depth.iter_mut() {
        *v = libm::logf(v.max(1e-3));
    }
    Ok(stats)
}
