//! Everything training is, on either backend:
//! - [`step`]: the training examples, the loss, AdamW and one candle step;
//! - [`data`]: the training mix of synthetic scenes and real tuples;
//! - [`supervision`]: ground-truth flow and low-resolution depth from depth and
//!   poses (the evaluation's parallax pooling uses it too);
//! - [`checkpoint`]: checkpoints with one commit point;
//! - `torch`: the libtorch backend (feature `torch`).
//!
//! The candle float reference network itself is [`crate::reference`]: inference
//! and the golden tests use it too. The loop that runs a training session is
//! `corrdepth train`'s (`src/cli/train.rs`).

pub mod checkpoint;
pub mod data;
pub mod step;
pub mod supervision;
#[cfg(feature = "torch")]
pub mod torch;
