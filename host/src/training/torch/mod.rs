//! The libtorch training backend (`--features torch`, `corrdepth train --backend torch`).
//!
//! The same network as the candle reference ([`crate::reference`]), op for op, built
//! from the same layer table and tensor names, on `tch` (libtorch): the forward pass
//! here ([`net`]), the loss, data-parallel gradients and AdamW in [`trainer`]. What
//! is not a tensor op is shared with the reference, not rewritten: the lookup's
//! bilinear taps ([`crate::reference::lookup_taps`]), the upsampling matrices
//! ([`crate::reference::up_matrix_values`]), the loss targets
//! ([`crate::training::step::loss_targets`]), and the core's triangulation and reprojection.
//! Weights and optimiser state convert to and from the candle [`crate::weights::Weights`]
//! and [`crate::training::optimiser::AdamW`], so checkpoints stay the same safetensors files and
//! everything downstream (validation, export, golden, firmware) is unchanged.
//!
//! # Precision
//! `Precision::F32` is the reference arithmetic (a test holds it to the candle
//! reference). `Precision::Bf16` runs every convolution in bfloat16 (inputs, weights
//! and bias cast, output cast back to f32; what CPU autocast does for convolutions),
//! while the correlation matmul, the lookup, the GRU gates and the loss stay f32.
//! libtorch's `autocast` is CUDA-only in `tch`, so the casts are explicit.

pub mod net;
pub mod trainer;

pub use net::{TorchNet, TorchOutput};
pub use tch;
pub use trainer::TorchTrainer;

/// Arithmetic of the convolutions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    /// f32 throughout.
    F32,
    /// bfloat16 convolutions, f32 elsewhere.
    Bf16,
}

/// `cpu` or `cuda` (the first GPU; untested here, the project's machines have none).
pub fn parse_device(s: &str) -> anyhow::Result<tch::Device> {
    match s {
        "cpu" => Ok(tch::Device::Cpu),
        "cuda" if tch::Cuda::is_available() => Ok(tch::Device::Cuda(0)),
        "cuda" => anyhow::bail!("--device cuda: libtorch sees no CUDA device on this machine"),
        o => anyhow::bail!("--device must be `cpu` or `cuda`, got `{o}`"),
    }
}
