//! The `corrdepth` command line. Subcommands arrive with the float reference
//! (synth, estimate, eval, info); today it reports its version.

use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("--version") | Some("-V") => {
            println!("corrdepth {}", env!("CARGO_PKG_VERSION"));
            ExitCode::SUCCESS
        }
        Some("--help") | Some("-h") | None => {
            println!("corrdepth {}\n\nUsage: corrdepth --version\n\nNo subcommands yet: synth, estimate, eval and info come with the float reference.", env!("CARGO_PKG_VERSION"));
            ExitCode::SUCCESS
        }
        Some(other) => {
            eprintln!("error: unknown command `{other}` (try `corrdepth --help`)");
            ExitCode::from(2)
        }
    }
}
