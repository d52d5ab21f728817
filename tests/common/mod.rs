//! Shared helpers of the integration tests: running a program natively and as
//! "another machine" under `qemu-x86_64 -cpu Nehalem` (SSE4.2, no AVX, no FMA).
//! A missing qemu is a test failure, never a skip: CI installs `qemu-user`.
#![allow(dead_code)]

pub mod runs;
pub mod toy;

use std::path::PathBuf;
use std::process::Command;

/// The CPU model that plays "another machine".
pub const OTHER_CPU: &str = "Nehalem";

/// Path of qemu-x86_64; panics with an actionable message if it is missing.
pub fn qemu() -> PathBuf {
    for dir in std::env::var("PATH").unwrap_or_default().split(':') {
        let p = PathBuf::from(dir).join("qemu-x86_64");
        if p.is_file() {
            return p;
        }
    }
    panic!("qemu-x86_64 not found: install the Debian package qemu-user (.ci/run does)");
}

/// Runs `program args` natively or under qemu with the other CPU model and
/// returns stdout; panics with stderr if it fails.
pub fn run(program: &std::path::Path, args: &[&str], under_qemu: bool) -> String {
    let mut cmd = if under_qemu {
        let mut c = Command::new(qemu());
        c.arg("-cpu").arg(OTHER_CPU).arg(program);
        c
    } else {
        Command::new(program)
    };
    cmd.args(args);
    let out = cmd.output().expect("failed to start program");
    assert!(
        out.status.success(),
        "{} {:?} (qemu: {under_qemu}) failed: {}\n{}",
        program.display(),
        args,
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("stdout is not UTF-8")
}

/// Runs one test of the current test binary (by exact name) under qemu with
/// the other CPU model and returns the value of its `HASH=` line. The test
/// computes a hash, prints it and asserts that it is its pinned value, so
/// one assertion holds on this CPU (the test itself, run natively by the
/// suite) and, through this run, on the other CPU; a different hash there
/// fails the run with the test's own message.
pub fn qemu_test_hash(test: &str) -> String {
    let exe = std::env::current_exe().unwrap();
    let out = run(&exe, &[test, "--exact", "--nocapture", "--test-threads", "1"], true);
    assert!(out.contains("1 passed"), "{test} did not run under qemu (not an exact test name?):\n{out}");
    out.lines().find_map(|l| l.strip_prefix("HASH=")).unwrap_or_else(|| panic!("no HASH= line from {test}:\n{out}")).trim().to_string()
}

/// The checkpoint refusal a training's error is, if that is what it is.
pub fn resume_error(e: &agmr_repro::rl::TrainError) -> Option<&agmr_repro::rl::checkpoint::ResumeError> {
    match e {
        agmr_repro::rl::TrainError::Resume(r) => Some(r),
        _ => None,
    }
}

/// The (iteration, step) at which a training's error says the test hook
/// (`RunOpts::stop_at`) stopped it, if that is what it is.
pub fn stopped_at(e: &agmr_repro::rl::TrainError) -> Option<(u64, usize)> {
    use agmr_repro::rl::TrainError;
    match e {
        TrainError::Iteration { iteration, source } => match **source {
            TrainError::Stopped { step } => Some((*iteration, step)),
            _ => None,
        },
        _ => None,
    }
}

/// The `repro` binary built for this test run.
pub fn repro() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_repro"))
}

/// The same binary built with the other profile (debug <-> release), built on
/// demand with cargo so that debug and release can be compared.
pub fn repro_other_profile() -> PathBuf {
    let this = repro();
    let profile_dir = this.parent().unwrap();
    let is_release = profile_dir.ends_with("release");
    let target = profile_dir.parent().unwrap();
    let mut cmd = Command::new(env!("CARGO"));
    cmd.args(["build", "--bin", "repro", "--quiet"]);
    if !is_release {
        cmd.arg("--release");
    }
    cmd.env("CARGO_TARGET_DIR", target);
    let st = cmd.status().expect("cargo build failed to start");
    assert!(st.success(), "building the other profile failed");
    target.join(if is_release { "debug" } else { "release" }).join("repro")
}

/// Runs `repro eval --victim assets/victims/flat.safetensors --terrain flat
/// --threads 1 --record RECORD` with `extra` arguments (attack, episodes, ...);
/// panics with its stderr when it fails.
pub fn eval_flat_record(record: &std::path::Path, extra: &[&str]) {
    let victim = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/victims/flat.safetensors");
    let mut args = vec!["eval", "--victim", victim.to_str().unwrap(), "--terrain", "flat", "--threads", "1"];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--record", record.to_str().unwrap()]);
    let o = Command::new(repro()).args(&args).output().unwrap();
    assert!(o.status.success(), "repro {args:?}: {}", String::from_utf8_lossy(&o.stderr));
}
