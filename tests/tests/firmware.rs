//! The example firmware under QEMU (mps2-an386 Cortex-M4F and mps2-an500
//! Cortex-M7): its depth digest and AbsRel must equal the host's q8 run of the
//! same scene and weights, and its sizes must stay within 5 % of
//! `firmware/expected-size.txt`. Needs `qemu-system-arm` and the
//! thumbv7em-none-eabihf target (`./scripts/test` installs both); without them the
//! test fails, it never reports a pass it did not check.
//!
//! The runs here are without `-icount` (fast); `./scripts/firmware` runs with
//! `-icount shift=0` for the instruction counts of BENCHMARKS.md.

use corrdepth_host::corenet::{CoreInput, CoreNet};
use corrdepth_host::firmware::{self, Board};
use corrdepth_host::golden::{digest, scene_input};
use corrdepth_host::io::parse_npy;
use corrdepth_host::weights::Weights;
use std::path::{Path, PathBuf};
use std::time::Duration;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Builds the firmware with `features` (a board, optionally `,defmt`).
fn build(features: &str) -> PathBuf {
    firmware::build(&root().join("firmware"), features).unwrap()
}

/// Runs an ELF under QEMU without `-icount` (fast), for at most 300 s.
fn run(board: Board, elf: &Path) -> String {
    firmware::run(board, elf, false, Duration::from_secs(300)).unwrap()
}

fn field<'a>(out: &'a str, key: &str) -> &'a str {
    firmware::field(out, key).unwrap_or_else(|| panic!("no `{key}` in the firmware output:\n{out}"))
}

/// The host's q8 run of the firmware's scene: (digest, AbsRel vs ground truth).
fn host_q8() -> (String, f64) {
    let q8 = std::fs::read(root().join("fixtures/weights/tiny-q8.cdw")).unwrap();
    let w = Weights::init(&corrdepth_core::spec::Spec::TINY, 0).unwrap();
    let (imgs, k, poses) = scene_input(&w, &root().join("fixtures/scenes/scene_000042")).unwrap();
    let mut net = CoreNet::new(&q8).unwrap();
    let input = CoreInput {
        images: imgs.iter().map(|v| v.as_slice()).collect(),
        k,
        poses,
    };
    let (d, _) = net
        .run(&input, &mut corrdepth_core::engine::NoTaps)
        .unwrap();
    let npy =
        std::fs::read(root().join("fixtures/scenes/scene_000042/frames/000.depth.npy")).unwrap();
    let (_, _, gt) = parse_npy(&npy).unwrap();
    // The firmware's formula: mean over valid pixels, summed in f32.
    let (mut s, mut n) = (0.0f32, 0u32);
    for (x, t) in d.iter().zip(&gt) {
        if t.is_finite() && *t > 0.0 {
            s += (x - t).abs() / t;
            n += 1;
        }
    }
    (format!("{:016x}", digest(&d)), (s / n as f32) as f64)
}

#[test]
fn firmware_output_is_bit_identical_to_the_host_on_both_boards() {
    let (want, want_ar) = host_q8();
    for board in Board::ALL {
        let elf = build(board.name());
        let out = run(board, &elf);
        eprintln!("{out}");
        let got = field(&out, "depth digest:");
        assert_eq!(
            got, want,
            "{board:?}: firmware digest {got}, host q8 digest {want}"
        );
        let ar: f64 = field(&out, "AbsRel vs ground truth:").parse().unwrap();
        assert!(
            (ar - want_ar).abs() < 1e-5,
            "{board:?}: firmware AbsRel {ar}, host {want_ar}"
        );
        // The streamed frame (sources from the ring) equals the one-shot run.
        let streamed = field(&out, "stream digest:");
        assert_eq!(streamed, want, "{board:?}: streamed digest {streamed}");
        if board == Board::An386 {
            check_sizes(&elf, &out);
        }
    }
    // The `defmt` build: the same lines as defmt frames. Each frame carries its line
    // as a `{=str}` argument, which rzCOBS leaves readable past its first bytes, so
    // the digest shows in the raw stream (decoding proper needs `defmt-print`).
    let elf = build("an386,defmt");
    let out = run(Board::An386, &elf);
    let needle = format!("igest: {want}");
    assert!(
        out.contains(&needle),
        "the defmt firmware's output lacks `{needle}`"
    );
}

/// Berkeley `size` of the ELF (the same function `corrdepth benchmarks` uses).
fn elf_sizes(elf: &Path) -> (u64, u64, u64) {
    corrdepth_host::report::elf_sizes(&std::fs::read(elf).unwrap()).unwrap()
}

fn check_sizes(elf: &Path, out: &str) {
    let (text, data, bss) = elf_sizes(elf);
    let stack: u64 = field(out, "peak stack bytes:").parse().unwrap();
    let now = [
        ("text", text),
        ("data", data),
        ("bss", bss),
        ("stack", stack),
    ];
    let line = now
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(" ");
    eprintln!("firmware sizes (an386): {line}");
    // The budgets of the issue.
    assert!(text + data <= 1 << 20, "flash {} > 1 MiB", text + data);
    assert!(
        data + bss + stack <= 768 << 10,
        "RAM {} > 768 KiB",
        data + bss + stack
    );
    let exp = std::fs::read_to_string(root().join("firmware/expected-size.txt")).unwrap();
    let expected: Vec<(String, u64)> = exp
        .split_whitespace()
        .collect::<Vec<_>>()
        .chunks(2)
        .map(|c| (c[0].to_string(), c[1].parse().unwrap()))
        .collect();
    for (k, v) in now {
        let e = expected
            .iter()
            .find(|(n, _)| n == k)
            .map(|x| x.1)
            .unwrap_or(0);
        assert!(
            v as f64 <= e as f64 * 1.05,
            "firmware {k} grew more than 5 %: {v} bytes against {e} expected. If intended, \
             set firmware/expected-size.txt to (or run `corrdepth benchmarks \
             --update-expected-size`):\n{line}"
        );
    }
}
