//! Property tests of the readers of hostile text: the spec parser
//! (`spec::load`, then every scale resolved) and the run-folder reader
//! (`plan.ron`, `manifest.ron`, each `stage.ron`, as `repro diff` and the
//! stage cache read them). Inputs are a real spec and a real smoke run
//! folder, truncated, with bytes replaced, inserted or deleted, or replaced
//! by garbage. Each must give a result or an error that names the file:
//! never a panic. The test process's address space is capped, so that an
//! unbounded read fails a test instead of exhausting the machine.
//!
//! Cases: [`SPEC_CASES`] and [`RUN_CASES`], drawn from a fixed seed by
//! proptest, so every run tries the same inputs.

mod common;

use agmr_repro::error::Chain;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Mutated specs tried.
const SPEC_CASES: u32 = 4096;

/// Mutated run-folder records tried.
const RUN_CASES: u32 = 2048;

/// The test process's address space (bytes): far above what any case
/// needs, far below what an unbounded read of a large file takes.
const MEMORY_BYTES: u64 = 4 << 30;

/// Caps the address space of this process, once.
fn cap_memory() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let lim = libc::rlimit { rlim_cur: MEMORY_BYTES as libc::rlim_t, rlim_max: MEMORY_BYTES as libc::rlim_t };
        // SAFETY: setrlimit reads the struct it is given and nothing else.
        let rc = unsafe { libc::setrlimit(libc::RLIMIT_AS, &lim) };
        assert_eq!(rc, 0, "setrlimit(RLIMIT_AS): {}", std::io::Error::last_os_error());
    });
}

/// A change to a file's bytes.
#[derive(Clone, Debug)]
enum Mutation {
    /// Only the first part (a fraction of it).
    Truncate(prop::sample::Index),
    /// One byte replaced.
    Replace(prop::sample::Index, u8),
    /// Bytes inserted.
    Insert(prop::sample::Index, Vec<u8>),
    /// A run of bytes removed.
    Delete(prop::sample::Index, usize),
    /// One of the bytes that RON gives a meaning, put somewhere.
    Syntax(prop::sample::Index, prop::sample::Index),
    /// Garbage instead of the file.
    Garbage(Vec<u8>),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let at = any::<prop::sample::Index>;
    prop_oneof![
        at().prop_map(Mutation::Truncate),
        (at(), any::<u8>()).prop_map(|(i, b)| Mutation::Replace(i, b)),
        (at(), prop::collection::vec(any::<u8>(), 1..16)).prop_map(|(i, v)| Mutation::Insert(i, v)),
        (at(), 1usize..64).prop_map(|(i, n)| Mutation::Delete(i, n)),
        (at(), at()).prop_map(|(i, j)| Mutation::Syntax(i, j)),
        prop::collection::vec(any::<u8>(), 0..256).prop_map(Mutation::Garbage),
    ]
}

fn apply(m: &Mutation, bytes: &[u8]) -> Vec<u8> {
    const SYNTAX: &[u8] = b"()[]{},:\"'-.0eE9_ \n/*r#";
    let mut b = bytes.to_vec();
    let at = |i: &prop::sample::Index, b: &[u8]| i.index(b.len().max(1)).min(b.len());
    match m {
        Mutation::Truncate(i) => b.truncate(at(i, &b)),
        Mutation::Replace(i, x) if !b.is_empty() => {
            let i = i.index(b.len());
            b[i] = *x;
        }
        Mutation::Replace(..) => {}
        Mutation::Insert(i, v) => {
            let i = at(i, &b);
            b.splice(i..i, v.iter().copied());
        }
        Mutation::Delete(i, n) => {
            let i = at(i, &b);
            b.drain(i..(i + n).min(b.len()));
        }
        Mutation::Syntax(i, s) => {
            let i = at(i, &b);
            b.insert(i, SYNTAX[s.index(SYNTAX.len())]);
        }
        Mutation::Garbage(g) => b = g.clone(),
    }
    b
}

/// A runner with a fixed seed, no regression files written into the tree
/// and `cases` cases.
fn runner(cases: u32) -> TestRunner {
    let config = Config { cases, failure_persistence: None, ..Config::default() };
    TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &[7; 32]))
}

/// An empty folder of this test process.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("agmr-fuzz-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Whether an error's text names `file` (its path, or its name within a
/// folder the error names).
fn names(err: &str, file: &Path, dir: &Path) -> bool {
    let name = file.file_name().unwrap().to_string_lossy();
    err.contains(&*file.to_string_lossy()) || (err.contains(&*dir.to_string_lossy()) && err.contains(&*name))
}

#[test]
fn a_mutated_spec_gives_a_spec_or_an_error_naming_it() {
    cap_memory();
    let text = std::fs::read(common::runs::spec_path("smoke")).unwrap();
    let d = scratch("spec");
    let path = d.join("specs").join("smoke.ron");
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let t0 = std::time::Instant::now();
    runner(SPEC_CASES)
        .run(&mutation(), |m| {
            std::fs::write(&path, apply(&m, &text)).unwrap();
            match agmr_repro::spec::load(&path) {
                Ok(loaded) => {
                    for scale in loaded.spec().scales.keys() {
                        if let Ok(plan) = loaded.resolve(scale) {
                            let _ = agmr_repro::stage::graph(&plan);
                        }
                    }
                }
                Err(e) => {
                    let err = Chain(&e).to_string();
                    prop_assert!(names(&err, &path, &d), "{m:?}: the error does not name {}: {err}", path.display());
                }
            }
            Ok(())
        })
        .unwrap();
    eprintln!("{SPEC_CASES} mutated specs in {:.1} s", t0.elapsed().as_secs_f64());
    let _ = std::fs::remove_dir_all(&d);
}

/// A smoke run folder of this test process, computed once.
fn smoke_run() -> &'static Path {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| {
        let out = scratch("run").join("run");
        common::runs::run_spec(&common::runs::spec_path("smoke"), &out, 2, &[]);
        out
    })
}

/// Puts a file's bytes back when dropped, whatever the case did.
struct Restore<'a>(&'a Path, Vec<u8>);

impl Drop for Restore<'_> {
    fn drop(&mut self) {
        std::fs::write(self.0, &self.1).unwrap();
    }
}

#[test]
fn a_mutated_run_folder_gives_a_verdict_or_an_error_naming_the_file() {
    cap_memory();
    let clean = smoke_run();
    let work = clean.parent().unwrap().join("work");
    let status = std::process::Command::new("cp").arg("-a").arg(clean).arg(&work).status().unwrap();
    assert!(status.success(), "cp -a");
    let mut files = vec![work.join("plan.ron"), work.join("manifest.ron")];
    let mut stages: Vec<PathBuf> = std::fs::read_dir(work.join("stages")).unwrap().map(|e| e.unwrap().path().join("stage.ron")).collect();
    stages.sort();
    files.extend(stages);
    let plan = agmr_repro::spec::load(&common::runs::spec_path("smoke")).unwrap().resolve("smoke").unwrap();
    let t0 = std::time::Instant::now();
    runner(RUN_CASES)
        .run(&(any::<prop::sample::Index>(), mutation()), |(which, m)| {
            let file = &files[which.index(files.len())];
            let original = std::fs::read(file).unwrap();
            let _restore = Restore(file, original.clone());
            std::fs::write(file, apply(&m, &original)).unwrap();
            // What `repro diff` reads, and what the stage cache reads before a run.
            if let Err(e) = agmr_repro::stage::diff::diff_dirs_noting(clean, &work, &mut |_| {}) {
                let err = Chain(&e).to_string();
                prop_assert!(names(&err, file, &work), "{m:?} of {}: the error does not name it: {err}", file.display());
            }
            let _ = agmr_repro::stage::standing(&plan, &work, &[clean.to_path_buf()]);
            Ok(())
        })
        .unwrap();
    eprintln!("{RUN_CASES} mutated run-folder records in {:.1} s", t0.elapsed().as_secs_f64());
    let _ = std::fs::remove_dir_all(clean.parent().unwrap());
}
