//! Run folders for the tests of `repro run`, `repro diff` and the store:
//! scratch folders, the smoke spec and variants of it, and the binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn spec_path(name: &str) -> PathBuf {
    root().join("specs").join(format!("{name}.ron"))
}

/// An empty scratch folder of this test process.
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("agmr-specs-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn repro(args: &[&str]) -> Output {
    Command::new(super::repro()).args(args).output().expect("repro runs")
}

/// The arguments of `repro run SPEC` at smoke scale into `out`, quietly.
pub fn run_args<'a>(spec: &'a Path, out: &'a Path, threads: &'a str) -> Vec<&'a str> {
    vec!["run", spec.to_str().unwrap(), "--scale", "smoke", "--out", out.to_str().unwrap(), "--threads", threads, "-q"]
}

/// `repro run SPEC` at smoke scale into `out`; panics if it fails.
pub fn run_spec(spec: &Path, out: &Path, threads: usize, extra: &[&str]) -> Output {
    let t = threads.to_string();
    let mut args = run_args(spec, out, &t);
    args.extend_from_slice(extra);
    let o = repro(&args);
    assert!(o.status.success(), "repro run {} failed:\n{}", spec.display(), String::from_utf8_lossy(&o.stderr));
    o
}

pub fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("cannot read {}: {e}", p.display()))
}

/// A copy of specs/smoke.ron with `from` replaced (once) by `to`, in its own specs/ folder.
pub fn modified_smoke(dir: &Path, from: &str, to: &str) -> PathBuf {
    modified_spec(dir, "smoke", from, to)
}

/// A copy of specs/NAME.ron with `from` replaced (once) by `to`, in its own specs/ folder.
pub fn modified_spec(dir: &Path, name: &str, from: &str, to: &str) -> PathBuf {
    let text = read(&spec_path(name));
    assert!(text.contains(from), "specs/{name}.ron has no {from:?}");
    let specs = dir.join("specs");
    std::fs::create_dir_all(&specs).unwrap();
    let p = specs.join(format!("{name}.ron"));
    std::fs::write(&p, text.replacen(from, to, 1)).unwrap();
    p
}

/// stdout and stderr of a finished command, for assertion messages.
pub fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// The names in a folder, sorted.
pub fn list(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// Removes the scratch folders of a test.
pub fn remove<P: AsRef<Path>>(dirs: impl IntoIterator<Item = P>) {
    for d in dirs {
        let _ = std::fs::remove_dir_all(d);
    }
}
