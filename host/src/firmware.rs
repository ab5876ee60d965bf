//! The example firmware (`firmware/`): built for a board and run under QEMU with
//! semihosting. The one QEMU runner: `corrdepth benchmarks` (with `-icount` for
//! instruction counts), `corrdepth firmware` (what `scripts/firmware` runs) and the
//! firmware test (without `-icount`, faster) all go through [`run`].

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A QEMU board with the Cortex-M core the firmware targets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Board {
    /// mps2-an386: Cortex-M4F.
    An386,
    /// mps2-an500: Cortex-M7.
    An500,
}

impl Board {
    /// Both boards.
    pub const ALL: [Board; 2] = [Board::An386, Board::An500];

    /// `an386` or `an500` (also the firmware's cargo feature).
    pub fn parse(name: &str) -> Result<Board> {
        match name {
            "an386" => Ok(Board::An386),
            "an500" => Ok(Board::An500),
            _ => bail!("unknown board `{name}` (an386 or an500)"),
        }
    }

    /// The short name and cargo feature.
    pub fn name(self) -> &'static str {
        match self {
            Board::An386 => "an386",
            Board::An500 => "an500",
        }
    }

    /// QEMU's `-cpu`.
    pub fn cpu(self) -> &'static str {
        match self {
            Board::An386 => "cortex-m4",
            Board::An500 => "cortex-m7",
        }
    }
}

/// Builds the firmware in `firmware_dir` with the cargo `features` (a board name,
/// optionally `,defmt`) and returns a copy of the ELF named after them
/// (`target/corrdepth-firmware-FEATURES.elf`, commas as dashes).
///
/// The build is reproducible wherever the repository and cargo's home are: the
/// absolute paths rustc embeds (panic locations of the path dependency
/// `corrdepth-core` and of registry crates) are remapped to `/corrdepth` and
/// `/cargo-home` (`--remap-path-prefix`), so the ELF's sizes, and with them the
/// figures `corrdepth benchmarks --check` compares, do not depend on the checkout
/// folder. These flags replace `firmware/.cargo/config.toml`'s `rustflags`, so its
/// linker script argument is repeated here.
pub fn build(firmware_dir: &Path, features: &str) -> Result<PathBuf> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let root = firmware_dir
        .canonicalize()
        .with_context(|| format!("no firmware folder {}", firmware_dir.display()))?
        .parent()
        .context("the firmware folder has no parent")?
        .to_path_buf();
    let cargo_home = std::env::var_os("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cargo")))
        .context("neither CARGO_HOME nor HOME is set")?;
    let flags = [
        "-C".to_string(),
        "link-arg=-Tlink.x".to_string(),
        format!("--remap-path-prefix={}=/corrdepth", root.display()),
        format!("--remap-path-prefix={}=/cargo-home", cargo_home.display()),
    ];
    let status = Command::new(cargo)
        .args(["build", "--release", "-q", "--no-default-features"])
        .args(["--features", features])
        .env("CARGO_ENCODED_RUSTFLAGS", flags.join("\u{1f}"))
        .env_remove("RUSTFLAGS")
        .current_dir(firmware_dir)
        .status()
        .context("cannot run cargo to build the firmware")?;
    anyhow::ensure!(
        status.success(),
        "the firmware build with `{features}` failed"
    );
    let tag = features.replace(',', "-");
    let elf = firmware_dir.join(format!("target/corrdepth-firmware-{tag}.elf"));
    std::fs::copy(
        firmware_dir.join("target/thumbv7em-none-eabihf/release/corrdepth-firmware"),
        &elf,
    )
    .context("cannot copy the firmware ELF")?;
    Ok(elf)
}

/// The QEMU command line for `elf` on `board`: semihosting on, no display, and
/// with `icount` QEMU's instruction counter as the clock (`-icount
/// shift=0,sleep=off`: one instruction per nanosecond of virtual time).
pub fn qemu_command(board: Board, elf: &Path, icount: bool) -> Command {
    let mut command = Command::new("qemu-system-arm");
    command
        .args(["-machine", &format!("mps2-{}", board.name())])
        .args(["-cpu", board.cpu(), "-nographic"])
        .args(["-semihosting-config", "enable=on,target=native"]);
    if icount {
        command.args(["-icount", "shift=0,sleep=off"]);
    }
    command.arg("-kernel").arg(elf);
    command
}

/// Runs `elf` on `board` until it exits, for at most `timeout`; returns what it
/// printed. Errors when QEMU is missing, the firmware fails, or time runs out.
pub fn run(board: Board, elf: &Path, icount: bool, timeout: Duration) -> Result<String> {
    let mut child = qemu_command(board, elf, icount)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("cannot run qemu-system-arm (Debian: apt-get install qemu-system-arm)")?;
    let start = Instant::now();
    loop {
        if child.try_wait()?.is_some() {
            let output = child.wait_with_output()?;
            let text = String::from_utf8_lossy(&output.stdout).into_owned();
            anyhow::ensure!(
                output.status.success(),
                "the firmware on mps2-{} failed ({}):\n{text}{}",
                board.name(),
                output.status,
                String::from_utf8_lossy(&output.stderr)
            );
            return Ok(text);
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            bail!(
                "the firmware on mps2-{} did not finish within {} s",
                board.name(),
                timeout.as_secs()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The value after `key` on the first output line that starts with it.
pub fn field<'a>(output: &'a str, key: &str) -> Option<&'a str> {
    output
        .lines()
        .find_map(|l| l.trim().strip_prefix(key))
        .map(str::trim)
}
