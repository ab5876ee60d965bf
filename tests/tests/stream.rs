//! The streaming API ([`corrdepth_core::engine::stream::Stream`]) against the
//! one-shot [`corrdepth_core::Engine::run`]: bit-identical depth at every
//! precision, including when the reference's features replace a source's slot,
//! and the ring's bookkeeping (eviction order, unknown sources, arena size).

use corrdepth_core::engine::stream::Stream;
use corrdepth_core::{Engine, Error, NoTaps, Precision};
use corrdepth_host::corenet::{AlignedBytes, CoreInput, CoreNet};
use corrdepth_host::export::export_float;
use corrdepth_host::reference::cameras;
use corrdepth_host::synth::{generate, SynthConfig};
use corrdepth_host::weights::Weights;
use std::path::Path;

fn fixture(name: &str) -> Vec<u8> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fixtures/weights")
        .join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The float export of the shipped weights and the committed f16 and q8 files.
fn files() -> Vec<(Precision, Vec<u8>)> {
    let w = Weights::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/weights/tiny.safetensors"),
    )
    .unwrap();
    vec![
        (Precision::F32, export_float(&w, Precision::F32).unwrap()),
        (Precision::F16, fixture("tiny-f16.cdw")),
        (Precision::Q8, fixture("tiny-q8.cdw")),
    ]
}

type Tuple = (Vec<Vec<u8>>, Vec<[f64; 4]>, Vec<[[f64; 4]; 4]>);

fn tuple(seed: u64) -> Tuple {
    let config = SynthConfig {
        width: 160,
        height: 128,
        sources: 2,
        supersample: 1,
    };
    let scene = generate(&config, 2_000_000 + seed);
    (
        scene.frames.iter().map(|f| f.rgb.clone()).collect(),
        scene.frames.iter().map(|f| f.k).collect(),
        scene.frames.iter().map(|f| f.pose).collect(),
    )
}

fn bits(depth: &[f32]) -> Vec<u32> {
    depth.iter().map(|d| d.to_bits()).collect()
}

#[test]
fn streaming_depth_equals_the_one_shot_run_bit_for_bit() {
    for (precision, file) in files() {
        let mut net = CoreNet::new(&file).unwrap();
        let bytes = AlignedBytes::new(&file);
        let engine = Engine::new(bytes.as_slice()).unwrap();
        assert_eq!(engine.precision(), precision);
        let spec = *engine.spec();
        let mut arena = vec![0u8; Stream::arena_len(&spec, precision, 2)];
        let mut stream = Stream::new(&engine, &mut arena, 2).unwrap();
        for seed in 0..2u32 {
            let (images, k, poses) = tuple(seed as u64);
            let input = CoreInput {
                images: images.iter().map(Vec::as_slice).collect(),
                k: k.clone(),
                poses: poses.clone(),
            };
            let (expected, _) = net.run(&input, &mut NoTaps).unwrap();
            // Frames 10s+1 and 10s+2 are the sources; the reference joins the ring
            // as 10s and replaces the older source (its slot is read, then written).
            let ids = [10 * seed + 1, 10 * seed + 2];
            stream.add(ids[0], &images[1]).unwrap();
            stream.add(ids[1], &images[2]).unwrap();
            let cams = cameras(&k, &poses).unwrap();
            let mut depth = vec![0f32; expected.len()];
            stream
                .estimate(
                    &images[0],
                    &cams,
                    &ids,
                    Some(10 * seed),
                    &mut depth,
                    &mut NoTaps,
                )
                .unwrap();
            assert_eq!(bits(&depth), bits(&expected), "{precision:?} seed {seed}");
            assert_eq!(stream.frames().collect::<Vec<_>>(), vec![ids[1], 10 * seed]);
            // The reference's cached features serve as a source in turn: the tuple
            // with the reference and the second source swapped.
            let swapped = CoreInput {
                images: vec![&images[2], &images[0], &images[1]],
                k: vec![k[2], k[0], k[1]],
                poses: vec![poses[2], poses[0], poses[1]],
            };
            let (expected, _) = net.run(&swapped, &mut NoTaps).unwrap();
            stream.add(ids[0], &images[1]).unwrap();
            let cams = cameras(&swapped.k, &swapped.poses).unwrap();
            stream
                .estimate(
                    &images[2],
                    &cams,
                    &[10 * seed, ids[0]],
                    None,
                    &mut depth,
                    &mut NoTaps,
                )
                .unwrap();
            assert_eq!(
                bits(&depth),
                bits(&expected),
                "{precision:?} seed {seed}, swapped"
            );
        }
    }
}

#[test]
fn the_ring_evicts_the_oldest_and_refuses_unknown_frames_and_small_arenas() {
    let file = fixture("tiny-q8.cdw");
    let bytes = AlignedBytes::new(&file);
    let engine = Engine::new(bytes.as_slice()).unwrap();
    let spec = *engine.spec();
    let needed = Stream::arena_len(&spec, Precision::Q8, 3);
    assert_eq!(
        needed - Engine::arena_len(&spec, Precision::Q8),
        3 * Stream::slot_bytes(&spec, Precision::Q8)
    );
    let mut small = vec![0u8; needed - 1];
    assert!(matches!(
        Stream::new(&engine, &mut small, 3),
        Err(Error::ArenaTooSmall { .. })
    ));
    let mut arena = vec![0u8; needed];
    assert!(Stream::new(&engine, &mut arena, 0).is_err());
    assert!(Stream::new(&engine, &mut arena, 17).is_err());
    let mut stream = Stream::new(&engine, &mut arena, 3).unwrap();
    let (images, k, poses) = tuple(0);
    for id in 1..=4 {
        stream.add(id, &images[0]).unwrap();
    }
    assert_eq!(stream.frames().collect::<Vec<_>>(), vec![2, 3, 4]);
    assert!(!stream.contains(1));
    // Re-adding a cached frame keeps its slot and the order.
    stream.add(3, &images[1]).unwrap();
    assert_eq!(stream.frames().collect::<Vec<_>>(), vec![2, 3, 4]);
    let cams = cameras(&k, &poses).unwrap();
    let mut depth = vec![0f32; 160 * 128];
    let unknown = stream.estimate(&images[0], &cams, &[1, 2], Some(9), &mut depth, &mut NoTaps);
    assert!(
        matches!(unknown, Err(Error::BadParameter { .. })),
        "{unknown:?}"
    );
    let one_view = stream.estimate(&images[0], &cams, &[2], None, &mut depth, &mut NoTaps);
    assert!(matches!(one_view, Err(Error::ViewCount { .. })));
    // A wrong-size image is refused before any slot changes.
    assert!(stream.add(5, &images[0][1..]).is_err());
    assert!(stream
        .estimate(
            &images[0][1..],
            &cams,
            &[2, 3],
            Some(6),
            &mut depth,
            &mut NoTaps
        )
        .is_err());
    assert_eq!(stream.frames().collect::<Vec<_>>(), vec![2, 3, 4]);
}
