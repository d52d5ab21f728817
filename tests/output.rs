//! What `repro` prints goes to a reader that may stop reading: a closed pipe
//! (`repro diff A B | head -1`) ends the command quietly with exit code 0,
//! as ripgrep and the coreutils do, never with a panic (exit 101).

mod common;

use common::runs::{remove, run_spec, spec_path, tmp};
use std::process::{Command, Stdio};

/// Runs `repro ARGS` with its stdout a pipe whose reader is closed at once;
/// returns the exit code and what it printed on stderr.
fn with_closed_stdout(args: &[&str]) -> (Option<i32>, String) {
    let mut child = Command::new(common::repro()).args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("repro starts");
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("repro ends");
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn a_closed_pipe_ends_the_command_with_exit_code_0() {
    let a = tmp("pipe-a");
    let b = tmp("pipe-b");
    run_spec(&spec_path("smoke"), &a, 1, &[]);
    run_spec(&spec_path("smoke"), &b, 1, &[]);
    let (a, b) = (a.to_str().unwrap(), b.to_str().unwrap());
    for args in [vec!["diff", a, b], vec!["sim", "--terrain", "flat", "--steps", "2"], vec!["run", "specs/smoke.ron", "--plan", "--out", a]]
    {
        let (code, err) = with_closed_stdout(&args);
        assert_eq!(code, Some(0), "repro {}: {err}", args.join(" "));
        assert!(!err.contains("panicked") && !err.contains("error"), "repro {}: {err}", args.join(" "));
    }
    remove([a, b]);
}
