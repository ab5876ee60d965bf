//! Quick start: the core API end to end on a tiny synthetic rig, in one arena.
//!
//! `cargo run --release -p corrdepth-core --example quickstart`
//!
//! Cameras at 160x128 are scaled to the 1/8 feature grid (20x16); a ground-truth
//! plane is reprojected into two source views (standing in for the flow network's
//! matches), triangulated back, and an int8 correlation pyramid per view is built
//! from feature maps and looked up at the reprojected points. On firmware the arena
//! is a `static [u8; ARENA_BYTES]`; here it is a heap vector of the same size.

use corrdepth_core::arena::bytes_for;
use corrdepth_core::corr::{
    self, build_scratch_len, lookup_fused, CorrPyramid, Fusion, Scales, Shape, ViewLookup,
};
use corrdepth_core::geometry::{
    reproject, triangulate_map, Cameras, Intrinsics, Pose, TriangulationConfig,
};
use corrdepth_core::{Arena, Error, Kernel};

/// Feature grid: 1/8 of 160x128, D = 64 channels.
const SHAPE: Shape = Shape {
    h: 16,
    w: 20,
    d: 64,
};
const VIEWS: usize = 2;
/// Reference rows per block in the pyramid build.
const ROWS: usize = 8;
/// The correlation stage with int8 pyramids, plus the triangulation outputs.
const PLAN: usize = corr::stage_bytes(SHAPE, VIEWS, ROWS, 1)
    + bytes_for(SHAPE.pixels(), 4)
    + bytes_for(SHAPE.pixels(), 1);
/// What to declare: the plan plus room to align the buffer's start.
const ARENA_BYTES: usize = Arena::required_len(PLAN);

fn main() -> Result<(), Error> {
    // Cameras: full-resolution intrinsics, camera-to-world poses.
    let k = Intrinsics::new(100.0, 100.0, 79.5, 63.5)?;
    let moved = |x: f32, yaw_deg: f32| {
        let (s, c) = yaw_deg.to_radians().sin_cos();
        Pose {
            r: [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]],
            t: [x, 0.02, 0.0],
        }
    };
    let cams = Cameras::new(
        k,
        &Pose::IDENTITY,
        &[(k, moved(0.10, 2.0)), (k, moved(-0.15, -3.0))],
    )?;
    let low = cams.scaled(8.0); // the one scaling rule: x_low = (x + 0.5) / 8 - 0.5

    let mut buf = vec![0u8; ARENA_BYTES];
    let mut arena = Arena::new(&mut buf);
    let (w, h, n) = (SHAPE.w, SHAPE.h, SHAPE.pixels());

    // A slanted plane, 1.5-2.8 m, as ground truth at 1/8 resolution.
    let gt: Vec<f32> = (0..n)
        .map(|i| 1.5 + (i % w) as f32 / w as f32 + 0.3 * (i / w) as f32 / h as f32)
        .collect();

    // Where each reference pixel lands in each source view.
    let mut coords: Vec<&mut [f32]> = Vec::new();
    let mut fronts: Vec<&mut [u8]> = Vec::new();
    for v in 0..VIEWS {
        let c = arena.alloc::<f32>("coords", 2 * n)?;
        let f = arena.alloc::<u8>("front", n)?;
        let in_front = reproject(Kernel::Simd, &gt, w, h, &low.k_ref, &low.sources[v], c, f)?;
        println!("view {}: {in_front}/{n} pixels in front", v + 1);
        coords.push(c);
        fronts.push(f);
    }

    // Triangulate the matches back to depth.
    let depth = arena.alloc::<f32>("depth", n)?;
    let flags = arena.alloc::<u8>("flags", n)?;
    let matches: Vec<&[f32]> = coords.iter().map(|c| &**c).collect();
    let cfg = TriangulationConfig::default();
    let stats = triangulate_map(
        Kernel::Simd,
        w,
        h,
        &low.k_ref,
        &low.sources,
        &matches,
        &cfg,
        depth,
        flags,
    )?;
    let worst = depth
        .iter()
        .zip(&gt)
        .map(|(d, g)| ((d - g) / g).abs())
        .fold(0.0f32, f32::max);
    println!(
        "triangulation: {} valid of {n}, worst relative error {worst:.2e}",
        stats.valid
    );

    // Correlation pyramids (int8, scales measured) and the fused r = 3 lookup.
    let feat = |seed: u32| -> Vec<f32> {
        (0..n * SHAPE.d)
            .map(|i| {
                ((i as u32 ^ seed).wrapping_mul(2_654_435_761) >> 8) as f32 / (1 << 24) as f32 - 0.5
            })
            .collect()
    };
    let e_ref = feat(1);
    let mut pyrs = [
        CorrPyramid::<i8>::alloc(&mut arena, SHAPE)?,
        CorrPyramid::<i8>::alloc(&mut arena, SHAPE)?,
    ];
    let scratch = arena.alloc::<f32>("build scratch", build_scratch_len(SHAPE, ROWS))?;
    for (v, p) in pyrs.iter_mut().enumerate() {
        p.build(
            &e_ref,
            &feat(2 + v as u32),
            Scales::Measure,
            Kernel::Simd,
            scratch,
        )?;
        println!("pyramid {}: int8 scale per level {:?}", v + 1, p.scales());
    }
    let out = arena.alloc::<f32>("lookup", corr::lookup_len(SHAPE))?;
    let views: Vec<ViewLookup<i8>> = (0..VIEWS)
        .map(|v| ViewLookup {
            pyramid: &pyrs[v],
            coords: &*coords[v],
            front: &*fronts[v],
        })
        .collect();
    lookup_fused(Kernel::Simd, &views, Fusion::Mean, out)?;
    println!(
        "lookup: {} values ({} per pixel); pixel 0, level 0, window centre = {:.4}",
        out.len(),
        corr::CHANNELS,
        out[24]
    );
    println!("arena: planned {PLAN} bytes, used {}", arena.used());
    assert_eq!(arena.used(), PLAN, "the const-fn plan must be exact");
    Ok(())
}
