//! Upsampling (the paper's learned 2x steps from 1/8 to full resolution): three
//! stages, one loop over `STAGES`. Stage `i` upsamples the log-depth and the
//! features of the stage before (bilinear 2x), fuses them with a skip input
//! (`cnet`'s 1/4 and 1/2 block outputs, then the image) and adds a predicted
//! residual to the log-depth:
//!
//! ```text
//! a    = relu(fuse1([logd, features, skip]))
//! f    = relu(fuse2(a))                         (the next stage's features)
//! logd = logd + head2(relu(head1(f)))
//! ```
//! The last stage's log-depth lives in the caller's depth output, which is
//! turned into metres at the end.

use super::backend::{Backend, Quant};
use super::plan::{mul, Act, Buf, Memory, Stack};
use super::taps::{show, At, TapData, Taps};
use super::Engine;
use crate::error::Error;
use crate::nn::conv::Part;
use crate::nn::ops::up2_float;
use crate::spec::Spec;

/// The names of one stage.
struct Stage {
    /// `fuse1`, `fuse2`, `head1`, `head2`.
    layers: [&'static str; 4],
    /// Tap of the upsampled log-depth entering the stage.
    input_tap: &'static str,
    /// Tap of the log-depth after the stage.
    output_tap: &'static str,
}

/// The three stages, 1/8 -> 1/4 -> 1/2 -> 1/1.
const STAGES: [Stage; 3] = [
    Stage {
        layers: ["up.s1.fuse1", "up.s1.fuse2", "up.s1.head1", "up.s1.head2"],
        input_tap: "up.s1.logd",
        output_tap: "up.s1.out",
    },
    Stage {
        layers: ["up.s2.fuse1", "up.s2.fuse2", "up.s2.head1", "up.s2.head2"],
        input_tap: "up.s2.logd",
        output_tap: "up.s2.out",
    },
    Stage {
        layers: ["up.s3.fuse1", "up.s3.fuse2", "up.s3.head1", "up.s3.head2"],
        input_tap: "up.s3.logd",
        output_tap: "up.s3.out",
    },
];

/// One stage's buffers.
#[derive(Clone, Copy)]
pub struct StagePlan {
    /// `fuse2`'s output: the features the next stage upsamples.
    features: Buf<Act>,
    /// The log-depth (empty in the last stage: it lives in the depth output).
    log_depth: Buf<f32>,
    /// The log-depth as an activation.
    log_depth_act: Buf<Act>,
    /// The previous features upsampled.
    upsampled: Buf<Act>,
    /// `fuse1`'s output.
    fused: Buf<Act>,
    /// `head1`'s output.
    head: Buf<Act>,
    /// The image as activations (the last stage's skip input; empty before).
    image: Buf<Act>,
}

/// The upsampling's buffers.
#[derive(Clone, Copy)]
pub struct UpsamplePlan {
    stages: [StagePlan; 3],
}

/// Pushes the stages' buffers. `skip_half` is the encoder's 1/2 skip, the
/// lowest buffer of the high stack: everything above it is dead after stage 1,
/// it is dead after stage 2. The last stage, the tight case of `tiny` in q8,
/// alternates its buffers between the two stacks.
pub const fn plan(s: &Spec, skip_half: &Buf<Act>, stack: &mut Stack) -> UpsamplePlan {
    let (w, h) = (s.width as usize, s.height as usize);
    let [p4, p2, p1] = [(w / 4) * (h / 4), (w / 2) * (h / 2), w * h];
    let context = s.hidden as usize + s.context as usize;
    let [u0, u1, u2] = [s.up[0] as usize, s.up[1] as usize, s.up[2] as usize];
    // Stage 1 (1/4): outputs first, then scratch.
    let features = stack.lo::<Act>(mul(p4, u0));
    let log_depth = stack.lo::<f32>(p4);
    let outputs_1 = stack.mark();
    let first = StagePlan {
        features,
        log_depth,
        log_depth_act: stack.lo::<Act>(p4),
        upsampled: stack.lo::<Act>(mul(p4, context)),
        fused: stack.lo::<Act>(mul(p4, u0)),
        head: stack.lo::<Act>(mul(p4, u0 / 2)),
        image: Buf::EMPTY,
    };
    stack.release_lo(outputs_1);
    stack.pop_above(skip_half); // the 1/4 skip, 1/8 context and depth state die
                                // Stage 2 (1/2).
    let features = stack.lo::<Act>(mul(p2, u1));
    let log_depth = stack.lo::<f32>(p2);
    let outputs_2 = stack.mark();
    let second = StagePlan {
        features,
        log_depth,
        log_depth_act: stack.lo::<Act>(p2),
        upsampled: stack.lo::<Act>(mul(p2, u0)),
        fused: stack.lo::<Act>(mul(p2, u1)),
        head: stack.lo::<Act>(mul(p2, u1 / 2)),
        image: Buf::EMPTY,
    };
    stack.release_lo(outputs_2);
    stack.pop_from(skip_half);
    // Stage 3 (1/1): upsampled on hi; stage 2's outputs die once read, so
    // fuse1's inputs and output go on lo; fuse2's output on hi (upsampled is
    // dead by then); head1 on lo again (fuse1's output is dead).
    let upsampled = stack.hi::<Act>(mul(p1, u1));
    stack.release_lo(outputs_1);
    let log_depth_act = stack.lo::<Act>(p1);
    let image = stack.lo::<Act>(mul(p1, 3));
    let fused = stack.lo::<Act>(mul(p1, u2));
    stack.pop_from(&upsampled);
    let features = stack.hi::<Act>(mul(p1, u2));
    stack.release_lo(outputs_1);
    let head = stack.lo::<Act>(mul(p1, u2 / 2));
    let third = StagePlan {
        features,
        log_depth: Buf::EMPTY,
        log_depth_act,
        upsampled,
        fused,
        head,
        image,
    };
    UpsamplePlan {
        stages: [first, second, third],
    }
}

/// Upsamples the plan's 1/8 log-depth to `depth` (metres, full resolution).
#[inline(never)]
pub fn run<B: Backend>(
    engine: &Engine<'_>,
    reference: &[u8],
    depth: &mut [f32],
    mem: &mut Memory<'_>,
    taps: &mut dyn Taps,
) -> Result<(), Error> {
    let s = &engine.spec;
    let encoder = &engine.plan.encoder;
    let stages = &engine.plan.upsample.stages;
    let widths = [
        s.hidden as usize + s.context as usize,
        s.up[0] as usize,
        s.up[1] as usize,
    ];
    for (i, stage) in STAGES.iter().enumerate() {
        let plan = &stages[i];
        let (h, w) = (s.low_h() << i, s.low_w() << i);
        let (previous_log_depth, previous_features) = match i {
            0 => (engine.plan.log_depth, encoder.context),
            _ => (stages[i - 1].log_depth, stages[i - 1].features),
        };
        let (skip, skip_channels) = match i {
            0 => (encoder.skip_quarter, s.enc[1] as usize),
            1 => (encoder.skip_half, s.enc[0] as usize),
            _ => (plan.image, 3),
        };
        let last = i == STAGES.len() - 1;
        {
            let bufs = (
                previous_log_depth,
                previous_features,
                plan.upsampled,
                plan.log_depth,
            );
            let (log_depth_in, features_in, upsampled, log_depth) = mem.take::<B, _>(bufs)?;
            let log_depth = if last { &mut *depth } else { log_depth };
            up2_float(h, w, 1, log_depth_in, log_depth)?;
            B::up2(h, w, widths[i], features_in, upsampled)?;
            let size = [2 * h, 2 * w, 1];
            show(
                taps,
                stage.input_tap,
                At::default(),
                size,
                TapData::F32(log_depth),
            );
        }
        let (ho, wo) = (2 * h, 2 * w);
        let scratch = engine.plan.scratch;
        let at = At::default();
        {
            let bufs = (
                plan.log_depth,
                plan.log_depth_act,
                plan.upsampled,
                skip,
                plan.fused,
            );
            let ((log_depth, log_depth_act, upsampled, skip, fused), col) =
                mem.take::<B, _>((bufs, scratch))?;
            let log_depth = if last { &*depth } else { &*log_depth };
            for (o, &x) in log_depth_act.iter_mut().zip(log_depth) {
                *o = B::from_f32(&engine.q, Quant::UpLogd(i), x);
            }
            if last {
                for (o, &u) in skip.iter_mut().zip(reference) {
                    *o = B::pixel(u);
                }
            }
            let parts = [
                Part {
                    data: &*log_depth_act,
                    c: 1,
                },
                Part {
                    data: &*upsampled,
                    c: widths[i],
                },
                Part {
                    data: &*skip,
                    c: skip_channels,
                },
            ];
            engine.conv::<B>(stage.layers[0], [ho, wo], &parts, fused, col, taps, at)?;
        }
        let u = s.up[i] as usize;
        {
            let (fused, features, col) = mem.take::<B, _>((plan.fused, plan.features, scratch))?;
            let parts = [Part {
                data: &*fused,
                c: u,
            }];
            engine.conv::<B>(stage.layers[1], [ho, wo], &parts, features, col, taps, at)?;
        }
        let bufs = (plan.features, plan.head, plan.log_depth, scratch);
        let (features, head, log_depth, col) = mem.take::<B, _>(bufs)?;
        let log_depth = if last { &mut *depth } else { log_depth };
        let parts = [Part {
            data: &*features,
            c: u,
        }];
        engine.conv::<B>(stage.layers[2], [ho, wo], &parts, head, col, taps, at)?;
        let head2 = engine.layer::<B>(stage.layers[3])?;
        let parts = [Part {
            data: &*head,
            c: u / 2,
        }];
        let shape = head2.shape(ho, wo);
        B::conv_add_f32(engine.kernel, &head2, &shape, &parts, log_depth, col)?;
        show(
            taps,
            stage.output_tap,
            at,
            [ho, wo, 1],
            TapData::F32(log_depth),
        );
    }
    for v in depth.iter_mut() {
        *v = libm::expf(*v);
    }
    Ok(())
}
