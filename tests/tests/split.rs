//! One inference on two threads ([`corrdepth_core::engine::fork`]): the split run
//! against the one-thread run, bit for bit, at every precision and for both
//! specs, with the core's sequential fork and the host's threads, one-shot and
//! streamed; and the helper arena's size check.

use corrdepth_core::engine::fork::{Fork, Helper, Sequential};
use corrdepth_core::engine::stream::Stream;
use corrdepth_core::engine::Input;
use corrdepth_core::{Engine, Error, NoTaps, Precision};
use corrdepth_host::corenet::AlignedBytes;
use corrdepth_host::export::export_float;
use corrdepth_host::reference::cameras;
use corrdepth_host::split::Threads;
use corrdepth_host::synth::{generate, SynthConfig};
use corrdepth_host::weights::Weights;
use std::path::Path;

fn fixtures() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/weights"))
}

/// Every core file the tests split: tiny at three precisions, small in q8.
fn files() -> Vec<(&'static str, Vec<u8>)> {
    let read = |name: &str| std::fs::read(fixtures().join(name)).unwrap();
    let tiny = Weights::load(&fixtures().join("tiny.safetensors")).unwrap();
    vec![
        ("tiny f32", export_float(&tiny, Precision::F32).unwrap()),
        ("tiny f16", read("tiny-f16.cdw")),
        ("tiny q8", read("tiny-q8.cdw")),
        ("small q8", read("small-q8.cdw")),
    ]
}

/// A rendered tuple at 160x128 (both specs' size): images, K, poses.
type Tuple = (Vec<Vec<u8>>, Vec<[f64; 4]>, Vec<[[f64; 4]; 4]>);

fn tuple(seed: u64) -> Tuple {
    let config = SynthConfig {
        width: 160,
        height: 128,
        sources: 2,
        supersample: 1,
    };
    let scene = generate(&config, 3_000_000 + seed);
    (
        scene.frames.iter().map(|f| f.rgb.clone()).collect(),
        scene.frames.iter().map(|f| f.k).collect(),
        scene.frames.iter().map(|f| f.pose).collect(),
    )
}

/// Runs the helper's job first: the split's result must not depend on the order.
struct Reversed;

impl Fork for Reversed {
    fn join(&self, here: &mut dyn FnMut(), there: &mut (dyn FnMut() + Send)) {
        there();
        here();
    }
}

fn bits(depth: &[f32]) -> Vec<u32> {
    depth.iter().map(|d| d.to_bits()).collect()
}

#[test]
fn a_split_run_equals_the_one_thread_run_bit_for_bit() {
    let (images, k, poses) = tuple(0);
    let cams = cameras(&k, &poses).unwrap();
    let views: Vec<&[u8]> = images.iter().map(Vec::as_slice).collect();
    let input = Input {
        images: &views,
        cameras: &cams,
    };
    let forks: [(&str, &dyn Fork); 3] = [
        ("sequential", &Sequential),
        ("reversed", &Reversed),
        ("threads", &Threads),
    ];
    for (name, file) in files() {
        let bytes = AlignedBytes::new(&file);
        let engine = Engine::new(bytes.as_slice()).unwrap();
        let (spec, precision) = (*engine.spec(), engine.precision());
        let mut arena = vec![0u8; Engine::arena_len(&spec, precision)];
        let mut expected = vec![0f32; 160 * 128];
        let one = engine
            .run(&mut arena, &input, &mut expected, &mut NoTaps)
            .unwrap();
        assert!(expected.iter().all(|d| d.is_finite() && *d > 0.0), "{name}");
        for (fork_name, fork) in forks {
            // Garbage in both arenas: nothing may depend on what they held.
            arena.fill(0xa5);
            let mut helper_arena = vec![0x5au8; Helper::arena_len(&spec, precision)];
            let mut helper = Helper::new(fork, &mut helper_arena);
            let mut depth = vec![0f32; 160 * 128];
            let split = engine
                .run_split(&mut arena, &mut helper, &input, &mut depth)
                .unwrap();
            assert_eq!(bits(&depth), bits(&expected), "{name}, {fork_name}");
            assert_eq!(split.arena_used, one.arena_used, "{name}, {fork_name}");
            assert_eq!(
                split.triangulation.valid, one.triangulation.valid,
                "{name}, {fork_name}"
            );
            // The helper did its share in its own arena.
            assert!(
                helper_arena.iter().any(|&b| b != 0x5a),
                "{name}, {fork_name}"
            );
        }
    }
}

#[test]
fn a_split_stream_estimate_equals_the_one_thread_estimate() {
    for (name, file) in files() {
        let bytes = AlignedBytes::new(&file);
        let engine = Engine::new(bytes.as_slice()).unwrap();
        let (spec, precision) = (*engine.spec(), engine.precision());
        let (images, k, poses) = tuple(1);
        let cams = cameras(&k, &poses).unwrap();
        let mut depths = Vec::new();
        for split in [false, true] {
            let mut arena = vec![0u8; Stream::arena_len(&spec, precision, 3)];
            let mut stream = Stream::new(&engine, &mut arena, 3).unwrap();
            stream.add(1, &images[1]).unwrap();
            stream.add(2, &images[2]).unwrap();
            let mut depth = vec![0f32; 160 * 128];
            if split {
                let mut helper_arena = vec![0u8; Helper::arena_len(&spec, precision)];
                let mut helper = Helper::new(&Threads, &mut helper_arena);
                let run = stream.estimate_split(
                    &mut helper,
                    &images[0],
                    &cams,
                    &[1, 2],
                    Some(0),
                    &mut depth,
                );
                run.unwrap();
            } else {
                let run =
                    stream.estimate(&images[0], &cams, &[1, 2], Some(0), &mut depth, &mut NoTaps);
                run.unwrap();
            }
            // The reference joined the ring either way.
            assert_eq!(stream.frames().collect::<Vec<_>>(), vec![1, 2, 0], "{name}");
            depths.push(bits(&depth));
        }
        assert_eq!(depths[0], depths[1], "{name}");
    }
}

#[test]
fn a_helper_arena_one_byte_short_is_refused_with_the_size_needed() {
    let file = std::fs::read(fixtures().join("tiny-q8.cdw")).unwrap();
    let bytes = AlignedBytes::new(&file);
    let engine = Engine::new(bytes.as_slice()).unwrap();
    let spec = *engine.spec();
    let (images, k, poses) = tuple(2);
    let cams = cameras(&k, &poses).unwrap();
    let views: Vec<&[u8]> = images.iter().map(Vec::as_slice).collect();
    let input = Input {
        images: &views,
        cameras: &cams,
    };
    let needed = Helper::arena_len(&spec, Precision::Q8);
    let mut arena = vec![0u8; Engine::arena_len(&spec, Precision::Q8)];
    // One byte short of the plan from the first aligned byte, whatever the
    // allocation's alignment.
    let mut short = vec![0u8; needed];
    let lead = short.as_ptr().align_offset(corrdepth_core::arena::ALIGN);
    let plan = Engine::plan_len(&spec, Precision::Q8);
    let mut helper = Helper::new(&Sequential, &mut short[..lead + plan - 1]);
    let mut depth = vec![0f32; 160 * 128];
    let error = engine.run_split(&mut arena, &mut helper, &input, &mut depth);
    match error {
        Err(Error::ArenaTooSmall {
            buffer,
            needed: n,
            available,
        }) => {
            assert!(buffer.starts_with("helper arena"), "{buffer}");
            assert_eq!((n, available), (needed, lead + plan - 1));
        }
        other => panic!("{other:?}"),
    }
    // The depth buffer was not touched.
    assert!(depth.iter().all(|&d| d == 0.0));
}
