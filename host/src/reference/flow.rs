//! Stage 3 of the float reference: the flow initialisation per source view,
//! RAFT-style updates at 1/8 resolution, and the matched positions they give.

use super::lookup::RefPyramid;
use super::{concat, Inject, LowGrid, Reference, Values};
use anyhow::{ensure, Context, Result};
use candle_core::{DType, Tensor};
use corrdepth_core::spec::{wiring, Arch};

/// The flow network's context, shared by every source view (`[1, C, h, w]`).
pub(super) struct FlowContext {
    /// The initial hidden state, `tanh`, `flow_hidden` channels.
    pub(super) hidden: Tensor,
    /// The context input of every GRU step, `relu`, `flow_context` channels.
    pub(super) input: Tensor,
}

/// One source view's flow iterations.
pub(super) struct ViewFlow {
    /// The flow after each iteration, `[1, 2, h, w]` (x, y; 1/8-resolution pixels).
    pub(super) per_iteration: Vec<Tensor>,
    /// The final flow (zero when there are no iterations).
    pub(super) last: Tensor,
}

/// The flow initialisation's outputs (stage 3, before triangulation).
pub(super) struct FlowInit {
    /// Per source view, the flow after each iteration, `[1, 2, h, w]`.
    pub(super) flows: Vec<Vec<Tensor>>,
    /// Per source view, the matches to triangulate, `(x, y)` per reference cell
    /// (`2 * h * w`, 1/8-resolution pixels).
    pub(super) matches: Vec<Vec<f32>>,
}

/// The level-0 positions `grid + flow` (`2 n`, `(x, y)` interleaved) of the grid
/// positions `grid` (`2 n`) displaced by `flow` `[1, 2, h, w]` (x plane, y plane).
fn positions(grid: &[f32], flow: &Tensor) -> Result<Vec<f32>> {
    let n = grid.len() / 2;
    let fl = flow.flatten_all()?.to_vec1::<f32>()?;
    Ok((0..n)
        .flat_map(|p| [grid[2 * p] + fl[p], grid[2 * p + 1] + fl[n + p]])
        .collect())
}

impl Reference<'_> {
    /// Stage 3, the flow initialisation: per source view, RAFT-style iterations
    /// from zero flow over that view's pyramid, from the `flow.ctx` context of
    /// `cnet`'s 1/8 feature `flow_features`; the matches `p + flow` (or the
    /// injected ones) go to [`triangulate`].
    pub(super) fn flow_init(
        &self,
        low: &LowGrid,
        pyramids: &[RefPyramid],
        flow_features: &Tensor,
        inject: &Inject,
    ) -> Result<FlowInit> {
        let n = low.cells();
        let grid: Vec<f32> = (0..n)
            .flat_map(|p| [(p % low.width) as f32, (p / low.width) as f32])
            .collect();
        let (fh, fc) = (
            self.spec.flow_hidden as usize,
            self.spec.flow_context as usize,
        );
        let fctx = match self.spec.arch {
            Arch::Plain => self.conv("flow.ctx", flow_features, 1)?,
            Arch::RaftSmall => flow_features.clone(),
        };
        let context = FlowContext {
            hidden: fctx.narrow(1, 0, fh)?.tanh()?,
            input: fctx.narrow(1, fh, fc)?.relu()?,
        };
        let mut flows = Vec::with_capacity(pyramids.len());
        let mut matches = Vec::with_capacity(pyramids.len());
        for (k, pyramid) in pyramids.iter().enumerate() {
            let view = self.flow_view(low, pyramid, &grid, &context)?;
            let m = match &inject.matches {
                Some(mm) => mm
                    .get(k)
                    .context("injected matches missing a view")?
                    .clone(),
                None => positions(&grid, &view.last)?,
            };
            ensure!(
                m.len() == 2 * n,
                "matches of view {k} have {} values, need {}",
                m.len(),
                2 * n
            );
            flows.push(view.per_iteration);
            matches.push(m);
        }
        Ok(FlowInit { flows, matches })
    }

    /// The flow iterations of one source view: the flow (detached at the start of
    /// each iteration, so the lookup's coordinates carry no gradient) is updated
    /// by [`Reference::flow_update`] from the lookup at `grid + flow`.
    fn flow_view(
        &self,
        low: &LowGrid,
        pyramid: &RefPyramid,
        grid: &[f32],
        context: &FlowContext,
    ) -> Result<ViewFlow> {
        let mut hidden = context.hidden.clone();
        let mut flow = Tensor::zeros((1, 2, low.height, low.width), DType::F32, &self.dev)?;
        let mut per_iteration = Vec::new();
        for _ in 0..self.spec.flow_iters {
            flow = flow.detach();
            let coords = positions(grid, &flow)?;
            let corr = self.lookup(pyramid, &coords, low.height, low.width)?;
            let (next, delta) = self.flow_update(&corr, &flow, &hidden, &context.input)?;
            hidden = next;
            flow = (flow + delta)?;
            per_iteration.push(flow.clone());
        }
        Ok(ViewFlow {
            per_iteration,
            last: flow,
        })
    }

    /// One flow update: the motion encoder over the lookup `corr` `[1, 196, h, w]`
    /// and `flow` `[1, 2, h, w]`, the GRU over `hidden` with the context `input`,
    /// and the head; returns the new hidden state and the flow increment
    /// `[1, 2, h, w]` (1/8-resolution pixels).
    fn flow_update(
        &self,
        corr: &Tensor,
        flow: &Tensor,
        hidden: &Tensor,
        input: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let mut values = Values::from([("flow.corr", corr.clone()), ("flow", flow.clone())]);
        self.run_layers("flow.menc", &mut values)?;
        values.insert("flow.context", input.clone());
        let gates = wiring(&self.spec, "flow.gru.convz1").context("no flow GRU")?;
        let x = concat(&values, &gates.inputs[1..])?;
        let hidden = self.gru("flow.gru", hidden, &x)?;
        let delta = self.conv(
            "flow.head.conv2",
            &self.relu_conv("flow.head.conv1", &hidden, 1)?,
            1,
        )?;
        Ok((hidden, delta))
    }
}
