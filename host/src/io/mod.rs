//! Files: the scene manifest ([`manifest`]), atomic writes ([`atomic`]), image
//! files ([`images`]), depth files ([`depth`]) and views ([`views`]).
//!
//! # Scene folder
//! ```text
//! scene/
//!   manifest.json
//!   frames/000.png        8-bit RGB
//!   frames/000.depth.npy  f32 depth in metres (or a 16-bit PNG with depth_scale)
//!   ...
//! ```
//! `manifest.json` (version 1):
//! ```json
//! { "version": 1, "width": 160, "height": 128, "seed": 42,
//!   "frames": [ { "image": "frames/000.png", "depth": "frames/000.depth.npy",
//!                 "depth_scale": 1.0, "k": [fx, fy, cx, cy],
//!                 "pose": [[r00, r01, r02, tx], [..], [..], [0, 0, 0, 1]] } ],
//!   "tuples": [ { "reference": 0, "sources": [1, 2, 3, 4] } ] }
//! ```
//! - Paths are relative to the manifest. `depth` may be absent (no ground truth).
//! - Depth in metres = stored value * `depth_scale` (1.0 for `.npy` float depth,
//!   0.001 for millimetre PNGs as in ScanNet/TUM). 0 or non-finite = no value.
//! - `k` in pixels at the image's resolution, pixel centres at integers.
//! - `pose` is camera-to-world, row-major.
//! - Optional per frame: `depth_invalid` (a stored value meaning no depth, e.g. 65535
//!   in 7-Scenes) and `depth_k` (the depth map's own intrinsics when its size differs
//!   from the image's, as in ScanNet exports), `depth_range` (`[near, far]` metres:
//!   ground truth outside counts as no value, a set's evaluation range).
//! - Optional `skipped`: the dataset frames `corrdepth import` left out, each with
//!   its name and the reason.
//! - `corrdepth import` writes manifests whose paths point at a dataset's original
//!   files, relative to the manifest, instead of copying them (absolute paths are
//!   read too).
//! - `seed` is present for synthetic scenes only.

pub mod atomic;
pub mod depth;
pub mod images;
pub mod manifest;
pub mod views;

pub use atomic::*;
pub use depth::*;
pub use images::*;
pub use manifest::*;
pub use views::*;
