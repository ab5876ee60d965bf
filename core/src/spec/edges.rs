//! The graph's edges: what a layer reads (the values it concatenates), its
//! normalisation, relu and residual sum ([`Wiring`]).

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
    pub(super) const fn relu(inputs: &'static [&'static str]) -> Wiring {
        Wiring {
            inputs,
            norm: Norm::None,
            relu: true,
            skip: None,
        }
    }

    pub(super) const fn linear(inputs: &'static [&'static str]) -> Wiring {
        Wiring {
            relu: false,
            ..Wiring::relu(inputs)
        }
    }

    pub(super) const fn normed(self, norm: Norm) -> Wiring {
        Wiring { norm, ..self }
    }

    pub(super) const fn residual(self, skip: &'static str, block: &'static str) -> Wiring {
        Wiring {
            skip: Some((skip, block)),
            ..self
        }
    }
}
