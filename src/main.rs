//! `repro`: the command line of agmr-repro. Every subcommand that computes
//! takes `--threads` (default: all cores) and `--seed`.
//!
//! Exit codes, as diff and grep have them: 0 success (for `repro diff`:
//! identical), 1 a negative answer (`repro diff`: the runs differ), 2 an
//! error of any kind (bad flags or specs, unreadable files, a busy run folder).
//! A closed stdout (`repro diff A B | head -1`) ends the command with 0.

mod cli;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    // Without it an interrupt ends the program as before, leaving its
    // temporary files: no reason to refuse the command.
    if let Err(e) = agmr_repro::interrupt::install() {
        eprintln!("warning: temporary files will stay if the program is interrupted: {e}");
    }
    match cli::run(args) {
        Ok(code) => ExitCode::from(u8::try_from(code).unwrap_or(2)),
        // The reader has what it wanted (`repro diff A B | head -1`): not an error.
        Err(e) if closed_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Whether the error is a write to a pipe whose reader has gone.
fn closed_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.downcast_ref::<std::io::Error>().is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe))
}
