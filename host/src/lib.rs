//! # corrdepth-host
//!
//! The std side of corrdepth, and the `corrdepth` command line (`src/main.rs`,
//! `src/cli/`). By what the modules hold:
//! - scenes and data: [`synth`] (the synthetic scene generator: CPU ray caster,
//!   exact depth), [`scene`] (writing scenes), [`io`] (manifests, image and depth
//!   loaders, fitting a view to the network's size, atomic writes), [`datasets`]
//!   (real-capture loaders and tuple selection);
//! - networks: [`reference`](mod@reference) (the candle float reference, with autograd),
//!   [`ops`] (the candle operations it shares with RAFT),
//!   [`weights`] (safetensors weights and spec metadata), [`raft`] (RAFT and
//!   RAFT-small as published), [`corenet`] (the core engine run from the host),
//!   [`export`] (safetensors to core weights files, q8 calibration);
//! - training: [`training`] (the candle training step, the data mix, supervision,
//!   checkpoints, and the libtorch backend behind the feature `torch`);
//! - evaluation: [`metrics`], [`accuracy`] (`eval --compare`), [`demon_table`],
//!   [`parallax`], [`plane_sweep`], [`pipeline`] (estimate one tuple and write its
//!   outputs), [`golden`] (golden stage tensors), [`bench`](mod@bench) (timing: whole
//!   network and per tap);
//! - video and 3D: [`video`] (keyframes), [`stream`] (a frame ring that owns its
//!   engine), [`split`] (one inference on two threads), [`fusion`] (TSDF, meshes);
//! - pictures and reports: [`viz`], [`report`] (the generated sections of the
//!   documents), [`firmware`] (building and running the firmware under QEMU).

pub mod accuracy;
pub mod bench;
pub mod corenet;
pub mod datasets;
pub mod demon_table;
pub mod export;
pub mod firmware;
pub mod fusion;
pub mod golden;
pub mod io;
pub mod metrics;
pub mod ops;
pub mod parallax;
pub mod pipeline;
pub mod plane_sweep;
pub mod progress;
pub mod raft;
pub mod reference;
pub mod report;
pub mod rng;
pub mod scene;
pub mod split;
pub mod stream;
pub mod synth;
pub mod training;
pub mod video;
pub mod viz;
pub mod weights;

pub use corrdepth_core as core;
pub use rng::random_features;
