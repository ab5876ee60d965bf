//! Depth refinement (the paper's second stage): the depth update block
//! ([`super::update::DEPTH`]) iterates the 1/8 log-depth. Before each step the
//! current depth is reprojected into every source view, and the block's lookup
//! samples each view's pyramid there and takes the mean over the views in front.

use super::backend::{Backend, Quant};
use super::plan::{mul, Buf, Corr, Memory, Stack};
use super::pyramid::{corr_shape, Scales};
use super::taps::{show, At, TapData, Taps};
use super::update::{self, BlockPlan, Lookup, Visit, Widths, DEPTH};
use super::Engine;
use crate::corr::{CorrPyramid, Probe, Shape, CHANNELS};
use crate::error::Error;
use crate::geometry::{reproject, Cameras, MAX_SOURCE_VIEWS};
use crate::spec::Spec;

/// The refinement's buffers (low stack, all popped when it returns).
#[derive(Clone, Copy)]
pub struct RefinePlan {
    /// Per source view, where each reference pixel's current depth lands (x, y
    /// in 1/8 source pixels).
    coords: [Buf<f32>; MAX_SOURCE_VIEWS],
    /// Per source view, non-zero where that point is in front of the camera.
    front: [Buf<u8>; MAX_SOURCE_VIEWS],
    /// The current depth in metres.
    depth: Buf<f32>,
    /// The update block's.
    block: BlockPlan,
}

/// Pushes the refinement's buffers and pops them.
pub const fn plan(s: &Spec, stack: &mut Stack) -> RefinePlan {
    let n = s.low_pixels();
    let start = stack.mark();
    let state = update::plan_state(Widths::depth(s), n, stack);
    let mut coords = [Buf::EMPTY; MAX_SOURCE_VIEWS];
    let mut front = [Buf::EMPTY; MAX_SOURCE_VIEWS];
    let mut v = 0;
    while v < s.views as usize {
        coords[v] = stack.lo::<f32>(mul(2, n));
        front[v] = stack.lo::<u8>(n);
        v += 1;
    }
    let depth = stack.lo::<f32>(n);
    let step = update::plan_step(Widths::depth(s), n, stack);
    stack.release_lo(start);
    RefinePlan {
        coords,
        front,
        depth,
        block: BlockPlan { state, step },
    }
}

/// The depth block's lookup: every view's pyramid at the reprojected depth,
/// fused by the mean over the views in front.
struct ViewsAtDepth {
    pyramids: [Buf<Corr>; MAX_SOURCE_VIEWS],
    coords: [Buf<f32>; MAX_SOURCE_VIEWS],
    front: [Buf<u8>; MAX_SOURCE_VIEWS],
    scales: Scales,
    views: usize,
    shape: Shape,
}

type Views = [Buf<f32>; MAX_SOURCE_VIEWS];
type Fronts = [Buf<u8>; MAX_SOURCE_VIEWS];

impl<B: Backend> Lookup<B> for ViewsAtDepth {
    type Bufs = ([Buf<Corr>; MAX_SOURCE_VIEWS], Views, Fronts);

    fn bufs(&self) -> Self::Bufs {
        (self.pyramids, self.coords, self.front)
    }

    fn each(
        &self,
        engine: &Engine<'_>,
        which: Quant,
        (storage, coords, front): (
            [&mut [B::C]; MAX_SOURCE_VIEWS],
            [&mut [f32]; MAX_SOURCE_VIEWS],
            [&mut [u8]; MAX_SOURCE_VIEWS],
        ),
        _log_depth: &[f32],
        visit: &mut Visit<'_, B::A>,
    ) -> Result<(), Error> {
        let capacity = Error::ViewCount {
            got: self.views,
            min: 1,
            max: MAX_SOURCE_VIEWS,
        };
        let mut pyramids: heapless::Vec<CorrPyramid<'_, B::C>, MAX_SOURCE_VIEWS> =
            heapless::Vec::new();
        for (data, scales) in storage.into_iter().zip(self.scales).take(self.views) {
            let pyramid = CorrPyramid::from_parts(self.shape, data, scales)?
                .with_rule(engine.spec.level_rule());
            pyramids.push(pyramid).map_err(|_| capacity)?;
        }
        let mut values = [B::A::default(); CHANNELS];
        for pixel in 0..self.shape.h * self.shape.w {
            let mut probes: heapless::Vec<Probe<'_, '_, B::C>, MAX_SOURCE_VIEWS> =
                heapless::Vec::new();
            let views = pyramids.iter().zip(&coords).zip(&front);
            for ((pyramid, coords), front) in views {
                let (Some(&(1..)), Some(xy)) =
                    (front.get(pixel), coords.get(2 * pixel..2 * pixel + 2))
                else {
                    continue;
                };
                let probe = Probe {
                    pyramid,
                    x: xy[0],
                    y: xy[1],
                };
                probes.push(probe).map_err(|_| capacity)?;
            }
            B::lookup(engine.kernel, &engine.q, which, &probes, pixel, &mut values);
            visit(pixel, &values)?;
        }
        Ok(())
    }
}

/// Refines the plan's log-depth in place.
#[inline(never)]
pub fn run<B: Backend>(
    engine: &Engine<'_>,
    scales: &Scales,
    low: &Cameras,
    mem: &mut Memory<'_>,
    taps: &mut dyn Taps,
) -> Result<(), Error> {
    let plan = &engine.plan.refine;
    let s = &engine.spec;
    let context = engine.plan.encoder.context;
    update::init::<B>(engine, &DEPTH, &plan.block.state, context, mem)?;
    let lookup = ViewsAtDepth {
        pyramids: engine.plan.pyramid.pyramids,
        coords: plan.coords,
        front: plan.front,
        scales: *scales,
        views: s.views as usize,
        shape: corr_shape(s),
    };
    for iter in 0..s.depth_iters as usize {
        reproject_depth::<B>(engine, low, iter, mem, taps)?;
        let (block, log_depth, at) = (&plan.block, engine.plan.log_depth, At { view: 0, iter });
        update::step::<B, _>(
            engine,
            &DEPTH,
            block,
            &lookup,
            log_depth,
            mem,
            (at, &mut *taps),
        )?;
    }
    Ok(())
}

/// Reprojects the current depth into every source view.
#[inline(never)]
fn reproject_depth<B: Backend>(
    engine: &Engine<'_>,
    low: &Cameras,
    iter: usize,
    mem: &mut Memory<'_>,
    taps: &mut dyn Taps,
) -> Result<(), Error> {
    let plan = &engine.plan.refine;
    let s = &engine.spec;
    let (w, h) = (s.low_w(), s.low_h());
    let bufs = (engine.plan.log_depth, plan.depth, plan.coords, plan.front);
    let (log_depth, depth, coords, front) = mem.take::<B, _>(bufs)?;
    if iter == 0 {
        show(
            taps,
            "logd.init",
            At::default(),
            [h, w, 1],
            TapData::F32(log_depth),
        );
    }
    for (d, l) in depth.iter_mut().zip(log_depth.iter()) {
        *d = libm::expf(*l);
    }
    let views = coords.into_iter().zip(front).zip(&low.sources);
    for ((xy, in_front), source) in views {
        reproject(engine.kernel, depth, w, h, &low.k_ref, source, xy, in_front)?;
    }
    Ok(())
}
