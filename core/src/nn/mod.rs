//! Network kernels: convolution ([`conv`]), upsampling, residual add and GRU gate
//! arithmetic ([`ops`]), instance normalisation ([`norm`]), and the integer
//! formats of the q8 path ([`quant`]).
//!
//! Maps are HWC (channels innermost), row-major. Every kernel comes as a scalar
//! reference and (where it matters for speed) a SIMD version selected by
//! [`crate::kernel::Kernel`]; tests hold them together (q8 bit-exactly).

pub mod conv;
#[cfg(target_arch = "arm")]
pub(crate) mod dsp;
pub mod norm;
pub mod ops;
pub mod quant;

pub use conv::{conv_float, conv_q8, conv_scratch_len, ConvShape, FloatElem, Part, QOut};
pub use quant::Requant;
