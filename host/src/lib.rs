//! # corrdepth-host
//!
//! The std side of corrdepth:
//! - [`synth`]: the synthetic scene generator (CPU ray caster, exact depth), and
//!   [`scene`]: writing scenes to folders;
//! - [`io`]: the scene manifest, image / depth / `.npy` loaders, fitting a view to
//!   a network input size, atomic writes;
//! - [`metrics`]: AbsRel, Abs, SqRel, RMSE, δ thresholds;
//! - [`viz`]: colour-mapped depth pictures with a scale bar;
//! - [`accuracy`]: the comparison table of `corrdepth eval --compare` (networks and
//!   baselines on the same tuples, error per refinement iteration);
//! - [`raft`]: RAFT's own optical flow (pretrained checkpoints) and the "RAFT flow +
//!   triangulation" baseline;
//! - [`demon_table`]: our `eval --compare` rows on DeMoN's test sets beside the
//!   paper's published table;
//! - [`report`]: the generated sections of `BENCHMARKS.md` (firmware output, ELF sizes);
//! - the `corrdepth` command line (`src/main.rs`).
//!
//! The float reference network follows (see the issues); the benchmark comparing
//! the core's correlation volume with `candle-core` lives in `benches/`.

pub mod accuracy;
pub mod checkpoint;
pub mod corenet;
pub mod datasets;
pub mod demon_table;
pub mod export;
pub mod firmware;
pub mod fusion;
pub mod golden;
pub mod io;
pub mod metrics;
pub mod parallax;
pub mod pipeline;
pub mod plane_sweep;
pub mod profile;
pub mod raft;
pub mod reference;
pub mod report;
pub mod rng;
pub mod scene;
pub mod supervision;
pub mod synth;
#[cfg(feature = "torch")]
pub mod torch;
pub mod train;
pub mod training_data;
pub mod video;
pub mod viz;
pub mod weights;

pub use corrdepth_core as core;
pub use rng::random_features;
