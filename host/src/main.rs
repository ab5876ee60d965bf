//! The `corrdepth` command line. Every error is printed as one line and exits with
//! status 1; outputs are written atomically. This file parses and dispatches; each
//! command's body is in its module under `cli/`.

mod cli;

use anyhow::Result;
use clap::{CommandFactory, Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "corrdepth",
    version,
    about = "Multi-view depth from all-pairs correlations"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render synthetic scenes (random textured rooms, exact depth) into scene folders.
    Synth(cli::synth::SynthArgs),
    /// Import a real RGB-D sequence in its native layout: writes OUT/manifest.json
    /// pointing at the original files (no copies), with tuples chosen from the poses.
    Import(cli::import::ImportArgs),
    /// The DeMoN table: the `eval --compare` runs in DIR/{sun3d,rgbd,scenes11,mvs}
    /// beside the published rows of the paper's Table II (Markdown on stdout).
    DemonTable(cli::demon_table::DemonTableArgs),
    /// The starting weights of spec `small`: fnet, cnet and the flow stage from
    /// RAFT-small's pretrained checkpoint, the depth stage and upsampler seeded.
    FromRaft(cli::from_raft::FromRaftArgs),
    /// Parameters and multiply-accumulates per stage of a spec.
    Info(cli::info::InfoArgs),
    /// Estimate the depth of a scene's reference view; writes depth.png (16-bit mm),
    /// depth.npy (f32 metres), depth_color.png, points.ply and, with ground truth,
    /// metrics.json.
    Estimate(cli::estimate::EstimateArgs),
    /// Train the float reference on synthetic scenes generated on the fly. Writes
    /// weights.safetensors, optim.safetensors, log.csv, val.csv and curve.png into OUT.
    Train(cli::train::TrainArgs),
    /// Evaluate on every scene folder under a directory: a table of the metrics.
    Eval(cli::eval::EvalArgs),
    /// Export float weights to the core's weights file (f32, f16, or q8 with
    /// calibration on synthetic scenes); prints the per-layer scale and error.
    Export(cli::export::ExportArgs),
    /// Run the float reference on the fixture scenes and write every stage's
    /// tensors (HWC, .npy) for the core's golden tests.
    Golden(cli::golden::GoldenArgs),
    /// Measure and write the generated sections of BENCHMARKS.md: the example
    /// firmware under QEMU with -icount (instructions per stage and per MAC on each
    /// board, ELF sizes, peak stack) and, with --host, the tiny host timings with 1
    /// and 2 candle threads. Works on the project (CORRDEPTH_ROOT, else the
    /// repository corrdepth was built from); needs qemu-system-arm and the
    /// thumbv7em-none-eabihf target. About 4 minutes per board.
    Benchmarks(cli::benchmarks::BenchmarksArgs),
    /// Build the example firmware and run it under QEMU on each board, printing
    /// its depth digest (compare fixtures/golden/scene_000042/q8.digest), AbsRel,
    /// instructions per stage (with --icount), sizes and peak stack. Needs
    /// qemu-system-arm and the thumbv7em-none-eabihf target.
    Firmware(cli::firmware::FirmwareArgs),
    /// Time the float reference and the core's three precisions on one scene and
    /// print a side-by-side table (set RAYON_NUM_THREADS to fix candle's threads;
    /// the core runs on one thread). Quick numbers; the criterion benches are the
    /// reference measurements.
    Bench(cli::bench::BenchArgs),
    /// Streaming depth along a sequence: keyframes from the poses, each frame
    /// encoded once (the core's frame ring); a depth PNG and a picture per frame,
    /// metrics per frame and for the sequence, and a manifest `corrdepth fuse` reads.
    Video(cli::video::VideoArgs),
    /// Fuse depth maps (ground truth, or the estimates `corrdepth video` wrote) into a
    /// TSDF volume and write the surface as a coloured PLY mesh.
    Fuse(cli::fuse::FuseArgs),
    /// Compare a reconstruction with a reference mesh: accuracy, completeness,
    /// precision, recall and F-score at a distance threshold.
    CompareMesh(cli::fuse::CompareMeshArgs),
    /// Draw meshes side by side from one viewpoint (shaded, PNG).
    RenderMesh(cli::fuse::RenderMeshArgs),
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Synth(args) => cli::synth::run(&args),
        Command::Import(args) => cli::import::run(&args),
        Command::DemonTable(args) => cli::demon_table::run(&args),
        Command::Info(args) => cli::info::run(&args),
        Command::Estimate(args) => cli::estimate::run(&args),
        Command::Train(args) => cli::train::run(&args),
        Command::Eval(args) => cli::eval::run(&args),
        Command::Export(args) => cli::export::run(&args),
        Command::FromRaft(args) => cli::from_raft::run(&args),
        Command::Golden(args) => cli::golden::run(&args),
        Command::Benchmarks(args) => cli::benchmarks::run(&args),
        Command::Firmware(args) => cli::firmware::run(&args),
        Command::Bench(args) => cli::bench::run(&args),
        Command::Video(args) => cli::video::run(&args),
        Command::Fuse(args) => cli::fuse::run(&args),
        Command::CompareMesh(args) => cli::fuse::compare_mesh(&args),
        Command::RenderMesh(args) => cli::fuse::render_mesh(&args),
    }
}

/// clap's message on one line: every line before its usage text (the missing
/// arguments' names included, which clap puts on lines of their own), then where
/// to look: `corrdepth COMMAND --help` for the command given, if any.
fn argument_error(text: &str) -> String {
    let message: Vec<&str> = text
        .lines()
        .map(str::trim)
        .take_while(|line| !line.starts_with("Usage:"))
        .filter(|line| !line.is_empty())
        .collect();
    let message = if message.is_empty() {
        "error: bad arguments".to_string()
    } else {
        message.join(" ")
    };
    let command = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with('-'))
        .filter(|a| Cli::command().find_subcommand(a).is_some());
    match command {
        Some(c) => format!("{message} (see `corrdepth {c} --help`)"),
        None => format!("{message} (see `corrdepth --help`)"),
    }
}

fn main() -> ExitCode {
    let parsed = match Cli::try_parse() {
        Ok(parsed) => parsed,
        Err(error) => {
            use clap::error::ErrorKind;
            if matches!(
                error.kind(),
                ErrorKind::DisplayHelp
                    | ErrorKind::DisplayVersion
                    | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
            ) {
                let _ = error.print();
                return ExitCode::SUCCESS;
            }
            eprintln!("{}", argument_error(&error.to_string()));
            return ExitCode::FAILURE;
        }
    };
    match run(parsed.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            // One line: the context chain, with any embedded newlines flattened.
            let message = format!("{error:#}").replace('\n', " ");
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}
