//! `repro`: the command line of agmr-repro. Every subcommand that computes
//! takes `--threads` (default: all cores) and `--seed`.
//!
//! Exit codes, as diff and grep have them: 0 success (for `repro diff`:
//! identical), 1 a negative answer (`repro diff`: the runs differ), 2 an
//! error of any kind (bad flags or specs, unreadable files, a busy run folder).

mod cli;

use clap::Parser;

fn main() {
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(2);
        }
    }
}
