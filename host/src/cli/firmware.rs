//! `corrdepth firmware`: builds the example firmware and runs it under QEMU on
//! each board, printing its output (depth digest, AbsRel, instructions per stage,
//! sizes, peak stack). What `scripts/firmware` runs; `corrdepth benchmarks`
//! writes the same runs into BENCHMARKS.md.

use super::{project_path, project_root, ROOT_VARIABLE};
use anyhow::Result;
use corrdepth_host::firmware::{self, Board};
use std::time::Duration;

#[derive(clap::Args)]
pub struct FirmwareArgs {
    /// Boards to run (an386 = Cortex-M4F, an500 = Cortex-M7).
    #[arg(long, value_delimiter = ',', default_value = "an386,an500")]
    boards: Vec<String>,
    /// Count instructions (QEMU `-icount shift=0,sleep=off`; slower).
    #[arg(long)]
    icount: bool,
    /// QEMU time limit per board, seconds.
    #[arg(long, default_value_t = 1200)]
    timeout: u64,
}

pub fn run(args: &FirmwareArgs) -> Result<()> {
    let firmware_dir = project_path("firmware");
    anyhow::ensure!(
        firmware_dir.join("Cargo.toml").is_file(),
        "no firmware/Cargo.toml under {}: set {ROOT_VARIABLE} to the repository",
        project_root().display()
    );
    for name in args.boards.iter().filter(|name| !name.is_empty()) {
        let board = Board::parse(name)?;
        let elf = firmware::build(&firmware_dir, board.name())?;
        let timeout = Duration::from_secs(args.timeout);
        print!("{}", firmware::run(board, &elf, args.icount, timeout)?);
    }
    Ok(())
}
