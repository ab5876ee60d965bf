//! The network specification: plain data that travels in the weights file, and the
//! one description of the architecture built from it.
//!
//! There is one spec type (here) and one table of layers ([`graph`]: each
//! convolution with its [`Wiring`], the values it concatenates as input, its
//! normalisation, relu and residual sum); the host's float reference and torch
//! backend interpret the encoders and the flow stage's motion encoder from it, and
//! the parameter and multiply-accumulate counts, the safetensors tensor names and
//! the core's weights file all derive from it, so the network is described once.
//!
//! # Architecture (the design's "The network", per spec)
//! Channels in brackets are `tiny`'s. All convolutions have a bias and "same" zero
//! padding (`k / 2`). [`Arch::Plain`] specs (`tiny`, `paper`) have no
//! normalisation (folded into the convolutions at export). [`Arch::RaftSmall`]
//! (`small`) replaces steps 1 and 3 by RAFT-small's layers (see [`Arch`] and
//! `table.rs`, `encoders.rs`), with instance normalisation in `fnet`: a deliberate departure
//! from "normalisation folded at export", since instance statistics depend on the
//! image; the core engine does not run that arch yet (it returns an error).
//!
//! 1. Feature encoder `fnet` (shared by all views) and context encoder `cnet`
//!    (reference only), the same shape with separate weights: `stem` 3x3 stride 2
//!    (7x7 for `paper`) 3 -> e0 \[12\], residual block `b1` (two 3x3, e0), `down2` 3x3
//!    stride 2 -> e1 \[20\], block `b2`, `down3` 3x3 stride 2 -> e2 \[32\], block `b3`,
//!    `out` 1x1. `fnet.out`: e2 -> D \[64\]. `cnet.out`: e2 -> hidden + context
//!    \[24 + 24\] = F3; F1 = output of `cnet.b1` (1/2), F2 = output of `cnet.b2` (1/4).
//!    A residual block is `x + relu(conv2(relu(conv1(x))))`, then relu.
//! 2. Correlation pyramid per source view ([`crate::corr`]).
//! 3. Flow initialisation per source view, RAFT-style at 1/8: `flow.ctx` 1x1 on
//!    cnet's 1/8 feature -> flow hidden (tanh) \[24\] + flow context (relu) \[16\];
//!    per iteration: motion encoder `flow.menc.corr` 1x1 196 -> \[32\], `flow.menc.flow`
//!    7x7 2 -> \[8\], `flow.menc.out` 3x3 -> motion - 2 \[22\], concatenated with the
//!    flow (2); GRU `flow.gru` over [motion, flow context]; head `flow.head.conv1`
//!    3x3 -> hidden, `flow.head.conv2` 3x3 -> 2 (flow residual). Then closed-form
//!    triangulation over all views ([`crate::geometry::triangulate_map`]).
//! 4. Depth refinement, per iteration: reproject, look up and fuse; correlation
//!    encoder `depth.cenc.conv1` 1x1 196 -> \[32\], `depth.cenc.conv2` 3x3 -> \[24\];
//!    depth encoder `depth.denc.conv1` 3x3 1 -> \[8\], `depth.denc.conv2` 3x3 -> \[8\];
//!    GRU `depth.gru` over [cenc, denc, context]; head `depth.head.conv1` 3x3 ->
//!    hidden, `depth.head.conv2` 3x3 -> 1.
//! 5. Upsampling, three 2x stages `up.s1` (1/8 -> 1/4, fuses F2), `up.s2` (-> 1/2,
//!    F1), `up.s3` (-> 1/1, the image): input [log-depth, upsampled feature
//!    (F3 for s1, the previous stage's fused feature after), the scale's feature],
//!    `fuse1` 3x3 -> u [16, 12, 8], `fuse2` 3x3 -> u, head `head1` 3x3 -> u / 2,
//!    `head2` 3x3 -> 1 (log-depth residual).
//!
//! The correlation encoder's first convolution is 1x1 as in RAFT's motion encoder
//! (the paper says "two 3x3"); a 3x3 over 196 channels would cost `tiny` 85k
//! parameters and 27M multiply-accumulates per iteration.
//!
//! GRU: `ConvGru` (tiny) has `convz`, `convr`, `convq`, each 3x3 over
//! [hidden, input] -> hidden; `SepConvGru` (paper, RAFT) has a 1x5 pass
//! (`convz1`, `convr1`, `convq1`) then a 5x1 pass (`convz2`, `convr2`, `convq2`).

mod arch;
mod builder;
mod edges;
mod encoders;
mod layer;
mod table;
pub use arch::{Arch, GruKind, LevelRule};
pub use edges::{Norm, Wiring};
pub use encoders::pre_norm_value;
pub use layer::{Layer, Output, Runs};
use table::each_layer;
pub use table::{
    for_each_layer, graph, layer, layers, wiring, MAX_LAYERS, RAFT_SMALL_ENC, RAFT_SMALL_MOTION,
    RAFT_SMALL_NAMES,
};

use crate::error::Error;

/// A network specification. All sizes are channels unless stated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Spec {
    /// Input width, pixels (a multiple of 8).
    pub width: u16,
    /// Input height, pixels (a multiple of 8).
    pub height: u16,
    /// Source views.
    pub views: u8,
    /// Stem kernel size (3 or 7).
    pub stem_k: u8,
    /// Encoder channels at 1/2, 1/4, 1/8.
    pub enc: [u16; 3],
    /// Correlation feature channels `D`.
    pub feat: u16,
    /// Depth GRU hidden channels (tanh part of F3).
    pub hidden: u16,
    /// Depth GRU context channels (relu part of F3).
    pub context: u16,
    /// Flow GRU hidden channels.
    pub flow_hidden: u16,
    /// Flow GRU context channels.
    pub flow_context: u16,
    /// Motion encoder: correlation, flow and output channels (output includes the 2 flow channels).
    pub motion: [u16; 3],
    /// Depth refinement: correlation encoder channels (conv1, conv2).
    pub cenc: [u16; 2],
    /// Depth encoder channels (conv1, conv2).
    pub denc: [u16; 2],
    /// Upsampler channels at 1/4, 1/2, 1/1.
    pub up: [u16; 3],
    /// Flow-initialisation iterations.
    pub flow_iters: u8,
    /// Depth-refinement iterations.
    pub depth_iters: u8,
    /// GRU cell.
    pub gru: GruKind,
    /// Encoder and flow-stage family.
    pub arch: Arch,
}

impl Spec {
    /// The firmware spec: 160x128, 2 source views, <= 600k parameters, <= 500M
    /// multiply-accumulates per inference.
    pub const TINY: Spec = Spec {
        width: 160,
        height: 128,
        views: 2,
        stem_k: 3,
        enc: [12, 20, 32],
        feat: 64,
        hidden: 24,
        context: 24,
        flow_hidden: 24,
        flow_context: 16,
        motion: [32, 8, 24],
        cenc: [32, 24],
        denc: [8, 8],
        up: [16, 12, 8],
        flow_iters: 3,
        depth_iters: 4,
        gru: GruKind::Conv,
        arch: Arch::Plain,
    };

    /// The paper's size: 640x480, 4 source views, RAFT-basic widths, 12 + 12 iterations.
    pub const PAPER: Spec = Spec {
        width: 640,
        height: 480,
        views: 4,
        stem_k: 7,
        enc: [64, 128, 192],
        feat: 256,
        hidden: 192,
        context: 192,
        flow_hidden: 128,
        flow_context: 128,
        motion: [256, 192, 128],
        cenc: [256, 192],
        denc: [128, 64],
        up: [128, 64, 32],
        flow_iters: 12,
        depth_iters: 12,
        gru: GruKind::SepConv,
        arch: Arch::Plain,
    };

    /// RAFT-small's encoders and flow stage ([`Arch::RaftSmall`], loaded from its
    /// published weights) with the paper's depth refinement and upsampling on top,
    /// at 160x128 with 2 source views. 8 flow iterations keep it within the 6.5 G
    /// multiply-accumulates of 15 frames/s on a 2-core host (RAFT-small's update
    /// costs about 280 M per iteration and source at a 20x16 grid).
    pub const SMALL: Spec = Spec {
        width: 160,
        height: 128,
        views: 2,
        stem_k: 7,
        enc: RAFT_SMALL_ENC,
        feat: 128,
        hidden: 64,
        context: 32,
        flow_hidden: 96,
        flow_context: 64,
        motion: RAFT_SMALL_MOTION,
        cenc: [64, 48],
        denc: [16, 16],
        up: [32, 24, 16],
        flow_iters: 8,
        depth_iters: 4,
        gru: GruKind::Conv,
        arch: Arch::RaftSmall,
    };

    /// How the pyramid levels are addressed.
    pub const fn level_rule(&self) -> LevelRule {
        match self.arch {
            Arch::Plain => LevelRule::PixelCentre,
            Arch::RaftSmall => LevelRule::Raft,
        }
    }

    /// The names of `cnet`'s features at 1/2, 1/4 and 1/8 (F1, F2 and the input of
    /// the GRUs' context convolutions) and of its output.
    pub const fn context_taps(&self) -> [&'static str; 4] {
        match self.arch {
            Arch::Plain => ["cnet.b1", "cnet.b2", "cnet.b3", "cnet.out"],
            Arch::RaftSmall => [
                "cnet.layer1.1",
                "cnet.layer2.1",
                "cnet.layer3.1",
                "cnet.conv2",
            ],
        }
    }

    /// The name of `fnet`'s output (the correlation features).
    pub const fn feature_output(&self) -> &'static str {
        match self.arch {
            Arch::Plain => "fnet.out",
            Arch::RaftSmall => "fnet.conv2",
        }
    }

    /// The layers whose outputs, split into `tanh` hidden state and `relu`
    /// context, start the depth stage's GRU and the flow stage's (in that order).
    pub const fn state_sources(&self) -> [&'static str; 2] {
        match self.arch {
            Arch::Plain => ["cnet.out", "flow.ctx"],
            Arch::RaftSmall => ["depth.ctx", "cnet.conv2"],
        }
    }

    /// Hidden channels of the flow head (`flow.head.conv1`'s output): the flow
    /// GRU's width, or RAFT-small's 128.
    pub const fn flow_head(&self) -> usize {
        match self.arch {
            Arch::Plain => self.flow_hidden as usize,
            Arch::RaftSmall => table::RAFT_SMALL_HEAD,
        }
    }

    /// Output channels of the flow stage's convolutions of the flow itself
    /// (`flow.menc.flow`, then `flow.menc.flow2` or 0 where there is none).
    pub const fn flow_aux(&self) -> [usize; 2] {
        let first = self.motion[1] as usize;
        match self.arch {
            Arch::Plain => [first, 0],
            Arch::RaftSmall => [first, table::RAFT_SMALL_FLOW2],
        }
    }

    /// Width at 1/8 resolution.
    pub const fn low_w(&self) -> usize {
        self.width as usize / 8
    }

    /// Height at 1/8 resolution.
    pub const fn low_h(&self) -> usize {
        self.height as usize / 8
    }

    /// Pixels of the 1/8 grid.
    pub const fn low_pixels(&self) -> usize {
        self.low_w() * self.low_h()
    }

    /// Checks the spec for consistency.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |what| Err(Error::BadParameter { what });
        if self.width == 0
            || self.height == 0
            || !self.width.is_multiple_of(8)
            || !self.height.is_multiple_of(8)
        {
            return bad("spec input size must be non-zero multiples of 8");
        }
        if self.views == 0 || self.views as usize > crate::geometry::MAX_SOURCE_VIEWS {
            return bad("spec source views must be 1..=4");
        }
        if self.stem_k != 3 && self.stem_k != 7 {
            return bad("spec stem kernel must be 3 or 7");
        }
        let chans = [
            self.enc[0],
            self.enc[1],
            self.enc[2],
            self.feat,
            self.hidden,
            self.context,
            self.flow_hidden,
            self.flow_context,
            self.motion[0],
            self.motion[1],
            self.cenc[0],
            self.cenc[1],
            self.denc[0],
            self.denc[1],
            self.up[0],
            self.up[1],
            self.up[2],
        ];
        if chans.contains(&0) || self.motion[2] < 3 || self.up.iter().any(|&u| u < 2) {
            return bad(
                "spec channel counts must be positive (motion output >= 3, upsampler >= 2)",
            );
        }
        if self.arch == Arch::RaftSmall
            && (self.stem_k != 7
                || self.enc != RAFT_SMALL_ENC
                || self.feat != 128
                || self.flow_hidden != 96
                || self.flow_context != 64
                || self.motion != RAFT_SMALL_MOTION
                || self.gru != GruKind::Conv)
        {
            return bad("spec of arch raft-small must keep RAFT-small's widths (stem 7, enc 32 64 96, feat 128, flow 96 + 64, motion 96 64 82, conv GRU)");
        }
        if self.flow_iters == 0 || self.depth_iters == 0 {
            return bad("spec iteration counts must be positive");
        }
        if self.width > MAX_SIDE || self.height > MAX_SIDE {
            return bad("spec input size above MAX_SIDE (2048) on a side");
        }
        if chans.iter().any(|&c| c > MAX_CHANNELS) {
            return bad("spec channel count above MAX_CHANNELS (1024)");
        }
        if !self.fits_address_space() {
            return bad("spec too large for this target's address space (correlation pyramids)");
        }
        Ok(())
    }

    /// Whether the arena plan of this spec fits the target's address space, so
    /// that no plan arithmetic can wrap: the pyramids dominate the arena (4 bytes
    /// per entry at f32, `views x n x (n + n/3 + 1)` entries for `n` pixels at
    /// 1/8), and they must fit a quarter of `usize`, leaving headroom for the
    /// other buffers and for channel counts up to [`MAX_CHANNELS`] at sides up to
    /// [`MAX_SIDE`]. Computed in u64 (saturating), so it is itself exact.
    pub const fn fits_address_space(&self) -> bool {
        let n = (self.width as u64 / 8) * (self.height as u64 / 8);
        let entries = n.saturating_mul(n + n / 3 + 1);
        let pyramids = entries.saturating_mul(self.views as u64).saturating_mul(4);
        self.width <= MAX_SIDE && self.height <= MAX_SIDE && pyramids <= (usize::MAX / 4) as u64
    }
}

/// The largest input side a spec may have (pixels; `paper` is 640x480).
pub const MAX_SIDE: u16 = 2048;

/// The largest channel count of any layer of a spec.
pub const MAX_CHANNELS: u16 = 1024;

/// Channels of value `name` in `spec` (a layer's output, a residual block's, or
/// one of the pipeline values listed at [`Wiring`]); `None` for an unknown name.
pub fn value_channels(spec: &Spec, name: &str) -> Option<usize> {
    let fixed = match name {
        "image" => Some(3),
        "flow.corr" | "depth.corr" => Some(crate::corr::CHANNELS),
        "flow" => Some(2),
        "logd" | "up.s1.logd" | "up.s2.logd" | "up.s3.logd" => Some(1),
        "flow.hidden" => Some(spec.flow_hidden as usize),
        "flow.context" => Some(spec.flow_context as usize),
        "depth.hidden" => Some(spec.hidden as usize),
        "depth.context" => Some(spec.context as usize),
        _ => None,
    };
    if fixed.is_some() {
        return fixed;
    }
    let mut found = None;
    each_layer(spec, &mut |l, w| {
        let block = w.skip.map(|(_, b)| b);
        if l.name == name || block == Some(name) {
            found = Some(l.cout);
        }
    });
    found
}

/// Total parameters of `spec`.
pub fn param_count(spec: &Spec) -> u64 {
    layers(spec).iter().map(|l| l.params()).sum()
}

/// Multiply-accumulates of the convolutions per inference (the correlation volume
/// adds `views * (hw/64)^2 * D`, see [`corr_macs`]).
pub fn conv_macs(spec: &Spec) -> u64 {
    layers(spec).iter().map(|l| l.macs(spec)).sum()
}

/// Multiply-accumulates of the correlation volumes per inference.
pub const fn corr_macs(spec: &Spec) -> u64 {
    let n = (spec.low_w() * spec.low_h()) as u64;
    spec.views as u64 * n * n * spec.feat as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [Spec; 3] = [Spec::TINY, Spec::PAPER, Spec::SMALL];

    /// Every layer's inputs exist, and their channels add up to its `cin`; every
    /// layer consumed before it is made is a pipeline value, not a layer.
    #[test]
    fn wiring_adds_up() {
        for s in ALL {
            let g = graph(&s);
            for (i, (l, w)) in g.iter().enumerate() {
                let sum: usize = w
                    .inputs
                    .iter()
                    .map(|v| value_channels(&s, v).unwrap_or_else(|| panic!("{}: no {v}", l.name)))
                    .sum();
                assert_eq!(sum, l.cin, "{:?} {}: inputs {:?}", s.arch, l.name, w.inputs);
                if let Some((skip, _)) = w.skip {
                    assert_eq!(value_channels(&s, skip), Some(l.cout), "{} skip", l.name);
                }
                for v in w.inputs {
                    let later = g.iter().skip(i).any(|(m, _)| m.name == *v);
                    let gru = l.output == Output::Gate;
                    assert!(!later || gru, "{} reads {v} before it is made", l.name);
                }
            }
        }
    }

    /// The RAFT-small part of `small` has exactly the published checkpoint's
    /// 990,162 parameters (its norms have none), and the flow-stage names of
    /// [`RAFT_SMALL_NAMES`] are layers of it.
    #[test]
    fn small_holds_raft_small() {
        let s = Spec::SMALL;
        let raft: u64 = layers(&s)
            .iter()
            .filter(|l| {
                l.name.starts_with("fnet.") || l.name.starts_with("cnet.") || l.stage() == "flow"
            })
            .map(|l| l.params())
            .sum();
        assert_eq!(raft, 990_162);
        for (_, ours) in RAFT_SMALL_NAMES {
            assert!(layer(&s, ours).is_some(), "{ours}");
        }
        let flow = layers(&s).iter().filter(|l| l.stage() == "flow").count();
        assert_eq!(flow, RAFT_SMALL_NAMES.len());
        let wrong = Spec { feat: 64, ..s };
        assert!(wrong.validate().is_err());
        let macs = conv_macs(&s) + corr_macs(&s);
        assert!(macs <= 6_500_000_000, "small needs {macs} MACs");
    }

    #[test]
    fn budgets() {
        for s in ALL {
            s.validate().unwrap();
        }
        let tiny_params = param_count(&Spec::TINY);
        let tiny_macs = conv_macs(&Spec::TINY) + corr_macs(&Spec::TINY);
        assert!(tiny_params <= 600_000, "tiny has {tiny_params} parameters");
        assert!(tiny_macs <= 500_000_000, "tiny needs {tiny_macs} MACs");
        let paper = param_count(&Spec::PAPER);
        assert!(
            (10_000_000..=13_000_000).contains(&paper),
            "paper has {paper} parameters"
        );
    }

    #[test]
    fn sizes_past_the_limits_are_refused() {
        let huge = Spec {
            width: 65528,
            height: 65528,
            ..Spec::TINY
        };
        assert!(huge.validate().is_err());
        let wide = Spec {
            feat: 4096,
            ..Spec::TINY
        };
        assert!(wide.validate().is_err());
        let largest = Spec {
            width: MAX_SIDE,
            height: MAX_SIDE,
            ..Spec::TINY
        };
        // 2048x2048, 2 views: 256x256 at 1/8, pyramids of 2 x 65536 x 87382 x 4
        // bytes = 45.8 GB: fine on 64-bit, refused on 32-bit targets.
        assert_eq!(largest.validate().is_ok(), usize::BITS == 64);
        // The arena size never wraps: past the address space it is usize::MAX (on
        // 32-bit targets this spec's plan is 45.8e9 bytes, which used to wrap to
        // 2,851,754,895), and within it at least the level-0 correlations (one byte each at q8).
        use crate::engine::stream::Stream;
        use crate::{Engine, Precision};
        for p in [Precision::F32, Precision::F16, Precision::Q8] {
            let len = Engine::arena_len(&largest, p);
            if usize::BITS == 64 {
                assert!(len as u64 > 2 * 65536 * 65536, "{p:?}: {len}");
            } else {
                assert_eq!(len, usize::MAX, "{p:?}");
                assert_eq!(Stream::arena_len(&largest, p, 2), usize::MAX);
                assert_eq!(Engine::plan_len(&largest, p), usize::MAX);
            }
            assert_eq!(Engine::arena_len(&huge, p), usize::MAX);
            assert_eq!(Stream::arena_len(&huge, p, 16), usize::MAX);
        }
    }

    /// A spec within the pyramid guard whose other buffers pass 2^32 bytes
    /// (864x648 with 1024-channel upsampling stages, f32: 4.7 GB; its pyramids
    /// need 0.8 GB) gets
    /// `usize::MAX` on 32-bit targets, where its plan would wrap to a small size
    /// without the saturating plan arithmetic; on 64-bit its exact size.
    #[test]
    fn plans_past_usize_saturate() {
        use crate::engine::stream::Stream;
        use crate::{Engine, Precision};
        let big = Spec {
            width: 864,
            height: 648,
            up: [1024; 3],
            ..Spec::TINY
        };
        assert!(big.validate().is_ok());
        let len = Engine::arena_len(&big, Precision::F32);
        if usize::BITS == 32 {
            assert_eq!(len, usize::MAX);
            assert_eq!(Stream::arena_len(&big, Precision::F32, 2), usize::MAX);
        } else {
            assert!(len as u64 > u32::MAX as u64, "{len}");
        }
    }

    /// The count is exact where it fits (tiny's stem by hand) and saturates, never
    /// wraps or panics, for the largest spec the type can hold.
    #[test]
    fn macs_are_exact_or_saturate() {
        let s = Spec::TINY;
        let stem = layer(&s, "fnet.stem").unwrap();
        let by_hand = (s.width as u64 / stem.out_div.max(1) as u64)
            * (s.height as u64 / stem.out_div.max(1) as u64)
            * stem.cout as u64
            * stem.cin as u64
            * (stem.kh as u64 * stem.kw as u64);
        assert_eq!(stem.macs_once(&s), by_hand);
        assert_eq!(stem.macs(&s), by_hand * (s.views as u64 + 1));
        let huge = Spec {
            width: u16::MAX,
            height: u16::MAX,
            enc: [u16::MAX; 3],
            feat: u16::MAX,
            hidden: u16::MAX,
            views: u8::MAX,
            flow_iters: u8::MAX,
            depth_iters: u8::MAX,
            ..Spec::TINY
        };
        assert!(layers(&huge).iter().any(|l| l.macs(&huge) == u64::MAX));
    }

    #[test]
    fn layer_finds_each_table_entry() {
        for s in ALL {
            let all = layers(&s);
            assert!(all.len() < MAX_LAYERS);
            for l in all.iter() {
                assert_eq!(layer(&s, l.name).map(|x| x.cin), Some(l.cin));
            }
            assert!(layer(&s, "no.such.layer").is_none());
        }
    }

    #[test]
    fn names_are_unique() {
        for s in ALL {
            let l = layers(&s);
            for (i, a) in l.iter().enumerate() {
                assert!(
                    l.iter().skip(i + 1).all(|b| b.name != a.name),
                    "{} twice",
                    a.name
                );
            }
        }
    }
}
