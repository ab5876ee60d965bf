//! The buffers of an update block (the flow initialisation's or the depth
//! refinement's), planned once per spec: its state that lives across
//! iterations, and the scratch of one step. `const fn`s, so the arena size is
//! one.

use super::plan::{mul, Act, Buf, Hidden, Stack};
use crate::spec::Spec;

/// Channel counts of a block, for its plan.
#[derive(Clone, Copy)]
pub struct Widths {
    /// GRU hidden channels.
    hidden: usize,
    /// Context channels.
    context: usize,
    /// State channels (2 flow, 1 log-depth).
    state: usize,
    /// Output channels of the correlation encoder's convolutions (0: none).
    corr: [usize; 2],
    /// Output channels of the auxiliary encoder's convolutions (0: none).
    aux: [usize; 2],
    /// Output channels of the fusion (0: none).
    fuse: usize,
    /// Hidden channels of the head.
    head: usize,
}

impl Widths {
    /// The flow block of `s`.
    pub const fn flow(s: &Spec) -> Widths {
        Widths {
            hidden: s.flow_hidden as usize,
            context: s.flow_context as usize,
            state: 2,
            corr: [s.motion[0] as usize, 0],
            aux: s.flow_aux(),
            fuse: (s.motion[2] as usize).saturating_sub(2),
            head: s.flow_head(),
        }
    }

    /// The depth block of `s`.
    pub const fn depth(s: &Spec) -> Widths {
        Widths {
            hidden: s.hidden as usize,
            context: s.context as usize,
            state: 1,
            corr: [s.cenc[0] as usize, s.cenc[1] as usize],
            aux: [s.denc[0] as usize, s.denc[1] as usize],
            fuse: 0,
            head: s.hidden as usize,
        }
    }

    /// Output channels of an encoder's last convolution.
    const fn last(layers: [usize; 2]) -> usize {
        if layers[1] > 0 {
            layers[1]
        } else {
            layers[0]
        }
    }
}

/// The buffers of a block's GRU state, alive over all its steps.
#[derive(Clone, Copy)]
pub struct StatePlan {
    /// `h` (GRU hidden type).
    pub(super) hidden: Buf<Hidden>,
    /// `h` as a convolution input.
    pub(super) hidden_act: Buf<Act>,
    /// The context (`relu` of the context convolution's second part).
    pub(super) context: Buf<Act>,
}

/// The buffers of one step, all dead when it returns.
#[derive(Clone, Copy)]
pub struct StepPlan {
    /// The state as an activation (the auxiliary encoder's input).
    pub(super) state_act: Buf<Act>,
    /// First and last output of the correlation encoder (first empty if one layer).
    pub(super) corr: [Buf<Act>; 2],
    /// First and last output of the auxiliary encoder.
    pub(super) aux: [Buf<Act>; 2],
    /// The fusion's output (empty if none).
    pub(super) fused: Buf<Act>,
    /// GRU gates `z` and `r` (`r` then holds `q`).
    pub(super) gates: [Buf<Hidden>; 2],
    /// `r h`.
    pub(super) reset_hidden: Buf<Act>,
    /// The head's hidden layer.
    pub(super) head: Buf<Act>,
}

/// A block's buffers.
#[derive(Clone, Copy)]
pub struct BlockPlan {
    /// Alive over all steps.
    pub state: StatePlan,
    /// One step's.
    pub step: StepPlan,
}

/// Pushes the GRU state (kept until the caller pops it).
pub const fn plan_state(widths: Widths, n: usize, stack: &mut Stack) -> StatePlan {
    StatePlan {
        hidden: stack.lo::<Hidden>(mul(n, widths.hidden)),
        hidden_act: stack.lo::<Act>(mul(n, widths.hidden)),
        context: stack.lo::<Act>(mul(n, widths.context)),
    }
}

/// Pushes one step's buffers and pops them again.
pub const fn plan_step(widths: Widths, n: usize, stack: &mut Stack) -> StepPlan {
    let start = stack.mark();
    let state_act = stack.lo::<Act>(mul(n, widths.state));
    let mut corr = [Buf::EMPTY; 2];
    let mut aux = [Buf::EMPTY; 2];
    let mut fused = Buf::EMPTY;
    if widths.fuse > 0 {
        fused = stack.lo::<Act>(mul(n, widths.fuse));
    } else {
        corr[1] = stack.lo::<Act>(mul(n, Widths::last(widths.corr)));
        aux[1] = stack.lo::<Act>(mul(n, Widths::last(widths.aux)));
    }
    let encoders = stack.mark();
    if widths.fuse > 0 {
        corr[1] = stack.lo::<Act>(mul(n, Widths::last(widths.corr)));
        aux[1] = stack.lo::<Act>(mul(n, Widths::last(widths.aux)));
    }
    if widths.corr[1] > 0 {
        corr[0] = stack.lo::<Act>(mul(n, widths.corr[0]));
    }
    if widths.aux[1] > 0 {
        aux[0] = stack.lo::<Act>(mul(n, widths.aux[0]));
    }
    stack.release_lo(encoders);
    let gates = [
        stack.lo::<Hidden>(mul(n, widths.hidden)),
        stack.lo::<Hidden>(mul(n, widths.hidden)),
    ];
    let reset_hidden = stack.lo::<Act>(mul(n, widths.hidden));
    stack.release_lo(encoders);
    let head = stack.lo::<Act>(mul(n, widths.head));
    stack.release_lo(start);
    StepPlan {
        state_act,
        corr,
        aux,
        fused,
        gates,
        reset_hidden,
        head,
    }
}
