//! What every section of the layer table is written with: one convolution
//! ([`conv`]), the sink the table hands each layer to, and name slices.

use super::edges::Wiring;
use super::{Layer, Output, Runs};

/// Builds [`Layer`]s: `(name, cin, cout, kernel (h, w), stride, out_div, runs, output)`.
#[allow(clippy::too_many_arguments)]
pub(super) const fn conv(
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

/// The one-element slice of `names[i]` (a static input list).
pub(super) fn slice_of(names: &'static [&'static str], i: usize) -> &'static [&'static str] {
    core::slice::from_ref(&names[i])
}
