//! The layer table: every convolution of a spec in execution order, with its
//! wiring (inputs, normalisation, relu, residual sums). The one description of the
//! graph that the float reference, the torch backend, the exporter and the core
//! read.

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

/// Normalisation of a convolution's output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Norm {
    /// None (or folded into the convolution at export).
    None,
    /// Instance normalisation: per channel over the image, biased variance,
    /// epsilon 1e-5, no affine parameters (PyTorch's `InstanceNorm2d` default).
    Instance,
}

/// How a layer's input is assembled and its output finished: the edges of the
/// graph. Every backend that interprets the graph reads them from here.
///
/// A value is named by the layer that makes it, by a residual block (its output,
/// see `skip`), or is one the pipeline makes: `image` (3, `2 rgb - 1`),
/// `flow.corr` and `depth.corr` (the 196-channel lookups), `flow` (2, 1/8 px),
/// `flow.hidden` and `depth.hidden` (the GRU states), `flow.context` and
/// `depth.context` (relu of a context split), `logd` (log-depth at 1/8) and
/// `up.s1.logd`..`up.s3.logd` (log-depth upsampled into stage s).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Wiring {
    /// The values concatenated along channels, in order, as the input. For a GRU
    /// gate the first is the hidden state (gated by `r` in `convq`).
    pub inputs: &'static [&'static str],
    /// Normalisation of the convolution's output.
    pub norm: Norm,
    /// Whether relu follows the normalisation.
    pub relu: bool,
    /// The last convolution of a residual block: (the value added to its output,
    /// the block's name). The block's output, `relu(skip + output)`, is the value
    /// named by the block.
    pub skip: Option<(&'static str, &'static str)>,
}

impl Wiring {
    const fn relu(inputs: &'static [&'static str]) -> Wiring {
        Wiring {
            inputs,
            norm: Norm::None,
            relu: true,
            skip: None,
        }
    }

    const fn linear(inputs: &'static [&'static str]) -> Wiring {
        Wiring {
            relu: false,
            ..Wiring::relu(inputs)
        }
    }

    const fn normed(self, norm: Norm) -> Wiring {
        Wiring { norm, ..self }
    }

    const fn residual(self, skip: &'static str, block: &'static str) -> Wiring {
        Wiring {
            skip: Some((skip, block)),
            ..self
        }
    }
}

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

/// Builds [`Layer`]s: `(name, cin, cout, kernel (h, w), stride, out_div, runs, output)`.
#[allow(clippy::too_many_arguments)]
const fn conv(
    name: &'static str,
    cin: usize,
    cout: usize,
    (kh, kw): (usize, usize),
    stride: usize,
    out_div: usize,
    runs: Runs,
    output: Output,
) -> Layer {
    Layer {
        name,
        cin,
        cout,
        kh,
        kw,
        stride,
        out_div,
        runs,
        output,
    }
}

pub(super) type Sink<'a> = &'a mut dyn FnMut(Layer, Wiring);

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

/// A plain encoder's layer and value names (see the module docs).
struct PlainNames {
    layers: [&'static str; 10],
    /// The blocks b1, b2, b3.
    blocks: [&'static str; 3],
}

const PLAIN_FNET: PlainNames = PlainNames {
    layers: [
        "fnet.stem",
        "fnet.b1.conv1",
        "fnet.b1.conv2",
        "fnet.down2",
        "fnet.b2.conv1",
        "fnet.b2.conv2",
        "fnet.down3",
        "fnet.b3.conv1",
        "fnet.b3.conv2",
        "fnet.out",
    ],
    blocks: ["fnet.b1", "fnet.b2", "fnet.b3"],
};

const PLAIN_CNET: PlainNames = PlainNames {
    layers: [
        "cnet.stem",
        "cnet.b1.conv1",
        "cnet.b1.conv2",
        "cnet.down2",
        "cnet.b2.conv1",
        "cnet.b2.conv2",
        "cnet.down3",
        "cnet.b3.conv1",
        "cnet.b3.conv2",
        "cnet.out",
    ],
    blocks: ["cnet.b1", "cnet.b2", "cnet.b3"],
};

/// The stem, then per level its entry convolution (`down2`, `down3`; the stem
/// for level 1) and its residual block's two, then `out`.
fn plain_encoder(s: &Spec, n: &'static PlainNames, runs: Runs, out: usize, sink: Sink<'_>) {
    use Output::{Activation, Residual};
    let stem = s.stem_k as usize;
    let widths = s.enc.map(|c| c as usize);
    let l = &n.layers;
    sink(
        conv(l[0], 3, widths[0], (stem, stem), 2, 2, runs, Activation),
        Wiring::relu(&["image"]),
    );
    for level in 0..3 {
        let (c, div) = (widths[level], 2 << level);
        // The block's input: the stem or the level's entry convolution.
        let entry = l[3 * level];
        if level > 0 {
            let cin = widths[level - 1];
            let input = core::slice::from_ref(&n.blocks[level - 1]);
            sink(
                conv(entry, cin, c, (3, 3), 2, div, runs, Activation),
                Wiring::relu(input),
            );
        }
        let (conv1, conv2) = (l[3 * level + 1], l[3 * level + 2]);
        sink(
            conv(conv1, c, c, (3, 3), 1, div, runs, Activation),
            Wiring::relu(slice_of(&n.layers, 3 * level)),
        );
        sink(
            conv(conv2, c, c, (3, 3), 1, div, runs, Residual),
            Wiring::relu(slice_of(&n.layers, 3 * level + 1)).residual(entry, n.blocks[level]),
        );
    }
    sink(
        conv(l[9], widths[2], out, (1, 1), 1, 8, runs, Activation),
        Wiring::linear(slice_of(&n.blocks, 2)),
    );
}

/// The one-element slice of `names[i]` (a static input list).
fn slice_of(names: &'static [&'static str], i: usize) -> &'static [&'static str] {
    core::slice::from_ref(&names[i])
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

/// A bottleneck encoder's names: `conv1`, per block (layer1.0, layer1.1, ...,
/// layer3.1) its `conv1`..`conv3`, `downsample.0` and the block, then `conv2`;
/// and the values of its normalised convolutions before their normalisation
/// (`{layer}.pre`: the stem's, then per block those of `conv1`..`conv3` and
/// `downsample.0`).
struct BottleneckNames {
    stem: &'static str,
    blocks: [[&'static str; 5]; 6],
    out: &'static str,
    stem_pre: &'static str,
    pre: [[&'static str; 4]; 6],
}

macro_rules! bottleneck_names {
    ($p:literal) => {
        BottleneckNames {
            stem: concat!($p, ".conv1"),
            blocks: [
                bottleneck_names!(@block $p, "layer1.0"),
                bottleneck_names!(@block $p, "layer1.1"),
                bottleneck_names!(@block $p, "layer2.0"),
                bottleneck_names!(@block $p, "layer2.1"),
                bottleneck_names!(@block $p, "layer3.0"),
                bottleneck_names!(@block $p, "layer3.1"),
            ],
            out: concat!($p, ".conv2"),
            stem_pre: concat!($p, ".conv1.pre"),
            pre: [
                bottleneck_names!(@pre $p, "layer1.0"),
                bottleneck_names!(@pre $p, "layer1.1"),
                bottleneck_names!(@pre $p, "layer2.0"),
                bottleneck_names!(@pre $p, "layer2.1"),
                bottleneck_names!(@pre $p, "layer3.0"),
                bottleneck_names!(@pre $p, "layer3.1"),
            ],
        }
    };
    (@pre $p:literal, $b:literal) => {
        [
            concat!($p, ".", $b, ".conv1.pre"),
            concat!($p, ".", $b, ".conv2.pre"),
            concat!($p, ".", $b, ".conv3.pre"),
            concat!($p, ".", $b, ".downsample.0.pre"),
        ]
    };
    (@block $p:literal, $b:literal) => {
        [
            concat!($p, ".", $b, ".conv1"),
            concat!($p, ".", $b, ".conv2"),
            concat!($p, ".", $b, ".conv3"),
            concat!($p, ".", $b, ".downsample.0"),
            concat!($p, ".", $b),
        ]
    };
}

const SMALL_FNET: BottleneckNames = bottleneck_names!("fnet");
const SMALL_CNET: BottleneckNames = bottleneck_names!("cnet");

/// The value of normalised layer `name`'s convolution before its normalisation
/// (`{name}.pre`; a tap of the engine, which q8 calibration reads), or `None`
/// for a layer without one in any bottleneck encoder.
pub fn pre_norm_value(name: &str) -> Option<&'static str> {
    for n in [&SMALL_FNET, &SMALL_CNET] {
        if name == n.stem {
            return Some(n.stem_pre);
        }
        for (block, pre) in n.blocks.iter().zip(&n.pre) {
            if let Some(i) = block[..4].iter().position(|&b| b == name) {
                return Some(pre[i]);
            }
        }
    }
    None
}

/// RAFT-small's `SmallEncoder`: `conv1` 7x7 stride 2 -> 32, then three layers of
/// two bottleneck blocks (32, 64 and 96 channels; the first block of layers 2
/// and 3 strides by 2 and has a 1x1 `downsample`), then `conv2` 1x1 -> `out`.
/// A bottleneck block is `relu(skip + relu(n(conv3(relu(n(conv2(relu(n(conv1(x))))))))))`
/// with `conv1` 1x1 -> planes / 4, `conv2` 3x3 (the stride), `conv3` 1x1 -> planes.
fn bottleneck_encoder(
    n: &'static BottleneckNames,
    runs: Runs,
    norm: Norm,
    out: usize,
    sink: Sink<'_>,
) {
    use Output::{Activation, Residual};
    sink(
        conv(n.stem, 3, 32, (7, 7), 2, 2, runs, Activation),
        Wiring::relu(&["image"]).normed(norm),
    );
    // (input channels, planes, stride, output divisor) per block.
    const BLOCKS: [(usize, usize, usize, usize); 6] = [
        (32, 32, 1, 2),
        (32, 32, 1, 2),
        (32, 64, 2, 4),
        (64, 64, 1, 4),
        (64, 96, 2, 8),
        (96, 96, 1, 8),
    ];
    for (i, &(cin, planes, stride, div)) in BLOCKS.iter().enumerate() {
        let b = &n.blocks[i];
        let input = if i == 0 {
            core::slice::from_ref(&n.stem)
        } else {
            slice_of(&n.blocks[i - 1], 4)
        };
        let q = planes / 4;
        let (one, three) = ((1, 1), (3, 3));
        let in_div = div / stride;
        sink(
            conv(b[0], cin, q, one, 1, in_div, runs, Activation),
            Wiring::relu(input).normed(norm),
        );
        sink(
            conv(b[1], q, q, three, stride, div, runs, Activation),
            Wiring::relu(slice_of(b, 0)).normed(norm),
        );
        let skip = if stride == 1 { input[0] } else { b[3] };
        if stride != 1 {
            sink(
                conv(b[3], cin, planes, one, stride, div, runs, Activation),
                Wiring::linear(input).normed(norm),
            );
        }
        sink(
            conv(b[2], q, planes, one, 1, div, runs, Residual),
            Wiring::relu(slice_of(b, 1))
                .normed(norm)
                .residual(skip, b[4]),
        );
    }
    sink(
        conv(n.out, 96, out, (1, 1), 1, 8, runs, Activation),
        Wiring::linear(slice_of(&n.blocks[5], 4)),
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
