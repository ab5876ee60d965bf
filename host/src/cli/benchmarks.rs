//! `corrdepth benchmarks`: the generated sections of BENCHMARKS.md (the firmware
//! under QEMU and, with --host, the host timings), of docs/video-and-3d.md (the
//! firmware streaming) and of README.md (the firmware summary).

use super::{given_or_project, project_path, project_root, spinner, ROOT_VARIABLE};
use anyhow::{bail, Context, Result};
use corrdepth_host::firmware::{self, Board};
use corrdepth_host::io::write_atomic;
use corrdepth_host::report::{
    elf_sizes, flash_and_ram, instructions_markdown, layers_markdown, parse_firmware,
    replace_section, sizes_markdown, stream_markdown, summary_markdown, FirmwareRun,
};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

#[derive(clap::Args)]
pub struct BenchmarksArgs {
    /// The Markdown file whose marked sections are replaced [default: BENCHMARKS.md
    /// in the project]
    #[arg(long)]
    out: Option<PathBuf>,
    /// Boards to run (an386 = Cortex-M4F, an500 = Cortex-M7).
    #[arg(long, value_delimiter = ',', default_value = "an386,an500")]
    boards: Vec<String>,
    /// Also time the host (`corrdepth bench` with 1 and 2 candle threads).
    #[arg(long)]
    host: bool,
    /// Also write the first board's sizes to firmware/expected-size.txt.
    #[arg(long)]
    update_expected_size: bool,
    /// QEMU time limit per board, seconds.
    #[arg(long, default_value_t = 1800)]
    timeout: u64,
    /// Write nothing: measure the firmware sections (instruction counts, sizes,
    /// digests; deterministic under QEMU -icount with the pinned toolchain) and fail
    /// when they differ from the committed BENCHMARKS.md, docs/video-and-3d.md and README.md (the test
    /// script runs this).
    #[arg(long, conflicts_with_all = ["host", "update_expected_size"])]
    check: bool,
}

/// One board's ELF sizes: board (`mps2-an386`), text, data, bss.
struct Sizes {
    board: String,
    text: u64,
    data: u64,
    bss: u64,
}

pub fn run(args: &BenchmarksArgs) -> Result<()> {
    let out = given_or_project(&args.out, "BENCHMARKS.md");
    let doc =
        std::fs::read_to_string(&out).with_context(|| format!("cannot read {}", out.display()))?;
    let firmware = project_path("firmware");
    anyhow::ensure!(
        firmware.join("Cargo.toml").is_file(),
        "no firmware/Cargo.toml under {}: set {ROOT_VARIABLE} to the repository",
        project_root().display()
    );
    if args.update_expected_size && !args.boards.iter().any(|board| board == "an386") {
        bail!("--update-expected-size needs the an386 board among --boards");
    }
    let mut runs = Vec::new();
    let mut sizes = Vec::new();
    for board in args.boards.iter().filter(|board| !board.is_empty()) {
        let (run, size) = measure_board(&firmware, board, args.timeout)?;
        runs.push(run);
        sizes.push(size);
    }
    // The generated sections: this file's (BENCHMARKS.md), the streaming table of
    // docs/video-and-3d.md and the summary table of README.md.
    let mut pages = vec![(out.clone(), doc.clone(), doc)];
    for page in ["docs/video-and-3d.md", "README.md"] {
        let path = project_path(page);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        pages.push((path, text.clone(), text));
    }
    if !runs.is_empty() {
        let bench = &mut pages[0].2;
        *bench = replace_section(
            bench,
            "firmware-instructions",
            &instructions_markdown(&runs),
        )?;
        let mut body = String::new();
        for (size, run) in sizes.iter().zip(&runs) {
            body += &sizes_markdown(&size.board, size.text, size.data, size.bss, run);
            body += "\n";
        }
        *bench = replace_section(bench, "firmware-sizes", &body)?;
        if let Some(first) = runs.first() {
            *bench = replace_section(bench, "firmware-layers", &layers_markdown(first))?;
        }
        pages[1].2 = replace_section(&pages[1].2, "firmware-stream", &stream_markdown(&runs))?;
        let flash_ram: Vec<(u64, u64)> = sizes
            .iter()
            .zip(&runs)
            .map(|(size, run)| flash_and_ram(size.text, size.data, size.bss, run.stack))
            .collect();
        let summary = summary_markdown(&runs, &flash_ram);
        pages[2].2 = replace_section(&pages[2].2, "firmware-summary", &summary)?;
    }
    if args.check {
        for (path, committed, now) in &pages {
            check_same(path, committed, now)?;
        }
        let names: Vec<String> = pages
            .iter()
            .map(|(path, ..)| path.display().to_string())
            .collect();
        println!("the firmware figures of {} are current", names.join(", "));
        return Ok(());
    }
    if args.host {
        pages[0].2 = replace_section(&pages[0].2, "host-tiny", &host_timings()?)?;
    }
    for (path, _, now) in &pages {
        write_atomic(path, now.as_bytes())?;
    }
    if args.update_expected_size {
        write_expected_size(&firmware, &sizes, &runs)?;
    }
    println!("wrote {}", out.display());
    Ok(())
}

/// Bytes by which the firmware's code size may differ between checkouts: cargo
/// derives a path dependency's symbol hashes from its absolute path, and other
/// symbol names reorder the linked sections, moving the padding by a few bytes
/// (measured: 8 bytes between /work/main and /work/ci-clone, with everything else,
/// instruction counts included, identical).
const TEXT_SLACK: u64 = 256;

/// Fails, showing the first differing lines, when `now` (regenerated) differs from
/// the committed `doc` of `path`. Every figure must be equal, except the code-size
/// lines (text, flash), which may differ by [`TEXT_SLACK`] bytes.
fn check_same(path: &Path, doc: &str, now: &str) -> Result<()> {
    let same_lines = doc.lines().count() == now.lines().count();
    let differing: Vec<String> = doc
        .lines()
        .zip(now.lines())
        .filter(|(a, b)| a != b && !within_text_slack(a, b))
        .take(4)
        .map(|(a, b)| format!("committed `{a}`, measured `{b}`"))
        .collect();
    if same_lines && differing.is_empty() {
        return Ok(());
    }
    bail!(
        "{} has firmware figures that the current code does not give ({}); run `corrdepth \
         benchmarks --update-expected-size` and commit",
        path.display(),
        if differing.is_empty() {
            "a different number of lines".to_string()
        } else {
            differing.join("; ")
        }
    )
}

/// Whether two lines are the same code-size row (text or flash) whose byte counts
/// (every cell after the label) are each within [`TEXT_SLACK`] of each other.
fn within_text_slack(a: &str, b: &str) -> bool {
    let size_row = |l: &str| l.starts_with("| text (") || l.starts_with("| **flash (");
    let (cells_a, cells_b): (Vec<&str>, Vec<&str>) =
        (a.split('|').collect(), b.split('|').collect());
    if !(size_row(a) && size_row(b)) || cells_a.len() != cells_b.len() || cells_a[1] != cells_b[1] {
        return false;
    }
    let bytes = |cell: &str| {
        cell.trim()
            .trim_matches('*')
            .replace(',', "")
            .parse::<u64>()
            .ok()
    };
    cells_a.iter().zip(&cells_b).skip(2).all(|(x, y)| {
        x == y || matches!((bytes(x), bytes(y)), (Some(u), Some(v)) if u.abs_diff(v) <= TEXT_SLACK)
    })
}

/// Builds the firmware for `board` and runs it on QEMU with `-icount`.
fn measure_board(firmware_dir: &Path, board: &str, timeout: u64) -> Result<(FirmwareRun, Sizes)> {
    let board = Board::parse(board)?;
    let progress = spinner(&format!("building the firmware for mps2-{}", board.name()));
    let elf = firmware::build(firmware_dir, board.name());
    progress.finish_and_clear();
    let elf = elf?;
    let (text, data, bss) = elf_sizes(&std::fs::read(&elf)?)?;
    let progress = spinner(&format!(
        "running on QEMU mps2-{} with -icount (about 4 minutes)",
        board.name()
    ));
    let stdout = firmware::run(board, &elf, true, Duration::from_secs(timeout));
    progress.finish_and_clear();
    let run = parse_firmware(&stdout?)?;
    println!(
        "{}: {} instructions per inference, digest {}, flash {}, RAM {}",
        run.board,
        run.total,
        run.digest,
        text + data,
        data + bss + run.stack
    );
    let board = format!("mps2-{}", board.name());
    Ok((
        run,
        Sizes {
            board,
            text,
            data,
            bss,
        },
    ))
}

/// The host-tiny section: `corrdepth bench` with 1 and 2 candle threads.
fn host_timings() -> Result<String> {
    let exe = std::env::current_exe().context("cannot find the corrdepth executable")?;
    let mut body = String::new();
    for threads in ["1", "2"] {
        let progress = spinner(&format!("timing the host with {threads} candle thread(s)"));
        let output = Command::new(&exe)
            .args(["bench", "--runs", "5"])
            .env("RAYON_NUM_THREADS", threads)
            .output()
            .context("cannot run corrdepth bench")?;
        progress.finish_and_clear();
        anyhow::ensure!(
            output.status.success(),
            "corrdepth bench failed: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        body += &format!(
            "`RAYON_NUM_THREADS={threads} corrdepth bench --runs 5`:\n\n```text\n{}```\n\n",
            String::from_utf8_lossy(&output.stdout)
        );
    }
    Ok(body)
}

/// firmware/expected-size.txt from the an386 build, which the firmware test checks
/// the Cortex-M4F build against.
fn write_expected_size(firmware: &Path, sizes: &[Sizes], runs: &[FirmwareRun]) -> Result<()> {
    let Some((size, run)) = sizes
        .iter()
        .zip(runs)
        .find(|(size, _)| size.board == "mps2-an386")
    else {
        bail!("--update-expected-size needs the an386 board among --boards");
    };
    let line = format!(
        "text {} data {} bss {} stack {}\n",
        size.text, size.data, size.bss, run.stack
    );
    write_atomic(&firmware.join("expected-size.txt"), line.as_bytes())?;
    print!("firmware/expected-size.txt: {line}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_code_size_rows_have_slack() {
        let text = |v: &str| {
            format!("| text (code + read-only data: weights, scene, ground truth) | {v} | |")
        };
        assert!(within_text_slack(&text("806,408"), &text("806,400")));
        assert!(!within_text_slack(&text("806,408"), &text("807,000")));
        let flash = |v: &str| format!("| **flash (text + data)** | **{v}** | 1 MiB = 1,048,576 |");
        assert!(within_text_slack(&flash("806,408"), &flash("806,480")));
        // README's summary: one flash cell per board, each held to the slack.
        let boards = |a: &str, b: &str| format!("| **flash (text + data)**, bytes | {a} | {b} |");
        assert!(within_text_slack(
            &boards("898,976", "898,976"),
            &boards("898,900", "899,000")
        ));
        assert!(!within_text_slack(
            &boards("898,976", "898,976"),
            &boards("898,976", "900,000")
        ));
        let stack = |v: &str| format!("| peak stack (painted and measured) | {v} | |");
        assert!(!within_text_slack(&stack("15,232"), &stack("15,240")));
        let doc = format!("a\n{}\nb\n", text("806,408"));
        assert!(check_same(
            Path::new("x"),
            &doc,
            &format!("a\n{}\nb\n", text("806,400"))
        )
        .is_ok());
        assert!(check_same(Path::new("x"), &doc, "a\nc\nb\n").is_err());
        assert!(check_same(
            Path::new("x"),
            &doc,
            &format!("a\n{}\nb\nextra\n", text("806,408"))
        )
        .is_err());
    }
}
