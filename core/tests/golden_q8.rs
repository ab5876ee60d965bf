//! The q8 engine on the committed weights and input: the same output bits for
//! every kernel and on every target (this test also runs cross-compiled for
//! aarch64 under qemu in CI), the arena plan exact, and bad input refused with
//! typed errors. Fixtures: `fixtures/weights/tiny-q8.cdw`,
//! `fixtures/golden/scene_000042/{input.bin,q8.digest}` (`./scripts/fixtures`).

mod common;

use corrdepth_core::engine::{Input, NoTaps};
use corrdepth_core::fixture::{self, digest};
use corrdepth_core::geometry::{Cameras, Pose};
use corrdepth_core::spec::Spec;
use corrdepth_core::weights::{crc32, Aligned};
use corrdepth_core::{Engine, Error, Kernel, Precision};

static WEIGHTS: &Aligned<[u8]> = &Aligned(*include_bytes!("../../fixtures/weights/tiny-q8.cdw"));
static INPUT: &[u8] = include_bytes!("../../fixtures/golden/scene_000042/input.bin");
static DIGEST: &str = include_str!("../../fixtures/golden/scene_000042/q8.digest");

/// Cameras and images from `input.bin` ([`corrdepth_core::fixture`]).
fn input() -> (Cameras, Vec<&'static [u8]>) {
    let parsed = fixture::parse(INPUT).unwrap();
    (parsed.cameras, parsed.images.to_vec())
}

/// 16 bytes on a 16-byte boundary (`u128` is only 8-aligned on 32-bit Arm).
#[derive(Clone, Copy)]
#[repr(C, align(16))]
struct Block([u8; 16]);

#[test]
fn q8_output_is_bit_identical_for_every_kernel_and_target() {
    let (cams, imgs) = input();
    let want = u64::from_str_radix(DIGEST.trim(), 16).unwrap();
    for k in [Kernel::Scalar].into_iter().chain(common::simd_kernels()) {
        let mut e = Engine::new(&WEIGHTS.0).unwrap();
        e.set_kernel(k);
        let mut arena = vec![0u8; Engine::arena_len(e.spec(), e.precision())];
        let mut depth = vec![0.0f32; 160 * 128];
        let st = e
            .run(
                &mut arena,
                &Input {
                    images: &imgs,
                    cameras: &cams,
                },
                &mut depth,
                &mut NoTaps,
            )
            .unwrap();
        assert_eq!(
            digest(&depth),
            want,
            "{k:?}: q8 output differs from the committed digest"
        );
        assert!(depth.iter().all(|d| d.is_finite() && *d > 0.0));
        assert_eq!(st.arena_used, Engine::plan_len(e.spec(), e.precision()));
    }
}

/// A split run ([`corrdepth_core::engine::fork`]) with the sequential fork: the
/// committed digest on every target, the helper's views computed in its arena.
#[test]
fn a_split_run_gives_the_committed_digest() {
    use corrdepth_core::engine::fork::{Helper, Sequential};
    let (cams, imgs) = input();
    let want = u64::from_str_radix(DIGEST.trim(), 16).unwrap();
    let e = Engine::new(&WEIGHTS.0).unwrap();
    let mut arena = vec![0u8; Engine::arena_len(e.spec(), e.precision())];
    let mut helper_arena = vec![0u8; Helper::arena_len(e.spec(), e.precision())];
    let mut depth = vec![0.0f32; 160 * 128];
    let input = Input {
        images: &imgs,
        cameras: &cams,
    };
    let mut helper = Helper::new(&Sequential, &mut helper_arena);
    e.run_split(&mut arena, &mut helper, &input, &mut depth)
        .unwrap();
    assert_eq!(digest(&depth), want);
    assert!(helper_arena.iter().any(|&b| b != 0));
}

/// The budgets of the issue: tiny q8 arena <= 512 KiB, weights <= 640 KiB.
#[test]
fn tiny_q8_fits_the_budget() {
    let arena = Engine::arena_len(&Spec::TINY, Precision::Q8);
    assert!(arena <= 512 * 1024, "tiny q8 arena {arena} bytes");
    assert!(
        WEIGHTS.0.len() <= 640 * 1024,
        "tiny q8 weights {} bytes",
        WEIGHTS.0.len()
    );
    // The plan is a compile-time constant (firmware sizes its static with it).
    const _: usize = Engine::arena_len(&Spec::TINY, Precision::Q8);
}

/// The plan is exact: a run reaches exactly its end, leaves every byte past it
/// alone, and one byte less is refused with the size needed.
#[test]
fn arena_plan_is_exact() {
    let (cams, imgs) = input();
    let e = Engine::new(&WEIGHTS.0).unwrap();
    let need = Engine::arena_len(e.spec(), e.precision());
    let plan = Engine::plan_len(e.spec(), e.precision());
    let mut depth = vec![0.0f32; 160 * 128];
    let inp = Input {
        images: &imgs,
        cameras: &cams,
    };
    // Canary past the plan.
    let mut big = vec![0xA5u8; need + 4096];
    let st = e.run(&mut big, &inp, &mut depth, &mut NoTaps).unwrap();
    let lead = big.as_ptr().align_offset(16);
    assert_eq!(st.arena_used, plan);
    assert!(
        big[lead + plan..].iter().all(|&b| b == 0xA5),
        "bytes past the plan were written"
    );
    // One byte short of the plan (aligned start, so the lead-in is 0).
    let mut words = vec![Block([0; 16]); plan.div_ceil(16)];
    let bytes: &mut [u8] =
        unsafe { core::slice::from_raw_parts_mut(words.as_mut_ptr().cast(), plan - 1) };
    match e.run(bytes, &inp, &mut depth, &mut NoTaps) {
        Err(Error::ArenaTooSmall { needed, .. }) => assert_eq!(needed, need),
        other => panic!("expected ArenaTooSmall, got {other:?}"),
    }
    let ok: &mut [u8] = unsafe { core::slice::from_raw_parts_mut(words.as_mut_ptr().cast(), plan) };
    e.run(ok, &inp, &mut depth, &mut NoTaps).unwrap();
}

/// Re-signs a modified file (so that only the intended defect remains).
fn resign(mut b: Vec<u8>) -> Vec<u8> {
    let n = b.len();
    let c = crc32(&b[..n - 4]);
    b[n - 4..].copy_from_slice(&c.to_le_bytes());
    b
}

fn parse(b: &[u8]) -> Result<Engine<'_>, Error> {
    Engine::new(b)
}

fn aligned(b: Vec<u8>) -> Vec<Block> {
    let mut w = vec![Block([0; 16]); b.len().div_ceil(16)];
    let dst: &mut [u8] = unsafe { core::slice::from_raw_parts_mut(w.as_mut_ptr().cast(), b.len()) };
    dst.copy_from_slice(&b);
    w
}

fn with<R>(b: Vec<u8>, f: impl FnOnce(&[u8]) -> R) -> R {
    let n = b.len();
    let w = aligned(b);
    let s: &[u8] = unsafe { core::slice::from_raw_parts(w.as_ptr().cast(), n) };
    f(s)
}

fn what(e: Result<Engine<'_>, Error>) -> &'static str {
    match e {
        Err(Error::BadWeights { what, .. }) => what,
        Err(other) => panic!("expected BadWeights, got {other:?}"),
        Ok(_) => panic!("expected an error"),
    }
}

#[test]
fn bad_weights_files_are_typed_errors() {
    let good = WEIGHTS.0.to_vec();
    assert!(with(good.clone(), |b| parse(b).is_ok()));
    // Truncated (at several places).
    for cut in [10, 63, 2000, good.len() - 1] {
        let w = with(good[..cut].to_vec(), |b| what(parse(b)));
        assert!(
            w.contains("truncated") || w.contains("length"),
            "cut {cut}: {w}"
        );
    }
    // One flipped bit in the data: CRC.
    let mut c = good.clone();
    c[good.len() / 2] ^= 0x10;
    assert!(with(c, |b| what(parse(b))).contains("CRC"));
    // Wrong version (re-signed, so only the version is wrong).
    let mut v = good.clone();
    v[4] = 9;
    assert!(with(resign(v), |b| what(parse(b))).contains("version"));
    // Bad magic.
    let mut m = good.clone();
    m[0] = b'X';
    assert!(with(resign(m), |b| what(parse(b))).contains("magic"));
    // Another spec in the header: the tensors no longer match it.
    let mut s = good.clone();
    s[8 + 16] = s[8 + 16].wrapping_add(8); // hidden channels
    assert!(with(resign(s), |b| what(parse(b))).contains("shape"));
    // A valid file of another spec than the caller expects.
    assert!(with(good.clone(), |b| what(Engine::with_spec(b, &Spec::PAPER))).contains("spec"));
    // A missing tensor: rename the first table entry.
    let mut t = good.clone();
    t[64] = b'#';
    assert!(with(resign(t), |b| what(parse(b))).contains("missing"));
    // Misaligned buffer.
    let mut shifted = vec![0u8];
    shifted.extend_from_slice(&good);
    let w = aligned(shifted);
    let s: &[u8] =
        unsafe { core::slice::from_raw_parts(w.as_ptr().cast::<u8>().add(1), good.len()) };
    assert!(what(parse(s)).contains("16-byte"));
}

#[test]
fn bad_inputs_are_typed_errors() {
    let (cams, imgs) = input();
    let e = Engine::new(&WEIGHTS.0).unwrap();
    let mut arena = vec![0u8; Engine::arena_len(e.spec(), e.precision())];
    let mut depth = vec![0.0f32; 160 * 128];
    // An image of the wrong size.
    let short = &imgs[1][..imgs[1].len() - 3];
    let bad = [imgs[0], short, imgs[2]];
    let r = e.run(
        &mut arena,
        &Input {
            images: &bad,
            cameras: &cams,
        },
        &mut depth,
        &mut NoTaps,
    );
    assert!(matches!(r, Err(Error::BufferSize { .. })), "{r:?}");
    // Too few images.
    let r = e.run(
        &mut arena,
        &Input {
            images: &imgs[..2],
            cameras: &cams,
        },
        &mut depth,
        &mut NoTaps,
    );
    assert!(matches!(r, Err(Error::ViewCount { .. })), "{r:?}");
    // A depth buffer of the wrong size.
    let r = e.run(
        &mut arena,
        &Input {
            images: &imgs,
            cameras: &cams,
        },
        &mut depth[1..],
        &mut NoTaps,
    );
    assert!(matches!(r, Err(Error::BufferSize { .. })), "{r:?}");
    // NaN poses never get this far: the cameras refuse them.
    let mut m = [[0.0f32; 4]; 4];
    m[0][0] = f32::NAN;
    assert!(matches!(
        Pose::from_matrix(&m, 1),
        Err(Error::BadPose { view: 1, .. })
    ));
    // Degenerate geometry (all cameras at one place) still gives a finite depth.
    let k = cams.k_ref;
    let same = Cameras::new(
        k,
        &Pose::IDENTITY,
        &[(k, Pose::IDENTITY), (k, Pose::IDENTITY)],
    )
    .unwrap();
    e.run(
        &mut arena,
        &Input {
            images: &imgs,
            cameras: &same,
        },
        &mut depth,
        &mut NoTaps,
    )
    .unwrap();
    assert!(depth.iter().all(|d| d.is_finite() && *d > 0.0));
}
