//! # corrdepth-core
//!
//! `#![no_std]`, heap-free multi-view depth estimation from all-pairs correlations
//! (the method of *Exploiting Correspondences with All-pairs Correlations for
//! Multi-view Depth Estimation*; the conventions are in the repository's docs/architecture.md).
//!
//! - [`geometry`]: intrinsics, camera-to-world poses, relative poses, the one
//!   resolution-scaling rule, reprojection of a depth map, closed-form multi-view
//!   triangulation with validity flags.
//! - [`corr`]: the all-pairs correlation pyramid (f32, f16 or int8 storage) and the
//!   radius-3 lookup with fusion over views.
//! - [`arena`]: caller-owned memory and the `const fn` sizes to plan it.
//! - [`spec`]: the network specification (`tiny`, `paper`) and its layer table.
//! - [`engine`]: the network over one arena, one module per stage.
//! - [`fixture`]: the golden fixture's input format and the depth digest.
//!
//! Every kernel exists twice, selected by [`Kernel`]: a portable scalar reference
//! and a SIMD version (`wide`, which picks its instructions at compile time: 256-bit
//! AVX2/FMA when built for x86-64-v3 as this workspace's `.cargo/config.toml` does,
//! 2x128-bit SSE2 on a default x86-64 build, NEON on aarch64, and its portable
//! fallback elsewhere). The q8 dot products have a third, [`Kernel::SimdDot`]:
//! aarch64's int8 `SDOT`, which the caller selects after detecting the CPU feature
//! (the core cannot ask the CPU). Tests hold each SIMD kernel to its scalar
//! reference. Nothing here panics on bad input: every public function returns
//! [`Error`].
#![no_std]
#![forbid(unsafe_op_in_unsafe_fn)]
#![warn(missing_docs)]
// Index loops are the clearest form for the scalar reference kernels.
#![allow(clippy::needless_range_loop)]

// The crate README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;

pub mod arena;
pub mod corr;
pub mod engine;
pub mod error;
pub mod fixture;
pub mod geometry;
pub mod kernel;
pub mod nn;
pub mod spec;
pub mod weights;

pub use arena::Arena;
pub use engine::{Engine, Input, NoTaps, RunStats, Tap, TapData, Taps};
pub use error::Error;
pub use kernel::{DotProduct, Kernel};
pub use weights::{Precision, WeightsFile};
