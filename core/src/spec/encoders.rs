//! The layer table's encoders: the plain feature and context encoders of
//! `tiny` and `paper`, and RAFT-small's bottleneck encoders of `small`.

use super::builder::{conv, slice_of, Sink};
use super::edges::{Norm, Wiring};
use super::{Output, Runs, Spec};

/// A plain encoder's layer and value names (see the module docs).
pub(super) struct PlainNames {
    layers: [&'static str; 10],
    /// The blocks b1, b2, b3.
    blocks: [&'static str; 3],
}

pub(super) const PLAIN_FNET: PlainNames = PlainNames {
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

pub(super) const PLAIN_CNET: PlainNames = PlainNames {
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
pub(super) fn plain_encoder(
    s: &Spec,
    n: &'static PlainNames,
    runs: Runs,
    out: usize,
    sink: Sink<'_>,
) {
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

/// A bottleneck encoder's names: `conv1`, per block (layer1.0, layer1.1, ...,
/// layer3.1) its `conv1`..`conv3`, `downsample.0` and the block, then `conv2`;
/// and the values of its normalised convolutions before their normalisation
/// (`{layer}.pre`: the stem's, then per block those of `conv1`..`conv3` and
/// `downsample.0`).
pub(super) struct BottleneckNames {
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

pub(super) const SMALL_FNET: BottleneckNames = bottleneck_names!("fnet");

pub(super) const SMALL_CNET: BottleneckNames = bottleneck_names!("cnet");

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
pub(super) fn bottleneck_encoder(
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
