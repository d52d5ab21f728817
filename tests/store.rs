//! The run folder as a reviewer relies on it: one writer at a time, `repro
//! diff` rehashing what it compares, stage outputs confined to their folder,
//! no file of the user's lost, and bounded, validated input. Every case runs
//! at smoke scale (a run takes about a second).

mod common;

use common::runs::{modified_smoke, read, repro, run_args, run_spec, spec_path, text, tmp};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn spawn_run(spec: &Path, out: &Path) -> Child {
    Command::new(common::repro())
        .args(run_args(spec, out, "2"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("repro starts")
}

/// Waits until `out`'s lock names `pid`; false if the run ended first.
fn wait_for_lock(out: &Path, child: &mut Child) -> bool {
    let want = format!("pid: {}\n", child.id());
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(30) {
        if std::fs::read_to_string(out.join("repro.lock")).is_ok_and(|t| t.starts_with(&want)) {
            return true;
        }
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    panic!("no lock in {} after 30 s", out.display());
}

/// Leftover temporary folders in a run folder's stages/.
fn leftovers(out: &Path) -> Vec<String> {
    std::fs::read_dir(out.join("stages"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp") || n.contains(".copy"))
        .collect()
}

/// Two runs started together into one folder: the second is refused (exit
/// 2, naming the first's pid, command and start time) and the first leaves
/// the manifest of a clean run. Same spec, and smoke.ron against a copy with
/// another seed (which used to mix the two runs' stages).
#[test]
fn a_second_writer_is_refused_and_the_folder_stays_valid() {
    let clean = tmp("lock-clean");
    run_spec(&spec_path("smoke"), &clean, 2, &[]);
    let want = read(&clean.join("manifest.ron"));
    let d = tmp("lock-seed1");
    let seed1 = modified_smoke(&d, "seed: 0,", "seed: 1,");
    for (case, second) in [("same", spec_path("smoke")), ("seed1", seed1)] {
        let mut refused = 0;
        for attempt in 0..5 {
            let out = tmp(&format!("lock-{case}-{attempt}"));
            let mut a = spawn_run(&spec_path("smoke"), &out);
            let locked = wait_for_lock(&out, &mut a);
            let b = repro(&run_args(&second, &out, "2"));
            let a_pid = a.id();
            let a = a.wait_with_output().unwrap();
            assert!(a.status.success(), "{case}: the first run failed:\n{}", text(&a));
            if locked && b.status.code() == Some(2) {
                let err = String::from_utf8_lossy(&b.stderr);
                assert!(err.contains("is in use by another run") && err.contains(&format!("pid: {a_pid}")), "{case}: {err}");
                assert!(err.contains("command: ") && err.contains("repro run") && err.contains("started: "), "{case}: {err}");
                assert_eq!(read(&out.join("manifest.ron")), want, "{case}: the first run's manifest is not a clean run's");
                assert!(leftovers(&out).is_empty(), "{case}: {:?}", leftovers(&out));
                refused += 1;
                // The folder is whole: a rerun reuses every stage.
                let o = run_spec(&spec_path("smoke"), &out, 2, &[]);
                assert!(String::from_utf8_lossy(&o.stdout).contains("stages: 11, reused: 11"), "{case}: {}", text(&o));
                let _ = std::fs::remove_dir_all(&out);
                break;
            }
            // The first run ended before the second started: both ran, one after the other.
            assert!(b.status.success(), "{case}: the second run neither was refused nor ran:\n{}", text(&b));
            let _ = std::fs::remove_dir_all(&out);
        }
        assert_eq!(refused, 1, "{case}: the first run always ended before the second started");
    }
    // A lock held by another process (here: this test) is named the same way.
    let held = agmr_repro::stage::lock::RunLock::acquire(&clean).unwrap();
    let b = repro(&run_args(&spec_path("smoke"), &clean, "2"));
    assert_eq!(b.status.code(), Some(2), "{}", text(&b));
    assert!(String::from_utf8_lossy(&b.stderr).contains(&format!("pid: {}", std::process::id())), "{}", text(&b));
    drop(held);
    assert_eq!(read(&clean.join("manifest.ron")), want);
    for x in [clean, d] {
        let _ = std::fs::remove_dir_all(x);
    }
}
