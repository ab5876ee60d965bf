//! The families of network a spec can describe ([`Arch`]), their GRU
//! ([`GruKind`]) and the correlation pyramid's level rule ([`LevelRule`]).

/// The GRU cell of the update blocks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum GruKind {
    /// One 3x3 convolution per gate.
    Conv = 0,
    /// RAFT's separable GRU: a 1x5 then a 5x1 pass.
    SepConv = 1,
}

/// The family a spec's encoders and flow stage belong to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum Arch {
    /// The project's own (`tiny`, `paper`): encoders of plain residual blocks, the
    /// flow stage learnt here, pyramid levels by the pixel-centre rule
    /// `(c + 0.5) / 2^l - 0.5`.
    Plain = 0,
    /// RAFT-small's encoders and flow stage, layer for layer, so its published
    /// weights load unchanged ([`RAFT_SMALL_NAMES`](super::RAFT_SMALL_NAMES)): bottleneck blocks, instance
    /// normalisation in `fnet`, a second flow convolution `flow.menc.flow2`, the GRU
    /// input `[context, motion, flow]`, a 128-channel flow head, and RAFT's level
    /// rule `c / 2^l` (what the weights learnt; a deliberate departure from the
    /// project's convention, on this arch only). The depth stage reads its own
    /// hidden state and context from `depth.ctx`, a 1x1 on `cnet`'s 1/8 feature.
    RaftSmall = 1,
}

/// How a pyramid level's coordinates follow from level-0 coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LevelRule {
    /// `(c + 0.5) / 2^l - 0.5`: pixel centres of the finer level average into the
    /// coarser one's (the project's convention).
    PixelCentre,
    /// `c / 2^l`: RAFT's (`corr.py`), which its pretrained weights expect.
    Raft,
}

impl LevelRule {
    /// The level-`l` coordinate of level-0 coordinate `c` (`scale` = 2^l).
    #[inline]
    pub fn scale(self, c: f32, scale: f32) -> f32 {
        match self {
            LevelRule::PixelCentre => crate::geometry::scale_coord(c, scale),
            LevelRule::Raft => c / scale,
        }
    }
}
