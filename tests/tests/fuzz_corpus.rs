//! The fuzz targets as ordinary, deterministic tests: every file of the
//! committed corpus (`fuzz/corpus/<target>/`) through its harness
//! (`corrdepth_tests::fuzz`), then a fixed-seed, fixed-count run of mutations of
//! those files (bit flips, byte changes, insertions, deletions, special 32-bit
//! values, copies, splices). No time limits and no randomness from outside, so
//! the same inputs run on every machine; long fuzzing is `cargo fuzz` (see
//! `fuzz/README.md`).
//!
//! `cargo test --release -p corrdepth-tests --test fuzz_corpus -- --ignored
//! write_seed_corpus` regenerates the seed files (files the fuzzer added are
//! left alone).

use corrdepth_tests::fuzz::{seed_corpus, target, Outcome, TARGETS};
use std::collections::BTreeMap;
use std::path::PathBuf;

fn corpus_dir(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz/corpus")
        .join(name)
}

/// The committed files of `name`'s corpus, by file name (sorted).
fn corpus(name: &str) -> BTreeMap<String, Vec<u8>> {
    let dir = corpus_dir(name);
    let entries =
        std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("no corpus at {}: {e}", dir.display()));
    entries
        .map(|e| e.expect("a directory entry").path())
        .filter(|p| p.is_file())
        .map(|p| {
            let n = p.file_name().unwrap().to_string_lossy().into_owned();
            (n, std::fs::read(&p).expect("a corpus file"))
        })
        .collect()
}

/// xorshift64*: a fixed sequence from a fixed seed.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform-enough in `0..n` (`n > 0`).
    fn below(&mut self, n: usize) -> usize {
        (self.next() >> 33) as usize % n
    }
}

/// One to four mutations of `base`; `other` is another corpus file to splice from.
fn mutate(rng: &mut Rng, base: &[u8], other: &[u8]) -> Vec<u8> {
    const BYTES: [u8; 8] = [0, 1, 0x7f, 0x80, 0xff, 0xc0, 0xe0, 0xf0];
    const WORDS: [u32; 8] = [
        0x7fc0_0000, // NaN
        0x7f80_0000, // +inf
        0xff80_0000, // -inf
        0x7f7f_ffff, // f32::MAX
        0x8000_0000, // -0.0 / i32::MIN
        0xffff_ffff,
        0x0000_0000,
        0x3f80_0000, // 1.0
    ];
    let mut v = base.to_vec();
    for _ in 0..1 + rng.below(4) {
        let len = v.len();
        match rng.below(9) {
            0 if len > 0 => {
                let i = rng.below(len);
                v[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                v[i] = rng.next() as u8;
            }
            2 if len > 0 => {
                let i = rng.below(len);
                v[i] = BYTES[rng.below(BYTES.len())];
            }
            3 => {
                let i = rng.below(len + 1);
                v.insert(i, rng.next() as u8);
            }
            4 if len > 0 => {
                let i = rng.below(len);
                v.remove(i);
            }
            5 if len >= 4 => {
                let i = rng.below(len - 3);
                v[i..i + 4].copy_from_slice(&WORDS[rng.below(WORDS.len())].to_le_bytes());
            }
            6 if len > 0 => {
                // Copy a short run of bytes elsewhere (overwriting).
                let (a, b) = (rng.below(len), rng.below(len));
                let n = (1 + rng.below(16)).min(len - a).min(len - b);
                let run = v[a..a + n].to_vec();
                v[b..b + n].copy_from_slice(&run);
            }
            7 if !other.is_empty() => {
                // Splice: this file's head, the other's tail.
                let cut = rng.below(len + 1);
                let from = rng.below(other.len());
                v.truncate(cut);
                v.extend_from_slice(&other[from..]);
            }
            8 if len > 0 => {
                v.truncate(rng.below(len));
            }
            _ => v.push(rng.next() as u8),
        }
    }
    v
}

/// Every committed file of `name`, then `iterations` mutations of them.
fn replay(name: &str, iterations: usize, expect: &[(&str, Outcome)]) {
    let run = target(name).expect("a target");
    let files = corpus(name);
    assert!(!files.is_empty(), "the {name} corpus is empty");
    let t0 = std::time::Instant::now();
    let mut seen: BTreeMap<Outcome, usize> = BTreeMap::new();
    for (file, bytes) in &files {
        let o = run(bytes);
        *seen.entry(o).or_default() += 1;
        if let Some((_, want)) = expect.iter().find(|(f, _)| f == file) {
            assert!(
                o >= *want,
                "{name}/{file}: {o:?}, the seed should reach {want:?}"
            );
        }
    }
    for (f, _) in expect {
        assert!(files.contains_key(*f), "{name}: seed file {f} missing");
    }
    let inputs: Vec<&Vec<u8>> = files.values().collect();
    // The seed depends on the target's name only: the same inputs every run.
    let seed = name.bytes().fold(0x9E37_79B9_7F4A_7C15u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01B3)
    });
    let mut rng = Rng(seed | 1);
    let mut mutated: BTreeMap<Outcome, usize> = BTreeMap::new();
    for i in 0..iterations {
        let base = inputs[rng.below(inputs.len())];
        let other = inputs[rng.below(inputs.len())];
        let m = mutate(&mut rng, base, other);
        let o = std::panic::catch_unwind(|| run(&m)).unwrap_or_else(|_| {
            let dir = std::env::temp_dir().join("fuzz-crashes");
            let _ = std::fs::create_dir_all(&dir);
            let path = dir.join(format!("{name}-{i}"));
            let _ = std::fs::write(&path, &m);
            panic!(
                "{name}: mutation {i} panicked (input saved to {}; replay with \
                 `cargo +nightly fuzz run {name} {}`)",
                path.display(),
                path.display()
            )
        });
        *mutated.entry(o).or_default() += 1;
    }
    eprintln!(
        "{name}: {} corpus files {seen:?}; {iterations} mutations {mutated:?}; {:.2} s",
        files.len(),
        t0.elapsed().as_secs_f64()
    );
}

#[test]
fn cdw() {
    replay(
        "cdw",
        600,
        &[
            ("small-f32.cdw", Outcome::Ran),
            ("small-f16.cdw", Outcome::Ran),
            ("small-q8.cdw", Outcome::Ran),
            ("small-sep-f32.cdw", Outcome::Ran),
            ("small-sep-q8.cdw", Outcome::Ran),
        ],
    );
}

#[test]
fn engine_inputs() {
    replay(
        "engine_inputs",
        // Most inputs run the whole 160x128 network (about 0.1 s each).
        150,
        &[
            ("valid", Outcome::Ran),
            ("scalar", Outcome::Ran),
            ("direct-cameras", Outcome::Ran),
            ("same-centres", Outcome::Ran),
            ("misaligned-arena", Outcome::Ran),
        ],
    );
}

#[test]
fn safetensors() {
    replay(
        "safetensors",
        400,
        &[
            ("small.safetensors", Outcome::Ran),
            ("small-sep.safetensors", Outcome::Ran),
        ],
    );
}

#[test]
fn manifest() {
    replay(
        "manifest",
        2000,
        &[
            ("scene_000007.json", Outcome::Ran),
            ("scene_000042.json", Outcome::Ran),
            ("small.json", Outcome::Ran),
        ],
    );
}

#[test]
fn lookup() {
    replay(
        "lookup",
        2000,
        &[
            ("f32-build", Outcome::Ran),
            ("f16-build", Outcome::Ran),
            ("i8-build-fixed", Outcome::Ran),
            ("i8-build-measured-scalar", Outcome::Ran),
            ("f32-from-parts", Outcome::Ran),
            ("i8-build-q8", Outcome::Ran),
            ("tiny-shape", Outcome::Ran),
            ("f32-random", Outcome::Ran),
            ("f16-random", Outcome::Ran),
            ("i8-random", Outcome::Ran),
        ],
    );
}

#[test]
fn every_target_has_a_test() {
    for t in TARGETS {
        assert!(target(t).is_some());
        assert!(corpus_dir(t).is_dir(), "no corpus folder for {t}");
    }
}

/// Writes the seed corpus (`fuzz/corpus/<target>/<name>`); run on purpose.
#[test]
#[ignore]
fn write_seed_corpus() {
    for (t, name, bytes) in seed_corpus() {
        let dir = corpus_dir(t);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(&name), &bytes).unwrap();
        eprintln!("{t}/{name}: {} bytes", bytes.len());
    }
}
