//! The layer table: every convolution of a spec in execution order, with its
//! wiring (inputs, normalisation, relu, residual sums). The one description of the
//! graph that the float reference, the torch backend, the exporter and the core
//! read.

use super::builder::{conv, slice_of, Sink};
use super::edges::{Norm, Wiring};
use super::encoders::{
    bottleneck_encoder, plain_encoder, PLAIN_CNET, PLAIN_FNET, SMALL_CNET, SMALL_FNET,
};
use super::{Arch, GruKind, Layer, Output, Runs, Spec};

/// Upper bound on the number of layers of any spec (`small` has 79).
pub const MAX_LAYERS: usize = 96;

/// RAFT-small's encoder widths at 1/2, 1/4, 1/8 ([`Arch::RaftSmall`]).
pub const RAFT_SMALL_ENC: [u16; 3] = [32, 64, 96];

/// RAFT-small's motion encoder: `convc1` and `convf1` outputs, and the motion
/// features with the flow (`conv`'s 80 + 2).
pub const RAFT_SMALL_MOTION: [u16; 3] = [96, 64, 82];

/// RAFT-small's `convf2` output channels.
pub(super) const RAFT_SMALL_FLOW2: usize = 32;

/// RAFT-small's flow-head hidden channels.
pub(super) const RAFT_SMALL_HEAD: usize = 128;

/// The flow stage's tensor names in RAFT-small's checkpoint (without `module.`)
/// and in a `small` spec; `fnet.*` and `cnet.*` keep RAFT's names unchanged.
pub const RAFT_SMALL_NAMES: [(&str, &str); 9] = [
    ("update_block.encoder.convc1", "flow.menc.corr"),
    ("update_block.encoder.convf1", "flow.menc.flow"),
    ("update_block.encoder.convf2", "flow.menc.flow2"),
    ("update_block.encoder.conv", "flow.menc.out"),
    ("update_block.gru.convz", "flow.gru.convz1"),
    ("update_block.gru.convr", "flow.gru.convr1"),
    ("update_block.gru.convq", "flow.gru.convq1"),
    ("update_block.flow_head.conv1", "flow.head.conv1"),
    ("update_block.flow_head.conv2", "flow.head.conv2"),
];

/// Every convolution of `spec`, in execution order.
pub fn layers(spec: &Spec) -> heapless::Vec<Layer, MAX_LAYERS> {
    let mut v = heapless::Vec::new();
    // Cannot overflow: a spec has fewer than MAX_LAYERS convolutions (a test
    // checks every spec).
    each_layer(spec, &mut |l, _| {
        let _ = v.push(l);
    });
    v
}

/// Every convolution of `spec` with its wiring, in execution order.
pub fn graph(spec: &Spec) -> heapless::Vec<(Layer, Wiring), MAX_LAYERS> {
    let mut v = heapless::Vec::new();
    each_layer(spec, &mut |l, w| {
        let _ = v.push((l, w));
    });
    v
}

/// The layer of `spec` called `name`, without building the whole table (the
/// engine looks layers up while it runs, on a small stack).
pub fn layer(spec: &Spec, name: &str) -> Option<Layer> {
    let mut found = None;
    each_layer(spec, &mut |l, _| {
        if l.name == name {
            found = Some(l);
        }
    });
    found
}

/// The wiring of the layer of `spec` called `name`.
pub fn wiring(spec: &Spec, name: &str) -> Option<Wiring> {
    let mut found = None;
    each_layer(spec, &mut |l, w| {
        if l.name == name {
            found = Some(w);
        }
    });
    found
}

/// Calls `sink` with every convolution of `spec`, in execution order, without
/// building a table (for small stacks).
pub fn for_each_layer(spec: &Spec, sink: &mut dyn FnMut(Layer)) {
    each_layer(spec, &mut |l, _| sink(l));
}

/// Calls `sink` with every convolution of `spec` and its wiring, in execution order.
/// Not inlined: the table's code stays in one copy however many lookups call it
/// (it matters in firmware text).
#[inline(never)]
pub(super) fn each_layer(spec: &Spec, sink: Sink<'_>) {
    match spec.arch {
        Arch::Plain => {
            plain_encoder(spec, &PLAIN_FNET, Runs::PerImage, spec.feat as usize, sink);
            let f3 = spec.hidden as usize + spec.context as usize;
            plain_encoder(spec, &PLAIN_CNET, Runs::Once, f3, sink);
            plain_flow(spec, sink);
        }
        Arch::RaftSmall => {
            let cnet_out = spec.flow_hidden as usize + spec.flow_context as usize;
            let feat = spec.feat as usize;
            bottleneck_encoder(&SMALL_FNET, Runs::PerImage, Norm::Instance, feat, sink);
            bottleneck_encoder(&SMALL_CNET, Runs::Once, Norm::None, cnet_out, sink);
            raft_small_flow(spec, sink);
        }
    }
    depth_stage(spec, sink);
    upsampler(spec, sink);
}

/// Tiny's and paper's flow stage (module docs, step 3).
fn plain_flow(s: &Spec, sink: Sink<'_>) {
    use Output::{Activation, Head};
    let flow = Runs::PerFlowStep;
    let e2 = s.enc[2] as usize;
    let (fh, fc) = (s.flow_hidden as usize, s.flow_context as usize);
    let [m0, m1, m2] = s.motion.map(|c| c as usize);
    let motion_out = m2.saturating_sub(2);
    let one = (1, 1);
    sink(
        conv("flow.ctx", e2, fh + fc, one, 1, 8, Runs::Once, Activation),
        Wiring::linear(&["cnet.b3"]),
    );
    sink(
        conv("flow.menc.corr", 196, m0, one, 1, 8, flow, Activation),
        Wiring::relu(&["flow.corr"]),
    );
    sink(
        conv("flow.menc.flow", 2, m1, (7, 7), 1, 8, flow, Activation),
        Wiring::relu(&["flow"]),
    );
    sink(
        conv(
            "flow.menc.out",
            m0 + m1,
            motion_out,
            (3, 3),
            1,
            8,
            flow,
            Activation,
        ),
        Wiring::relu(&["flow.menc.corr", "flow.menc.flow"]),
    );
    const GRU_IN: &[&str] = &["flow.hidden", "flow.menc.out", "flow", "flow.context"];
    gru(sink, s.gru, &FLOW_GRU, fh, m2 + fc, GRU_IN);
    let head = s.flow_head();
    sink(
        conv("flow.head.conv1", fh, head, (3, 3), 1, 8, flow, Activation),
        Wiring::relu(&["flow.hidden"]),
    );
    sink(
        conv("flow.head.conv2", head, 2, (3, 3), 1, 8, flow, Head),
        Wiring::linear(&["flow.head.conv1"]),
    );
}

/// RAFT-small's `SmallUpdateBlock` ([`RAFT_SMALL_NAMES`]): motion encoder
/// `convc1` 1x1 196 -> 96, `convf1` 7x7 2 -> 64, `convf2` 3x3 64 -> 32, `conv` 3x3
/// 128 -> 80 (motion = [conv, flow]); `ConvGRU` 96 over [context, motion]; flow
/// head 3x3 96 -> 128 -> 2. The hidden state and context are `cnet`'s output
/// split 96 + 64 (tanh, relu).
fn raft_small_flow(s: &Spec, sink: Sink<'_>) {
    use Output::{Activation, Head};
    let flow = Runs::PerFlowStep;
    let (fh, fc) = (s.flow_hidden as usize, s.flow_context as usize);
    let [m0, m1, m2] = s.motion.map(|c| c as usize);
    let (f2, head) = (RAFT_SMALL_FLOW2, s.flow_head());
    let three = (3, 3);
    sink(
        conv("flow.menc.corr", 196, m0, (1, 1), 1, 8, flow, Activation),
        Wiring::relu(&["flow.corr"]),
    );
    sink(
        conv("flow.menc.flow", 2, m1, (7, 7), 1, 8, flow, Activation),
        Wiring::relu(&["flow"]),
    );
    sink(
        conv("flow.menc.flow2", m1, f2, three, 1, 8, flow, Activation),
        Wiring::relu(&["flow.menc.flow"]),
    );
    sink(
        conv(
            "flow.menc.out",
            m0 + f2,
            m2 - 2,
            three,
            1,
            8,
            flow,
            Activation,
        ),
        Wiring::relu(&["flow.menc.corr", "flow.menc.flow2"]),
    );
    const GRU_IN: &[&str] = &["flow.hidden", "flow.context", "flow.menc.out", "flow"];
    gru(sink, s.gru, &FLOW_GRU, fh, fc + m2, GRU_IN);
    sink(
        conv("flow.head.conv1", fh, head, three, 1, 8, flow, Activation),
        Wiring::relu(&["flow.hidden"]),
    );
    sink(
        conv("flow.head.conv2", head, 2, three, 1, 8, flow, Head),
        Wiring::linear(&["flow.head.conv1"]),
    );
}

/// Depth refinement (module docs, step 4); on [`Arch::RaftSmall`] led by
/// `depth.ctx`, 1x1 on `cnet`'s 1/8 feature -> hidden + context.
fn depth_stage(s: &Spec, sink: Sink<'_>) {
    use Output::{Activation, Head};
    let depth = Runs::PerDepthStep;
    let (h, c) = (s.hidden as usize, s.context as usize);
    let [c0, c1] = s.cenc.map(|c| c as usize);
    let [d0, d1] = s.denc.map(|c| c as usize);
    let (one, three) = ((1, 1), (3, 3));
    if s.arch == Arch::RaftSmall {
        let f3 = s.enc[2] as usize;
        sink(
            conv("depth.ctx", f3, h + c, one, 1, 8, Runs::Once, Activation),
            Wiring::linear(&["cnet.layer3.1"]),
        );
    }
    sink(
        conv("depth.cenc.conv1", 196, c0, one, 1, 8, depth, Activation),
        Wiring::relu(&["depth.corr"]),
    );
    sink(
        conv("depth.cenc.conv2", c0, c1, three, 1, 8, depth, Activation),
        Wiring::relu(&["depth.cenc.conv1"]),
    );
    sink(
        conv("depth.denc.conv1", 1, d0, three, 1, 8, depth, Activation),
        Wiring::relu(&["logd"]),
    );
    sink(
        conv("depth.denc.conv2", d0, d1, three, 1, 8, depth, Activation),
        Wiring::relu(&["depth.denc.conv1"]),
    );
    const GRU_IN: &[&str] = &[
        "depth.hidden",
        "depth.cenc.conv2",
        "depth.denc.conv2",
        "depth.context",
    ];
    gru(sink, s.gru, &DEPTH_GRU, h, c1 + d1 + c, GRU_IN);
    sink(
        conv("depth.head.conv1", h, h, three, 1, 8, depth, Activation),
        Wiring::relu(&["depth.hidden"]),
    );
    sink(
        conv("depth.head.conv2", h, 1, three, 1, 8, depth, Head),
        Wiring::linear(&["depth.head.conv1"]),
    );
}

/// The upsampler (module docs, step 5).
fn upsampler(s: &Spec, sink: Sink<'_>) {
    use Output::{Activation, Head};
    let [e0, e1, _] = s.enc.map(|c| c as usize);
    let [u0, u1, u2] = s.up.map(|c| c as usize);
    let (h, c) = (s.hidden as usize, s.context as usize);
    let [f1, f2, _, _] = s.context_taps();
    // F3: the depth GRU's state before its split.
    let f3 = match s.arch {
        Arch::Plain => "cnet.out",
        Arch::RaftSmall => "depth.ctx",
    };
    const NAMES: [[&str; 5]; 3] = [
        [
            "up.s1.fuse1",
            "up.s1.fuse2",
            "up.s1.head1",
            "up.s1.head2",
            "up.s1.logd",
        ],
        [
            "up.s2.fuse1",
            "up.s2.fuse2",
            "up.s2.head1",
            "up.s2.head2",
            "up.s2.logd",
        ],
        [
            "up.s3.fuse1",
            "up.s3.fuse2",
            "up.s3.head1",
            "up.s3.head2",
            "up.s3.logd",
        ],
    ];
    // (upsampled feature and its channels, skip and its channels, divisor)
    let stages = [
        (f3, h + c, f2, e1, 4),
        (NAMES[0][1], u0, f1, e0, 2),
        (NAMES[1][1], u1, "image", 3, 1),
    ];
    let widths = [u0, u1, u2];
    for (i, (feature, fin, skip, cskip, div)) in stages.into_iter().enumerate() {
        let n = &NAMES[i];
        let u = widths[i];
        let inputs = upsampler_inputs(i, feature, skip);
        sink(
            conv(
                n[0],
                1 + fin + cskip,
                u,
                (3, 3),
                1,
                div,
                Runs::Once,
                Activation,
            ),
            Wiring::relu(inputs),
        );
        sink(
            conv(n[1], u, u, (3, 3), 1, div, Runs::Once, Activation),
            Wiring::relu(slice_of(n, 0)),
        );
        sink(
            conv(n[2], u, u / 2, (3, 3), 1, div, Runs::Once, Activation),
            Wiring::relu(slice_of(n, 1)),
        );
        sink(
            conv(n[3], u / 2, 1, (3, 3), 1, div, Runs::Once, Head),
            Wiring::linear(slice_of(n, 2)),
        );
    }
}

/// `up.sN.fuse1`'s inputs: [upsampled log-depth, upsampled feature, skip]
/// (static lists: one per arch and stage).
fn upsampler_inputs(
    stage: usize,
    feature: &'static str,
    skip: &'static str,
) -> &'static [&'static str] {
    const ALL: [&[&str]; 6] = [
        &["up.s1.logd", "cnet.out", "cnet.b2"],
        &["up.s1.logd", "depth.ctx", "cnet.layer2.1"],
        &["up.s2.logd", "up.s1.fuse2", "cnet.b1"],
        &["up.s2.logd", "up.s1.fuse2", "cnet.layer1.1"],
        &["up.s3.logd", "up.s2.fuse2", "image"],
        &["up.s3.logd", "up.s2.fuse2", "image"],
    ];
    ALL[2 * stage..2 * stage + 2]
        .iter()
        .copied()
        .find(|l| l[1] == feature && l[2] == skip)
        .unwrap_or(ALL[2 * stage])
}

/// The GRU gate names of the flow and depth stages.
const FLOW_GRU: [&str; 6] = [
    "flow.gru.convz1",
    "flow.gru.convr1",
    "flow.gru.convq1",
    "flow.gru.convz2",
    "flow.gru.convr2",
    "flow.gru.convq2",
];

/// See [`FLOW_GRU`].
const DEPTH_GRU: [&str; 6] = [
    "depth.gru.convz1",
    "depth.gru.convr1",
    "depth.gru.convq1",
    "depth.gru.convz2",
    "depth.gru.convr2",
    "depth.gru.convq2",
];

/// A GRU's gates over `[hidden, input]` (`inputs` names both, hidden first).
fn gru(
    sink: Sink<'_>,
    kind: GruKind,
    names: &[&'static str; 6],
    hidden: usize,
    input: usize,
    inputs: &'static [&'static str],
) {
    let n = hidden + input;
    let runs = if names[0].starts_with("flow") {
        Runs::PerFlowStep
    } else {
        Runs::PerDepthStep
    };
    let passes: &[((usize, usize), &[&'static str])] = match kind {
        GruKind::Conv => &[((3, 3), &names[..3])],
        GruKind::SepConv => &[((1, 5), &names[..3]), ((5, 1), &names[3..])],
    };
    for &(k, gates) in passes {
        for name in gates {
            sink(
                conv(name, n, hidden, k, 1, 8, runs, Output::Gate),
                Wiring::linear(inputs),
            );
        }
    }
}
