//! Fuzz harnesses: one function per `cargo fuzz` target (`fuzz/fuzz_targets/`),
//! also replayed as ordinary tests (`tests/tests/fuzz_corpus.rs`).
//!
//! Each harness takes arbitrary bytes, turns them into calls of the public API
//! and checks what the API promises: **no panic on any input**, a typed error
//! for malformed input, and the documented properties of what comes back (the
//! arena use equals the plan, a finite positive depth for valid cameras and the
//! shipped weights, the bit-identical kernels agree bit for bit). A failed check
//! panics, which is what the fuzzer reports.
//!
//! | target | exercises |
//! |---|---|
//! | [`cdw`] | `WeightsFile::parse` and `Engine::new` on the bytes as given, then with the length field and CRC repaired (so mutations reach the table and tensor checks); a parsed file small enough runs the engine once |
//! | [`engine_inputs`] | `Engine::run` with the shipped `tiny-q8.cdw`: view counts, image, depth and arena sizes, arena alignment, intrinsics and poses (NaN, infinities, degenerate rotations), validated through `Cameras::new` or built directly |
//! | [`safetensors`] | `corrdepth_host::weights::Weights::from_bytes`; accepted weights round-trip and export to a core file the engine accepts |
//! | [`manifest`] | the scene manifest: `serde_json` + `Manifest::validate` against `Manifest::load` on a file, then the tuples' cameras and `View::fit` |
//! | [`lookup`] | the correlation pyramid: `CorrPyramid::{new, from_parts, build, build_q8, value}`, `sample_{scalar, simd, patch}`, `lookup_{fused, pixel, pixel_with}` for f32, f16 and int8 storage and both kernels |
//!
//! Inputs are decoded with [`Reader`], which yields zeros once the bytes run out,
//! and every decoder maps zero bytes to the ordinary, valid case: the empty input
//! is a well-formed call, and each byte the fuzzer adds moves one choice away
//! from it.

use corrdepth_core::arena::ALIGN;
use corrdepth_core::corr::{
    accumulate_patch, accumulate_scalar, build_q8_scratch_len, build_scratch_len, lookup_fused,
    lookup_pixel, lookup_pixel_with, sample_patch, sample_scalar, sample_simd, CorrElem,
    CorrPyramid, Fusion, Scales, Shape, ViewLookup, CHANNELS, LEVELS,
};
use corrdepth_core::geometry::{Cameras, Intrinsics, Pose, SourceView, MAX_SOURCE_VIEWS};
use corrdepth_core::nn::Requant;
use corrdepth_core::spec::{layers, Spec};
use corrdepth_core::weights::{crc32, Aligned, WeightsFile, HEADER};
use corrdepth_core::{Engine, Error, Input, Kernel, NoTaps, Precision};
use corrdepth_host::corenet::AlignedBytes;
use half::f16;
use std::sync::OnceLock;

/// How far an input got.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Outcome {
    /// Refused by the first check (parse or validation error).
    Rejected,
    /// Accepted by the first check, then refused or stopped by a later one (or
    /// not run because it is too large to run quickly).
    Accepted,
    /// Went all the way (the engine ran, the loader and everything after it
    /// succeeded), but the depth was not finite and positive everywhere (weights
    /// or cameras the harness does not hold to that).
    RanNonFinite,
    /// Went all the way.
    Ran,
}

/// The shipped q8 weights (16-byte aligned, as the engine requires).
static TINY_Q8: &Aligned<[u8]> = &Aligned(*include_bytes!("../../fixtures/weights/tiny-q8.cdw"));

/// Runs whose spec exceeds these limits stop after `Engine::new` (a spec's
/// image size does not change its weights, so a small file can name a huge one).
const MAX_RUN_PIXELS: usize = 64 * 64;
/// Arena limit of a fuzzed run, bytes.
const MAX_RUN_ARENA: usize = 64 << 20;
/// Multiply-accumulate limit of a fuzzed run.
const MAX_RUN_MACS: u64 = 40_000_000;

// ---------------------------------------------------------------------------
// Byte decoding
// ---------------------------------------------------------------------------

/// Reads values from fuzz bytes; zeros once the bytes run out.
pub struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    /// Reads `data` from its start.
    pub fn new(data: &'a [u8]) -> Self {
        Reader { data, pos: 0 }
    }

    /// The next byte (0 past the end).
    pub fn u8(&mut self) -> u8 {
        let b = self.data.get(self.pos).copied().unwrap_or(0);
        self.pos = self.pos.saturating_add(1);
        b
    }

    /// The next byte as a signed value.
    pub fn i8(&mut self) -> i8 {
        self.u8() as i8
    }

    /// Little-endian u16.
    pub fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }

    /// Little-endian u32.
    pub fn u32(&mut self) -> u32 {
        u32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()])
    }

    /// Any f32, biased to the values that break arithmetic: a tag byte picks a
    /// special value (NaN, infinities, zeros, extremes, subnormals), a small
    /// value `i8 / 4`, or the raw bits of the next four bytes. Tag 0 gives 0.
    pub fn f32_any(&mut self) -> f32 {
        const SPECIAL: [f32; 16] = [
            0.0,
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            -0.0,
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            1e-45,
            1e20,
            -1e20,
            1e7,
            -1e7,
            0.5,
            -3.5,
            1.0,
        ];
        match self.u8() {
            t @ 0..=15 => SPECIAL[t as usize],
            16..=159 => self.i8() as f32 / 4.0,
            160..=191 => self.i8() as f32 * 1e3,
            _ => f32::from_bits(self.u32()),
        }
    }

    /// A length that is `correct` unless the tag byte says otherwise (0, one
    /// short, one or more over, half, or a large value).
    pub fn len(&mut self, correct: usize) -> usize {
        match self.u8() {
            0..=191 => correct,
            192..=207 => 0,
            208..=223 => correct.saturating_sub(1),
            224..=239 => correct + 1 + self.u8() as usize,
            240..=247 => correct / 2,
            _ => self.u16() as usize,
        }
    }
}

// ---------------------------------------------------------------------------
// Shared helpers
// ---------------------------------------------------------------------------

/// A textured RGB8 image (`w x h`, HWC), different for each `seed`.
fn texture(w: usize, h: usize, seed: u8) -> Vec<u8> {
    let s = seed as usize;
    let mut v = Vec::with_capacity(3 * w * h);
    for y in 0..h {
        for x in 0..w {
            let a = (x * 7 + y * 13 + s * 5) ^ (x * y + s);
            v.push(a as u8);
            v.push((((x + s) * 3) ^ (y * 5)) as u8);
            v.push((((x / 4 + y / 4 + s) % 2) * 200 + 20) as u8);
        }
    }
    v
}

/// A 16-byte aligned, zeroed buffer of `len` bytes starting `misalign` bytes past
/// a boundary: `(storage, start)`.
fn arena_buf(len: usize, misalign: usize) -> (Vec<u8>, usize) {
    let buf = vec![0u8; len + 2 * ALIGN];
    let start = buf.as_ptr().align_offset(ALIGN) + misalign % ALIGN;
    (buf, start)
}

/// Cameras for a run at `w x h` with `views` sources: intrinsics `0.9 w`, the
/// reference at the origin, source `i` translated `0.05 i` metres along x.
fn plain_cameras(w: usize, h: usize, views: usize) -> Result<Cameras, Error> {
    let (wf, hf) = (w as f32, h as f32);
    let k = Intrinsics::new(0.9 * wf, 0.9 * wf, (wf - 1.0) / 2.0, (hf - 1.0) / 2.0)?;
    let sources: Vec<(Intrinsics, Pose)> = (1..=views)
        .map(|i| {
            let mut p = Pose::IDENTITY;
            p.t = [0.05 * i as f32, 0.01 * i as f32, 0.0];
            (k, p)
        })
        .collect();
    Cameras::new(k, &Pose::IDENTITY, &sources)
}

/// Whether `spec` is small enough to run in a fuzz iteration.
fn runnable(spec: &Spec, precision: Precision) -> bool {
    let px = spec.width as usize * spec.height as usize;
    let macs = layers(spec)
        .iter()
        .fold(0u64, |a, l| a.saturating_add(l.macs(spec)));
    px <= MAX_RUN_PIXELS
        && macs <= MAX_RUN_MACS
        && Engine::arena_len(spec, precision) <= MAX_RUN_ARENA
}

/// Runs `engine` once on textured images and [`plain_cameras`], with an arena
/// of exactly the planned size (and checks that one byte less is refused).
fn run_once(engine: &Engine<'_>) -> Outcome {
    let s = *engine.spec();
    let p = engine.precision();
    if !runnable(&s, p) {
        return Outcome::Accepted;
    }
    let (w, h, views) = (s.width as usize, s.height as usize, s.views as usize);
    let images: Vec<Vec<u8>> = (0..=views).map(|i| texture(w, h, i as u8 * 40)).collect();
    let refs: Vec<&[u8]> = images.iter().map(|v| v.as_slice()).collect();
    let Ok(cams) = plain_cameras(w, h, views) else {
        return Outcome::Accepted;
    };
    let input = Input {
        images: &refs,
        cameras: &cams,
    };
    let mut depth = vec![0.0f32; w * h];
    let plan = Engine::plan_len(&s, p);
    // One byte less than the plan, on a boundary: refused with the size needed.
    let (mut short, start) = arena_buf(plan - 1, 0);
    let r = engine.run(
        &mut short[start..start + plan - 1],
        &input,
        &mut depth,
        &mut NoTaps,
    );
    assert!(
        matches!(r, Err(Error::ArenaTooSmall { .. })),
        "an arena one byte short of the plan gave {r:?}"
    );
    let len = Engine::arena_len(&s, p);
    let (mut buf, start) = arena_buf(len, 3);
    match engine.run(
        &mut buf[start..start + len],
        &input,
        &mut depth,
        &mut NoTaps,
    ) {
        Ok(stats) => {
            assert_eq!(stats.arena_used, plan, "arena use differs from the plan");
            if depth.iter().all(|d| d.is_finite() && *d > 0.0) {
                Outcome::Ran
            } else {
                Outcome::RanNonFinite
            }
        }
        Err(_) => Outcome::Accepted,
    }
}

// ---------------------------------------------------------------------------
// cdw
// ---------------------------------------------------------------------------

/// The `.cdw` parser and engine construction; a file that parses (as given, or
/// with its length field and CRC repaired) and is small enough runs once.
pub fn cdw(data: &[u8]) -> Outcome {
    // As given: aligned, and one byte off a boundary (refused, never read).
    let aligned = AlignedBytes::new(data);
    let given = WeightsFile::parse(aligned.as_slice());
    let mut off = vec![0u8; data.len() + 1];
    off[1..].copy_from_slice(data);
    let off = AlignedBytes::new(&off);
    let misaligned = &off.as_slice()[1..];
    assert!(
        WeightsFile::parse(misaligned).is_err(),
        "a weights buffer off a 16-byte boundary was accepted"
    );
    let _ = Engine::new(misaligned);
    let mut best = match given {
        Ok(f) => {
            check_table(&f);
            engine_outcome(aligned.as_slice())
        }
        Err(_) => Outcome::Rejected,
    };
    // Repaired: the length field and the CRC made consistent, so that mutations
    // of the table and the tensors get past the checksum.
    if data.len() >= HEADER + 4 {
        let mut fixed = data.to_vec();
        let n = fixed.len();
        fixed[60..64].copy_from_slice(&(n as u32).to_le_bytes());
        let crc = crc32(&fixed[..n - 4]);
        fixed[n - 4..].copy_from_slice(&crc.to_le_bytes());
        if fixed != data {
            let fixed = AlignedBytes::new(&fixed);
            let o = match WeightsFile::parse(fixed.as_slice()) {
                Ok(f) => {
                    check_table(&f);
                    engine_outcome(fixed.as_slice())
                }
                Err(_) => Outcome::Rejected,
            };
            best = best.max(o);
        }
    }
    best
}

/// Reads every entry of a parsed file back through the typed accessors.
fn check_table(f: &WeightsFile<'_>) {
    assert!(f.entry(f.len()).is_err());
    for i in 0..f.len() {
        let t = f.entry(i).expect("an entry that parse() checked");
        let found = f.find(t.name).expect("a name from the table");
        assert_eq!(found.data.len(), found.len() * found.dtype.size());
        let n = t.len();
        let _ = f.typed::<f32>(t.name, "fuzz", n);
        let _ = f.typed::<f16>(t.name, "fuzz", n);
        let _ = f.typed::<i8>(t.name, "fuzz", n);
        let _ = f.typed::<i16>(t.name, "fuzz", n);
        let _ = f.typed::<i32>(t.name, "fuzz", n);
        let _ = f.typed::<f32>(t.name, "fuzz", n.wrapping_add(1));
        let _ = f.scale(t.name, "fuzz");
    }
}

fn engine_outcome(bytes: &[u8]) -> Outcome {
    match Engine::new(bytes) {
        Ok(mut e) => {
            let spec = *e.spec();
            assert!(Engine::with_spec(bytes, &spec).is_ok());
            let mut other = spec;
            other.views = if spec.views == 1 { 2 } else { 1 };
            assert!(Engine::with_spec(bytes, &other).is_err());
            // Alternate the kernels by the file's length.
            if bytes.len() % 2 == 1 {
                e.set_kernel(Kernel::Scalar);
            }
            run_once(&e).max(Outcome::Accepted)
        }
        Err(_) => Outcome::Accepted,
    }
}

// ---------------------------------------------------------------------------
// engine_inputs
// ---------------------------------------------------------------------------

/// The engine over the shipped q8 weights with `kernel` (parsed once: the CRC
/// over 257 KB would otherwise dominate an iteration).
fn q8_engine(kernel: Kernel) -> &'static Engine<'static> {
    static E: [OnceLock<Engine<'static>>; 2] = [OnceLock::new(), OnceLock::new()];
    E[(kernel == Kernel::Scalar) as usize].get_or_init(|| {
        let mut e = Engine::new(&TINY_Q8.0).expect("the shipped tiny-q8.cdw");
        e.set_kernel(kernel);
        e
    })
}

/// Bytes [`engine_inputs`] reads per image, per view's intrinsics and per
/// view's pose when no flag adds any (for building seeds).
pub const ENGINE_BYTES: (usize, usize, usize) = (2, 5, 7);

/// Intrinsics for a `w x h` view. Tag byte: 0..=127 plausible (focal length and
/// principal point moved by the next bytes), 128..=191 every field arbitrary,
/// 192..=255 one field arbitrary.
fn intrinsics(r: &mut Reader<'_>, w: usize, h: usize) -> Intrinsics {
    let (wf, hf) = (w as f32, h as f32);
    let tag = r.u8();
    let mut k = Intrinsics {
        fx: wf * (0.9 + r.i8() as f32 / 160.0),
        fy: wf * (0.9 + r.i8() as f32 / 160.0),
        cx: (wf - 1.0) / 2.0 + r.i8() as f32 / 4.0,
        cy: (hf - 1.0) / 2.0 + r.i8() as f32 / 4.0,
    };
    match tag {
        0..=127 => {}
        128..=191 => {
            k = Intrinsics {
                fx: r.f32_any(),
                fy: r.f32_any(),
                cx: r.f32_any(),
                cy: r.f32_any(),
            }
        }
        _ => {
            let v = r.f32_any();
            match tag % 4 {
                0 => k.fx = v,
                1 => k.fy = v,
                2 => k.cx = v,
                _ => k.cy = v,
            }
        }
    }
    k
}

/// Rodrigues' rotation of the axis-angle vector `a` (radians), in f64.
fn rotation(a: [f64; 3]) -> [[f64; 3]; 3] {
    let t = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    if t < 1e-12 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let (x, y, z) = (a[0] / t, a[1] / t, a[2] / t);
    let (s, c) = t.sin_cos();
    let v = 1.0 - c;
    [
        [c + x * x * v, x * y * v - z * s, x * z * v + y * s],
        [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
        [z * x * v - y * s, z * y * v + x * s, c + z * z * v],
    ]
}

/// A camera-to-world matrix for view `i`. Tag byte: 0..=127 plausible (a small
/// rotation and a translation near `(0.05 i, 0.01 i, 0)`), 128..=159 the
/// identity (no baseline), 160..=191 plausible with one entry arbitrary,
/// 192..=223 a rotation scaled near the tolerance or mirrored, 224..=255 an
/// arbitrary translation.
fn pose_matrix(r: &mut Reader<'_>, i: usize) -> [[f32; 4]; 4] {
    let tag = r.u8();
    let a = [
        r.i8() as f64 * 0.004,
        r.i8() as f64 * 0.004,
        r.i8() as f64 * 0.004,
    ];
    let t = [
        0.05 * i as f64 + r.i8() as f64 * 0.004,
        0.01 * i as f64 + r.i8() as f64 * 0.004,
        r.i8() as f64 * 0.004,
    ];
    let rot = rotation(a);
    let mut m = [[0.0f32; 4]; 4];
    for row in 0..3 {
        for col in 0..3 {
            m[row][col] = rot[row][col] as f32;
        }
        m[row][3] = t[row] as f32;
    }
    m[3] = [0.0, 0.0, 0.0, 1.0];
    match tag {
        0..=127 => {}
        128..=159 => {
            m = [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ]
        }
        160..=191 => {
            let e = r.u8() as usize % 16;
            m[e / 4][e % 4] = r.f32_any();
        }
        192..=223 => {
            if tag.is_multiple_of(2) {
                let s = 1.0 + r.i8() as f32 * 2e-5;
                for row in m.iter_mut().take(3) {
                    for v in row.iter_mut().take(3) {
                        *v *= s;
                    }
                }
            } else {
                for v in m[0].iter_mut().take(3) {
                    *v = -*v;
                }
            }
        }
        _ => {
            m[0][3] = r.f32_any();
            m[1][3] = r.f32_any();
            m[2][3] = r.f32_any();
        }
    }
    m
}

fn pose_unchecked(m: &[[f32; 4]; 4]) -> Pose {
    Pose {
        r: [
            [m[0][0], m[0][1], m[0][2]],
            [m[1][0], m[1][1], m[1][2]],
            [m[2][0], m[2][1], m[2][2]],
        ],
        t: [m[0][3], m[1][3], m[2][3]],
    }
}

/// `Engine::run` with the shipped q8 weights on inputs decoded from `data`:
/// kernel, view and source counts, each image's length, intrinsics and poses
/// (validated by `Cameras::new`, or put into `Cameras` directly), the depth
/// buffer's length, the arena's length and alignment.
///
/// The first byte holds flags: bits 0 and 7 both set the scalar kernels (ten
/// times slower than SIMD in a fuzzing build, so a quarter of the inputs), bit
/// 1 unvalidated cameras, bit 2 an image count from the next byte, bit 3 a
/// source count from the next byte. Then per image a length tag and a pattern
/// seed, per view intrinsics ([`ENGINE_BYTES`]), per view a pose, a depth length
/// tag and an arena tag.
pub fn engine_inputs(data: &[u8]) -> Outcome {
    let mut r = Reader::new(data);
    let flags = r.u8();
    let kernel = if flags & 0x81 == 0x81 {
        Kernel::Scalar
    } else {
        Kernel::Simd
    };
    let eng = q8_engine(kernel);
    let s = *eng.spec();
    let p = eng.precision();
    let (w, h, views) = (s.width as usize, s.height as usize, s.views as usize);
    // Unvalidated cameras: `Cameras` has public fields, so a caller can skip
    // `Cameras::new`; the engine must still not panic.
    let direct = flags & 2 != 0;
    let n_img = if flags & 4 != 0 {
        r.u8() as usize % 6
    } else {
        views + 1
    };
    let n_src = if flags & 8 != 0 {
        r.u8() as usize % (MAX_SOURCE_VIEWS + 2)
    } else {
        views
    };
    let img_px = 3 * w * h;
    let images: Vec<Vec<u8>> = (0..n_img)
        .map(|i| {
            let len = r.len(img_px);
            let seed = r.u8().wrapping_add(40 * i as u8);
            let mut v = texture(w, h, seed);
            v.resize(len, seed);
            v
        })
        .collect();
    let ks: Vec<Intrinsics> = (0..=n_src).map(|_| intrinsics(&mut r, w, h)).collect();
    let ms: Vec<[[f32; 4]; 4]> = (0..=n_src).map(|i| pose_matrix(&mut r, i)).collect();
    let cams = if direct {
        let mut c = plain_cameras(w, h, 1).expect("plain cameras");
        c.k_ref = ks[0];
        c.sources.clear();
        let pref = pose_unchecked(&ms[0]);
        for (k, m) in ks.iter().zip(&ms).skip(1) {
            let rel = pose_unchecked(m).relative_from(&pref);
            if c.sources.push(SourceView { k: *k, rel }).is_err() {
                break;
            }
        }
        c
    } else {
        let poses: Result<Vec<Pose>, Error> = ms
            .iter()
            .enumerate()
            .map(|(i, m)| Pose::from_matrix(m, i))
            .collect();
        let cams = poses.and_then(|poses| {
            let src: Vec<(Intrinsics, Pose)> = ks
                .iter()
                .copied()
                .zip(poses.iter().copied())
                .skip(1)
                .collect();
            Cameras::new(ks[0], &poses[0], &src)
        });
        match cams {
            Ok(c) => c,
            Err(_) => return Outcome::Rejected,
        }
    };
    let depth_len = r.len(w * h);
    let mut depth = vec![0.0f32; depth_len];
    let plan = Engine::plan_len(&s, p);
    let full = Engine::arena_len(&s, p);
    let (arena_len, misalign) = match r.u8() {
        0..=127 => (full, r.u8() as usize),
        128..=159 => (plan, 0),
        160..=175 => (plan, 1 + r.u8() as usize % (ALIGN - 1)),
        176..=191 => (plan - 1, 0),
        192..=207 => (full - 1, r.u8() as usize),
        208..=223 => (0, 0),
        _ => (r.u32() as usize % (full + 1), r.u8() as usize),
    };
    let (mut buf, start) = arena_buf(arena_len, misalign);
    let arena = &mut buf[start..start + arena_len];
    let fits = arena_len >= plan + arena.as_ptr().align_offset(ALIGN).min(arena_len);
    let refs: Vec<&[u8]> = images.iter().map(|v| v.as_slice()).collect();
    let input = Input {
        images: &refs,
        cameras: &cams,
    };
    let well_formed = n_img == views + 1
        && images.iter().all(|i| i.len() == img_px)
        && cams.sources.len() == views
        && depth_len == w * h
        && fits;
    let result = eng.run(arena, &input, &mut depth, &mut NoTaps);
    if !well_formed {
        assert!(
            result.is_err(),
            "malformed input accepted: {n_img} images, {} sources, depth {depth_len}, \
             arena {arena_len} (misalign {misalign})",
            cams.sources.len()
        );
        return Outcome::Rejected;
    }
    match result {
        Ok(stats) => {
            assert_eq!(stats.arena_used, plan, "arena use differs from the plan");
            let finite = depth.iter().all(|d| d.is_finite() && *d > 0.0);
            if !direct {
                let bad = depth.iter().find(|d| !(d.is_finite() && **d > 0.0));
                assert!(
                    bad.is_none(),
                    "valid cameras gave a depth of {bad:?} ({kernel:?}); cameras {cams:?}"
                );
            }
            if finite {
                Outcome::Ran
            } else {
                Outcome::RanNonFinite
            }
        }
        Err(_) => Outcome::Accepted,
    }
}

// ---------------------------------------------------------------------------
// safetensors
// ---------------------------------------------------------------------------

/// `Weights::from_bytes`; weights it accepts must serialise and load back to the
/// same values, export to an f32 core file that `Engine::new` accepts, and (when
/// small) run.
pub fn safetensors(data: &[u8]) -> Outcome {
    use corrdepth_host::export::export_float;
    use corrdepth_host::weights::Weights;
    let Ok(w) = Weights::from_bytes(data) else {
        return Outcome::Rejected;
    };
    let bytes = w.to_bytes().expect("accepted weights serialise");
    let back = Weights::from_bytes(&bytes).expect("serialised weights load back");
    assert_eq!(back.spec, w.spec);
    assert_eq!(back.trained, w.trained);
    assert_eq!(back.note, w.note);
    let (a, b) = (w.values(), back.values());
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "tensor names changed in a round trip"
    );
    for (name, t) in &a {
        let x = t.flatten_all().and_then(|t| t.to_vec1::<f32>());
        let y = b[name].flatten_all().and_then(|t| t.to_vec1::<f32>());
        let (x, y) = (x.expect("f32 tensor"), y.expect("f32 tensor"));
        assert!(
            x.iter().zip(&y).all(|(p, q)| p.to_bits() == q.to_bits()) && x.len() == y.len(),
            "tensor `{name}` changed in a round trip"
        );
    }
    let file = export_float(&w, Precision::F32).expect("export of accepted weights");
    let file = AlignedBytes::new(&file);
    let e = Engine::new(file.as_slice()).expect("the engine accepts an exported file");
    assert_eq!(*e.spec(), w.spec);
    // f16 may overflow (values past 65504): the engine may refuse, never panic.
    if let Ok(f16_file) = export_float(&w, Precision::F16) {
        let _ = Engine::new(AlignedBytes::new(&f16_file).as_slice());
    }
    run_once(&e)
}

// ---------------------------------------------------------------------------
// manifest
// ---------------------------------------------------------------------------

/// The manifest loader: the JSON text parsed and validated as `Manifest::load`
/// does, compared with `Manifest::load` itself on a file holding the bytes; an
/// accepted manifest's tuples then give cameras (`reference::cameras`) and,
/// for small images, views fitted as `pipeline::load_tuple` does.
pub fn manifest(data: &[u8]) -> Outcome {
    use corrdepth_host::io::{Manifest, View};
    use corrdepth_host::pipeline::geometry_warnings;
    use corrdepth_host::reference::cameras;
    let direct: Option<Manifest> = std::str::from_utf8(data)
        .ok()
        .and_then(|t| serde_json::from_str::<Manifest>(t).ok());
    let valid = direct.as_ref().is_some_and(|m| m.validate().is_ok());
    let loaded = load_via_file(data);
    match (&loaded, valid) {
        (Ok(m), true) => assert_eq!(Some(m), direct.as_ref(), "load() differs from the parse"),
        (Err(_), false) => {}
        (l, v) => panic!(
            "Manifest::load {} but parse + validate {}",
            if l.is_ok() { "accepted" } else { "refused" },
            if v { "accepted" } else { "refused" }
        ),
    }
    let Some(m) = direct else {
        return Outcome::Rejected;
    };
    if !valid {
        return Outcome::Accepted;
    }
    // Round trip through the writer's format.
    let text = serde_json::to_string(&m).expect("a manifest serialises");
    let again: Manifest = serde_json::from_str(&text).expect("a written manifest parses");
    assert!(
        again.validate().is_ok(),
        "a written manifest fails validation"
    );
    let mut all = true;
    for (t, tuple) in m.tuples.iter().enumerate().take(8) {
        let ids: Vec<usize> = std::iter::once(tuple.reference)
            .chain(tuple.sources.iter().copied())
            .take(MAX_SOURCE_VIEWS + 2)
            .collect();
        let k: Vec<[f64; 4]> = ids.iter().map(|&i| m.frames[i].k).collect();
        let poses: Vec<[[f64; 4]; 4]> = ids.iter().map(|&i| m.frames[i].pose).collect();
        all &= cameras(&k, &poses).is_ok();
        // Views as load_tuple builds them, for images small enough to fake.
        let small = m.width <= 64 && m.height <= 64;
        let views: Vec<View> = ids
            .iter()
            .map(|&i| View {
                width: m.width,
                height: m.height,
                rgb: if small {
                    vec![0.5; 3 * m.width * m.height]
                } else {
                    Vec::new()
                },
                depth: None,
                k: m.frames[i].k,
                pose: m.frames[i].pose,
            })
            .collect();
        let _ = geometry_warnings(&m, t, &views);
        if small {
            for v in &views {
                let f = v.fit(16, 8);
                assert_eq!((f.width, f.height, f.rgb.len()), (16, 8, 3 * 16 * 8));
                let fk: Vec<[f64; 4]> = vec![f.k, f.k];
                let _ = cameras(&fk, &[f.pose, f.pose]);
            }
        }
    }
    if all {
        Outcome::Ran
    } else {
        Outcome::Accepted
    }
}

/// `Manifest::load` on a per-process scratch file holding `data`.
fn load_via_file(data: &[u8]) -> Result<corrdepth_host::io::Manifest, String> {
    // Per process and thread: harnesses may run on several threads at once.
    let path = &std::env::temp_dir().join(format!(
        "corrdepth-fuzz-manifest-{}-{:?}.json",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::write(path, data).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    let r = corrdepth_host::io::Manifest::load(path)
        .map(|(m, _)| m)
        .map_err(|e| format!("{e:#}"));
    let _ = std::fs::remove_file(path);
    r
}

// ---------------------------------------------------------------------------
// lookup
// ---------------------------------------------------------------------------

/// Storage types of the pyramid, with a zero, a value from raw bits, and the
/// integer build where the type has one.
trait Elem: CorrElem + core::fmt::Debug {
    const ZERO: Self;
    fn from_byte_bits(r: &mut Reader<'_>) -> Self;
    /// The integer build (`build_q8`, int8 storage); float storage falls back
    /// to a float build with measured scales.
    fn build_int(r: &mut Reader<'_>, shape: Shape, storage: &mut [Self]) -> Option<[f32; LEVELS]> {
        build_float(r, shape, storage, Kernel::Simd, true)
    }
    /// The integer lookup's two kernels at one sample (int8 storage only).
    fn check_integer_lookup(_: &CorrPyramid<'_, Self>, _: usize, _: f32, _: f32) {}
}
impl Elem for f32 {
    const ZERO: f32 = 0.0;
    fn from_byte_bits(r: &mut Reader<'_>) -> f32 {
        r.f32_any()
    }
}
impl Elem for f16 {
    const ZERO: f16 = f16::ZERO;
    fn from_byte_bits(r: &mut Reader<'_>) -> f16 {
        f16::from_bits(r.u16())
    }
}
impl Elem for i8 {
    const ZERO: i8 = 0;
    fn from_byte_bits(r: &mut Reader<'_>) -> i8 {
        r.i8()
    }
    fn build_int(r: &mut Reader<'_>, shape: Shape, storage: &mut [i8]) -> Option<[f32; LEVELS]> {
        build_q8(r, shape, storage)
    }
    fn check_integer_lookup(pyr: &CorrPyramid<'_, i8>, p: usize, x: f32, y: f32) {
        let (mut a, mut b) = ([0i32; CHANNELS], [0i32; CHANNELS]);
        accumulate_scalar(pyr, p, x, y, &mut a);
        accumulate_patch(pyr, p, x, y, &mut b);
        assert_eq!(
            a, b,
            "accumulate_patch vs accumulate_scalar at pixel {p} ({x}, {y})"
        );
        if p >= pyr.shape().pixels() {
            assert!(a.iter().all(|&v| v == 0));
        }
    }
}

/// A feature value: mostly small, sometimes special (NaN, huge, ...).
fn feature(r: &mut Reader<'_>) -> f32 {
    match r.u8() {
        0..=223 => r.i8() as f32 / 16.0,
        _ => r.f32_any(),
    }
}

/// A level-0 lookup coordinate near pixel `base`: mostly inside or just outside
/// the map, sometimes arbitrary (NaN, infinities, huge, negative).
fn coord(r: &mut Reader<'_>, base: f32) -> f32 {
    match r.u8() {
        0..=191 => base + r.i8() as f32 / 8.0,
        192..=223 => r.i8() as f32 * 2.0,
        _ => r.f32_any(),
    }
}

/// The correlation pyramid and its lookups on sizes, features, storage and
/// coordinates decoded from `data`. The first byte: bits 0-1 the storage (f32,
/// f16, int8, f32), bit 2 measured int8 scales, bit 3 the scalar kernel, bits
/// 4-5 how the pyramid is made (0, 1: built from float features; 2: stored
/// values given; 3: the integer build), bit 6 a storage length from the bytes,
/// bit 7 a shape past the address space.
pub fn lookup(data: &[u8]) -> Outcome {
    let mut r = Reader::new(data);
    let flags = r.u8();
    match flags & 3 {
        1 => lookup_with::<f16>(&mut r, flags),
        2 => lookup_with::<i8>(&mut r, flags),
        _ => lookup_with::<f32>(&mut r, flags),
    }
}

fn lookup_with<T: Elem>(r: &mut Reader<'_>, flags: u8) -> Outcome {
    // Sizes 1..=16 (byte 0 gives 8; 9 gives 0, a zero dimension), d 1..=8.
    let mut shape = Shape {
        h: (r.u8() as usize + 8) % 17,
        w: (r.u8() as usize + 8) % 17,
        d: (r.u8() as usize + 4) % 9,
    };
    if flags & 0x80 != 0 {
        // Sizes up to past the address space.
        let big = [usize::MAX, usize::MAX / 2, 1 << 32, 1 << 20];
        match r.u8() % 3 {
            0 => shape.h = big[r.u8() as usize % 4],
            1 => shape.w = big[r.u8() as usize % 4],
            _ => shape.d = big[r.u8() as usize % 4],
        }
    }
    if shape.validate().is_err() || shape.pixels() > 256 || shape.d > 8 {
        // Refused, or valid but too large to allocate here: an empty storage
        // is refused either way, before any size computation can overflow.
        let mut empty: [T; 0] = [];
        assert!(CorrPyramid::new(shape, &mut empty).is_err());
        return Outcome::Rejected;
    }
    let len = CorrPyramid::<T>::storage_len(shape);
    let given = if flags & 0x40 != 0 { r.len(len) } else { len };
    let mut storage = vec![T::ZERO; given];
    let wraps = CorrPyramid::new(shape, &mut storage).is_ok();
    assert_eq!(wraps, given == len, "storage of {given} elements for {len}");
    if !wraps {
        return Outcome::Rejected;
    }
    let n = shape.pixels();
    let kernel = if flags & 8 != 0 {
        Kernel::Scalar
    } else {
        Kernel::Simd
    };
    let built = match (flags >> 4) & 3 {
        // Built from float features.
        0 | 1 => build_float(r, shape, &mut storage, kernel, flags & 4 != 0),
        // Stored values given directly (any bits, NaN included).
        2 => {
            for v in storage.iter_mut() {
                *v = T::from_byte_bits(r);
            }
            let scales = [r.f32_any(), r.f32_any(), r.f32_any(), r.f32_any()];
            let scales = scales.map(|s| if s == 0.0 { 1.0 } else { s });
            let ok = CorrPyramid::from_parts(shape, &mut storage, scales).is_ok();
            ok.then_some(scales)
        }
        // Int8 features, the integer build (int8 storage only; others rebuild float).
        _ => T::build_int(r, shape, &mut storage),
    };
    let Some(scales) = built else {
        return Outcome::Rejected;
    };
    let pyr = match CorrPyramid::from_parts(shape, &mut storage, scales) {
        Ok(p) => p,
        Err(_) => CorrPyramid::new(shape, &mut storage).expect("checked above"),
    };
    // Any value read through `value`, in range or not.
    for _ in 0..4 {
        let p = r.u16() as usize;
        let l = r.u8() as usize % (LEVELS + 2);
        let (x, y) = (r.i8() as isize * 4, r.i8() as isize);
        let v = pyr.value(p, l, x, y);
        if p >= n || l >= LEVELS {
            assert_eq!(v.to_bits(), 0, "value outside the pyramid is not 0");
        }
    }
    // The largest stored magnitude (infinite when any value is NaN).
    let sc = pyr.scales();
    let row = shape.row_len();
    let max_abs = pyr.data().iter().enumerate().fold(0.0f32, |m, (i, q)| {
        let off = i % row;
        let l = (0..LEVELS)
            .rev()
            .find(|&l| shape.level_offset(l) <= off)
            .unwrap_or(0);
        let v = q.dequantize(sc[l]);
        if v.is_nan() {
            f32::INFINITY
        } else {
            m.max(v.abs())
        }
    });

    // Single samples: the three kernels at arbitrary pixels and coordinates.
    let queries = 1 + r.u8() as usize % 6;
    for _ in 0..queries {
        let p = match r.u8() {
            0..=223 => r.u16() as usize % n,
            224..=239 => n + r.u8() as usize,
            _ => usize::MAX - r.u8() as usize,
        };
        let (bx, by) = ((p % shape.w) as f32, (p / shape.w.max(1)) as f32);
        let (x, y) = (coord(r, bx), coord(r, by));
        let mut a = [0.0f32; CHANNELS];
        let mut b = [0.0f32; CHANNELS];
        let mut c = [0.0f32; CHANNELS];
        sample_scalar(&pyr, p, x, y, &mut a);
        sample_simd(&pyr, p, x, y, &mut b);
        sample_patch(&pyr, p, x, y, &mut c);
        if p >= n {
            assert!(a.iter().chain(&b).chain(&c).all(|v| *v == 0.0));
        }
        assert_same("sample_patch vs sample_scalar", &c, &a, p, x, y);
        T::check_integer_lookup(&pyr, p, x, y);
        assert_close("sample_simd vs sample_scalar", &b, &a, max_abs, p, x, y);
    }

    // The fused lookup over up to five views (more than the maximum is refused).
    let nv = match r.u8() {
        0..=191 => 1 + r.u8() as usize % MAX_SOURCE_VIEWS,
        192..=223 => 0,
        _ => MAX_SOURCE_VIEWS + 1,
    };
    let fusion = if r.u8().is_multiple_of(2) {
        Fusion::Mean
    } else {
        Fusion::Max
    };
    let inputs: Vec<(Vec<f32>, Vec<u8>)> = (0..nv)
        .map(|_| {
            let clen = r.len(2 * n);
            let flen = r.len(n);
            let coords: Vec<f32> = (0..clen)
                .map(|i| {
                    let q = (i / 2) % n;
                    let base = if i % 2 == 0 { q % shape.w } else { q / shape.w };
                    coord(r, base as f32)
                })
                .collect();
            let front: Vec<u8> = (0..flen).map(|_| (r.u8() < 224) as u8).collect();
            (coords, front)
        })
        .collect();
    let views: Vec<ViewLookup<'_, '_, T>> = inputs
        .iter()
        .map(|(coords, front)| ViewLookup {
            pyramid: &pyr,
            coords,
            front,
        })
        .collect();
    let out_len = r.len(n * CHANNELS);
    let mut out = vec![0.0f32; out_len];
    let well_formed = (1..=MAX_SOURCE_VIEWS).contains(&nv)
        && inputs.iter().all(|(c, f)| c.len() == 2 * n && f.len() == n)
        && out_len == n * CHANNELS;
    let res = lookup_fused(kernel, &views, fusion, &mut out);
    assert_eq!(
        res.is_ok(),
        well_formed,
        "lookup_fused gave {res:?} for {nv} views, out {out_len}"
    );
    // Per pixel (a few, and past the end), the same as the fused call.
    let picks = [
        0,
        n - 1,
        r.u16() as usize % n,
        r.u16() as usize % n,
        n,
        usize::MAX,
    ];
    for p in picks {
        let mut o = [0.0f32; CHANNELS];
        let count = lookup_pixel(kernel, &views, fusion, p, &mut o);
        assert!(count as usize <= views.len());
        if res.is_ok() && p < n {
            assert_same(
                "lookup_pixel vs lookup_fused",
                &o,
                &out[p * CHANNELS..(p + 1) * CHANNELS],
                p,
                f32::NAN,
                f32::NAN,
            );
        }
        let mut s = [0.0f32; CHANNELS];
        let mut q = [0.0f32; CHANNELS];
        lookup_pixel_with(sample_scalar, &views, fusion, p, &mut s);
        lookup_pixel_with(sample_patch, &views, fusion, p, &mut q);
        assert_same(
            "lookup with sample_patch vs sample_scalar",
            &q,
            &s,
            p,
            0.0,
            0.0,
        );
    }
    if res.is_ok() {
        Outcome::Ran
    } else {
        Outcome::Accepted
    }
}

/// Builds float storage from decoded features; returns the scales on success.
/// With both kernels for f32 storage: their results must agree closely.
fn build_float<T: Elem>(
    r: &mut Reader<'_>,
    shape: Shape,
    storage: &mut [T],
    kernel: Kernel,
    measure: bool,
) -> Option<[f32; LEVELS]> {
    let n = shape.pixels() * shape.d;
    let rf: Vec<f32> = (0..r.len(n)).map(|_| feature(r)).collect();
    let sf: Vec<f32> = (0..r.len(n)).map(|_| feature(r)).collect();
    let scales = if measure {
        Scales::Measure
    } else {
        Scales::Fixed([0.01 + r.u8() as f32 / 64.0; LEVELS].map(|s| {
            if r.u8() >= 240 {
                r.f32_any()
            } else {
                s
            }
        }))
    };
    let rows = r.u8() as usize % 6;
    let need = build_scratch_len(shape, rows);
    let slen = match r.u8() {
        0..=223 => need,
        224..=239 => build_scratch_len(shape, 1).saturating_sub(1),
        _ => need + r.u8() as usize,
    };
    let mut scratch = vec![0.0f32; slen];
    let mut pyr = CorrPyramid::new(shape, storage).ok()?;
    let ok = pyr.build(&rf, &sf, scales, kernel, &mut scratch).is_ok();
    let well_formed = rf.len() == n
        && sf.len() == n
        && slen >= build_scratch_len(shape, 1)
        && rf.iter().chain(&sf).all(|v| v.is_finite());
    if !well_formed {
        assert!(!ok, "build accepted malformed input");
        return None;
    }
    if !ok {
        // Overflow (f32 or the f16 range) or bad fixed scales: typed errors.
        return None;
    }
    let sc = pyr.scales();
    Some(sc)
}

/// The integer build on decoded int8 features, requantization and scales, with
/// both kernels (documented bit-identical).
fn build_q8(r: &mut Reader<'_>, shape: Shape, storage: &mut [i8]) -> Option<[f32; LEVELS]> {
    let n = shape.pixels() * shape.d;
    let rf: Vec<i8> = (0..r.len(n)).map(|_| r.i8()).collect();
    let sf: Vec<i8> = (0..r.len(n)).map(|_| r.i8()).collect();
    let requant: [Requant; LEVELS] = core::array::from_fn(|l| match r.u8() {
        0..=223 => Requant::from_scale(0.01 / (1 << (2 * l)) as f64).expect("a valid factor"),
        _ => Requant {
            m: r.u32() as i32,
            sh: r.i8() as i32,
        },
    });
    let scales: [f32; LEVELS] = core::array::from_fn(|_| match r.u8() {
        0..=223 => 0.05,
        _ => r.f32_any(),
    });
    let rlen = r.len(build_q8_scratch_len(shape));
    let mut row = vec![0i32; rlen];
    let mut copy = storage.to_vec();
    let a = CorrPyramid::new(shape, &mut *storage).ok()?.build_q8(
        Kernel::Scalar,
        &rf,
        &sf,
        &requant,
        scales,
        &mut row,
    );
    let b = CorrPyramid::new(shape, &mut copy[..]).ok()?.build_q8(
        Kernel::Simd,
        &rf,
        &sf,
        &requant,
        scales,
        &mut row,
    );
    assert_eq!(
        a.is_ok(),
        b.is_ok(),
        "kernels disagree on errors: {a:?} {b:?}"
    );
    assert_eq!(&*storage, &copy[..], "build_q8: Scalar and Simd differ");
    a.ok().map(|_| scales)
}

/// Bit-identical, NaN matching NaN.
fn assert_same(what: &str, a: &[f32], b: &[f32], p: usize, x: f32, y: f32) {
    for (i, (u, v)) in a.iter().zip(b).enumerate() {
        assert!(
            u.to_bits() == v.to_bits() || (u.is_nan() && v.is_nan()),
            "{what}: channel {i} is {u} and {v} (pixel {p}, at {x}, {y})"
        );
    }
}

/// Equal up to the SIMD kernel's rounding: a few ulps of the largest value,
/// when every stored value is finite and far from overflow.
fn assert_close(what: &str, a: &[f32], b: &[f32], max_abs: f32, p: usize, x: f32, y: f32) {
    if max_abs.is_nan() || max_abs > 1e30 {
        return;
    }
    let tol = 1e-5 * max_abs + f32::MIN_POSITIVE;
    for (i, (u, v)) in a.iter().zip(b).enumerate() {
        assert!(
            (u - v).abs() <= tol,
            "{what}: channel {i} is {u} and {v}, tolerance {tol} (pixel {p}, at {x}, {y})"
        );
    }
}

// ---------------------------------------------------------------------------
// Seed corpus
// ---------------------------------------------------------------------------

/// The smallest spec the engine takes: 16x16, one source view, one or two
/// channels per layer, one iteration of each loop.
pub const SMALL: Spec = Spec {
    width: 16,
    height: 16,
    views: 1,
    stem_k: 3,
    enc: [2, 2, 2],
    feat: 2,
    hidden: 2,
    context: 1,
    flow_hidden: 2,
    flow_context: 1,
    motion: [1, 1, 3],
    cenc: [1, 1],
    denc: [1, 1],
    up: [2, 2, 2],
    flow_iters: 1,
    depth_iters: 1,
    gru: corrdepth_core::spec::GruKind::Conv,
    arch: corrdepth_core::spec::Arch::Plain,
};

/// A second small spec over the other code paths: 24x16, two sources, the 7x7
/// stem, the separable GRU, two iterations of each loop.
pub const SMALL_SEP: Spec = Spec {
    width: 24,
    height: 16,
    views: 2,
    stem_k: 7,
    gru: corrdepth_core::spec::GruKind::SepConv,
    flow_iters: 2,
    depth_iters: 2,
    ..SMALL
};

/// The committed seed corpus, regenerated: `(target, file name, bytes)`
/// (`tests/tests/fuzz_corpus.rs`, `write_seed_corpus`, writes it out).
pub fn seed_corpus() -> Vec<(&'static str, String, Vec<u8>)> {
    use corrdepth_host::export::{calibrate, calibration_inputs, export_float, export_q8};
    use corrdepth_host::weights::Weights;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut out: Vec<(&'static str, String, Vec<u8>)> = Vec::new();

    // cdw: small exported files of every precision, and the head of the shipped one.
    for (name, spec) in [("small", SMALL), ("small-sep", SMALL_SEP)] {
        let w = Weights::init(&spec, 7).expect("init");
        let f32f = export_float(&w, Precision::F32).expect("f32 export");
        let f16f = export_float(&w, Precision::F16).expect("f16 export");
        let cal = calibration_inputs(&spec, 2, 15_000_000);
        let am = calibrate(&f32f, &cal, || {}).expect("calibration");
        let q8f = export_q8(&w, &am).expect("q8 export");
        out.push(("cdw", format!("{name}-f32.cdw"), f32f));
        if name == "small" {
            out.push(("cdw", format!("{name}-f16.cdw"), f16f));
        }
        out.push(("cdw", format!("{name}-q8.cdw"), q8f));
        out.push((
            "safetensors",
            format!("{name}.safetensors"),
            w.to_bytes().expect("safetensors"),
        ));
    }
    out.push(("cdw", "tiny-q8-head.cdw".into(), TINY_Q8.0[..2048].to_vec()));
    out.push(("cdw", "empty".into(), Vec::new()));

    // safetensors: a file without the metadata, one with another format.
    let bare = br#"{"x":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#;
    let mut b = (bare.len() as u64).to_le_bytes().to_vec();
    b.extend_from_slice(bare);
    b.extend_from_slice(&1.0f32.to_le_bytes());
    out.push(("safetensors", "no-metadata.safetensors".into(), b));
    let other = br#"{"__metadata__":{"corrdepth":"{\"format\":\"2\"}"}}"#;
    let mut b = (other.len() as u64).to_le_bytes().to_vec();
    b.extend_from_slice(other);
    out.push(("safetensors", "format-2.safetensors".into(), b));

    // manifest: the shipped scenes', and small hand-written ones.
    for scene in ["scene_000007", "scene_000042"] {
        let p = root
            .join("fixtures/scenes")
            .join(scene)
            .join("manifest.json");
        let text = std::fs::read(&p).expect("a shipped manifest");
        out.push(("manifest", format!("{scene}.json"), text));
    }
    let frame = |k: &str, t: &str, extra: &str| {
        format!(
            r#"{{"image":"frames/000.png","k":[{k}],"pose":[[1,0,0,{t}],[0,1,0,0],[0,0,1,0],[0,0,0,1]]{extra}}}"#
        )
    };
    let small = format!(
        r#"{{"version":1,"width":32,"height":24,"frames":[{},{},{}],"tuples":[{{"reference":0,"sources":[1,2]}},{{"reference":1,"sources":[1]}}]}}"#,
        frame(
            "30,30,15.5,11.5",
            "0",
            r#","depth":"d.npy","depth_scale":0.001"#
        ),
        frame(
            "30,30,15.5,11.5",
            "0.1",
            r#","depth":"d.png","depth_invalid":65535,"depth_k":[10,10,5,4]"#
        ),
        frame(
            "30,31,16,12",
            "-0.1",
            r#","depth_from_disparity":[100.0,0.5]"#
        ),
    );
    out.push(("manifest", "small.json".into(), small.into_bytes()));
    let bad = format!(
        r#"{{"version":1,"width":8,"height":8,"frames":[{}],"tuples":[{{"reference":0,"sources":[0]}}]}}"#,
        frame("0,30,4,4", "1e300", "")
    );
    out.push(("manifest", "bad-intrinsics.json".into(), bad.into_bytes()));
    out.push((
        "manifest",
        "version-2.json".into(),
        br#"{"version":2,"width":1,"height":1,"frames":[],"tuples":[]}"#.to_vec(),
    ));

    // engine_inputs: the empty input is the valid call; each seed changes one
    // thing (offsets from ENGINE_BYTES: 3 images, 3 views).
    let (ib, kb, pb) = ENGINE_BYTES;
    let at = |flags: u8, i: usize, v: &[u8]| {
        let mut b = vec![0u8; i];
        b[0] = flags;
        b.extend_from_slice(v);
        b
    };
    let intr = 1 + 3 * ib;
    let pose = intr + 3 * kb;
    let tail = pose + 3 * pb;
    let engine_seeds: [(&str, Vec<u8>); 12] = [
        ("valid", Vec::new()),
        ("scalar", vec![0x81]),
        ("direct-cameras", vec![2]),
        ("two-images", vec![4, 2]),
        ("no-sources", vec![8, 0]),
        ("short-image", at(0, 1 + ib, &[208])),
        ("nan-intrinsics", at(0, intr + kb, &[128, 0, 0, 0, 0, 1])),
        ("direct-inf-focal", at(2, intr, &[192, 0, 0, 0, 0, 2])),
        ("same-centres", at(0, pose, &[128, 0, 0, 0, 0, 0, 0, 128])),
        ("direct-mirrored-pose", at(2, pose + pb, &[193])),
        ("short-arena", at(0, tail + 1, &[176])),
        ("misaligned-arena", at(0, tail + 1, &[0, 7])),
    ];
    for (name, b) in engine_seeds {
        out.push(("engine_inputs", name.into(), b));
    }

    // lookup: each storage type and construction path; sizes from the defaults.
    let lookup_seeds: [(&str, &[u8]); 11] = [
        ("f32-build", &[0]),
        ("f16-build", &[1]),
        ("i8-build-fixed", &[2]),
        ("i8-build-measured-scalar", &[2 | 4 | 8]),
        ("f32-from-parts", &[0x20]),
        ("f16-from-parts", &[0x21]),
        ("i8-from-parts", &[0x22]),
        ("i8-build-q8", &[0x32]),
        ("huge-shape", &[0x80, 0, 0, 0, 0, 0]),
        ("tiny-shape", &[0x02, 10, 10, 6]),
        ("zero-height", &[0x00, 9]),
    ];
    for (name, b) in lookup_seeds {
        out.push(("lookup", name.into(), b.to_vec()));
    }
    // Longer ones: 8x8x4 maps, then pseudo-random bytes below 192 (lengths
    // right, values and coordinates varied) for the decoders past the defaults.
    let mut x = 0x2545_F491_4F6C_DD1Du64;
    for (name, flags) in [
        ("f32-random", 0u8),
        ("f16-random", 0x11),
        ("i8-random", 0x32),
    ] {
        let mut b = vec![flags, 0, 0, 0];
        for _ in 0..768 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            b.push((x % 192) as u8);
        }
        out.push(("lookup", name.into(), b));
    }
    out
}

/// Harness `name` (`"cdw"`, `"engine_inputs"`, `"safetensors"`, `"manifest"`,
/// `"lookup"`).
pub fn target(name: &str) -> Option<fn(&[u8]) -> Outcome> {
    Some(match name {
        "cdw" => cdw,
        "engine_inputs" => engine_inputs,
        "safetensors" => safetensors,
        "manifest" => manifest,
        "lookup" => lookup,
        _ => return None,
    })
}

/// Every target's name.
pub const TARGETS: [&str; 5] = ["cdw", "engine_inputs", "safetensors", "manifest", "lookup"];
