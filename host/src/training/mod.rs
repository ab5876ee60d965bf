//! Everything training is, on either backend:
//! - [`step`]: the training examples, the loss and one candle step;
//! - [`optimiser`]: AdamW and the learning-rate schedule;
//! - [`data`]: the training mix of synthetic scenes and real tuples;
//! - [`supervision`]: ground-truth flow and low-resolution depth from depth and
//!   poses (the evaluation's parallax pooling uses it too);
//! - [`checkpoint`]: checkpoints with one commit point;
//! - `torch`: the libtorch backend (feature `torch`);
//! - [`run`]: one `corrdepth train` call ([`Options`]): start or resume, the
//!   example stream, the [`session`] loop with its validations
//!   ([`validation`]) and [`records`] (log.csv, val.csv, curve.png).
//!
//! The candle float reference network itself is [`crate::reference`]: inference
//! and the golden tests use it too.

pub mod checkpoint;
pub mod data;
pub mod optimiser;
pub mod options;
pub mod records;
pub mod run;
pub mod session;
pub mod step;
pub mod supervision;
#[cfg(feature = "torch")]
pub mod torch;
pub mod validation;

pub use options::{BackendOptions, MixOptions, Options};
pub use run::run;
