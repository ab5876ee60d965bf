//! One convolution of the layer table ([`Layer`]): its shape, where it runs,
//! what it outputs, and its parameter and multiply-accumulate counts.

use super::Spec;

/// Where a layer runs, for counting multiply-accumulates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Runs {
    /// Once per image of every view (reference and sources): the feature encoder.
    PerImage,
    /// Once per inference, on the reference.
    Once,
    /// Once per source view and flow iteration.
    PerFlowStep,
    /// Once per depth iteration.
    PerDepthStep,
}

/// One convolution of the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layer {
    /// Tensor-name prefix; the weight is `{name}.weight` (`[cout, cin, kh, kw]`),
    /// the bias `{name}.bias` (`[cout]`).
    pub name: &'static str,
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel height.
    pub kh: usize,
    /// Kernel width.
    pub kw: usize,
    /// Stride (both axes).
    pub stride: usize,
    /// Output resolution divisor (1 = full input, 8 = 1/8).
    pub out_div: usize,
    /// How often it runs per inference.
    pub runs: Runs,
    /// How its output is stored in a q8 build.
    pub output: Output,
}

/// How a layer's output is stored in a q8 build (float builds keep every output
/// in the activation type). The engine and the exporter both read it from here.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Output {
    /// int8 activation, requantized with `{layer}.requant`.
    Activation,
    /// The second conv of a residual block: an int8 activation as above, then
    /// added to the block's input with the two multipliers of `{layer}.add`.
    Residual,
    /// int16 Q3.12 GRU gate pre-activation, requantized with `{layer}.requant`.
    Gate,
    /// f32 residual of a head (flow or log-depth), scaled by `{layer}.scale`.
    Head,
}

impl Layer {
    /// Weight and bias parameters (u64: no count overflows a 32-bit target).
    pub const fn params(&self) -> u64 {
        (self.cout as u64) * (self.cin as u64) * (self.kh as u64) * (self.kw as u64)
            + self.cout as u64
    }

    /// Multiply-accumulates of one application at `spec`'s input size (u64:
    /// `paper` needs about 1e12 per inference).
    pub const fn macs_once(&self, spec: &Spec) -> u64 {
        let div = if self.out_div == 0 { 1 } else { self.out_div };
        let px = (spec.width as u64 / div as u64) * (spec.height as u64 / div as u64);
        // Saturating: any spec the type can hold gives a count, never a wrap
        // (65535^2 pixels x 65535^2 channels x 7^2 taps is past u64).
        px.saturating_mul(self.cout as u64)
            .saturating_mul(self.cin as u64)
            .saturating_mul(self.kh as u64 * self.kw as u64)
    }

    /// Multiply-accumulates per inference.
    pub const fn macs(&self, spec: &Spec) -> u64 {
        let times = match self.runs {
            Runs::PerImage => spec.views as u64 + 1,
            Runs::Once => 1,
            Runs::PerFlowStep => spec.views as u64 * spec.flow_iters as u64,
            Runs::PerDepthStep => spec.depth_iters as u64,
        };
        self.macs_once(spec).saturating_mul(times)
    }

    /// The stage a layer belongs to: the part of its name before the first dot.
    pub fn stage(&self) -> &'static str {
        match self.name.find('.') {
            Some(i) => &self.name[..i],
            None => self.name,
        }
    }
}
