//! `corrdepth demon-table`: see [`corrdepth_host::demon_table`].

use anyhow::Result;
use corrdepth_host::io::write_atomic;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct DemonTableArgs {
    /// The folder holding one `eval --compare` output per set: sun3d/, rgbd/,
    /// scenes11/ and mvs/, each with its metrics.json.
    runs: PathBuf,
    /// Also write the table to this file.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: &DemonTableArgs) -> Result<()> {
    let table = corrdepth_host::demon_table::table_from(&args.runs)?;
    print!("{table}");
    if let Some(out) = &args.out {
        write_atomic(out, table.as_bytes())?;
    }
    Ok(())
}
