//! The run folder as a reviewer relies on it: one writer at a time, `repro
//! diff` rehashing what it compares, stage outputs confined to their folder,
//! no file of the user's lost, and bounded, validated input. Every case runs
//! at smoke scale (a run takes about a second).

mod common;

use common::runs::{modified_smoke, read, remove, repro, run_args, run_spec, spec_path, text, tmp};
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
    remove([clean, d]);
}

/// A copy of a run folder (files and folders only).
fn copy_run(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_run(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

fn flip_byte(p: &Path) {
    let mut b = std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let i = b.len() / 2;
    b[i] ^= 0x01;
    std::fs::write(p, b).unwrap();
}

/// How a run folder is damaged: (case, what is done to the folder, the
/// words that report it).
type Damage = (&'static str, fn(&Path), &'static [&'static str]);

/// Deleted, edited, truncated and extra files, and an output edited with its stage.ron.
#[rustfmt::skip]
fn damages() -> [Damage; 11] {
    [
        ("every-stage-deleted", |r| {
            for e in std::fs::read_dir(r.join("stages")).unwrap() {
                std::fs::remove_dir_all(e.unwrap().path()).unwrap();
            }
        }, &["stage train-victim-flat: stages/train-victim-flat: missing", "stage render-fig5: stages/render-fig5: missing"]),
        ("one-output-deleted", |r| std::fs::remove_file(r.join("stages/eval-flat-original-none/summary.ron")).unwrap(),
            &["stage eval-flat-original-none: stages/eval-flat-original-none/summary.ron: missing"]),
        ("results-edited", |r| flip_byte(&r.join("results.ron")), &["results.ron: altered"]),
        ("plan-edited", |r| flip_byte(&r.join("plan.ron")), &["plan.ron: altered"]),
        ("figure-edited", |r| flip_byte(&r.join("fig5.svg")), &["fig5.svg: altered"]),
        ("stage-figure-edited", |r| flip_byte(&r.join("stages/render-fig5/fig5.svg")), &["stage render-fig5: stages/render-fig5/fig5.svg: altered"]),
        ("policy-edited", |r| flip_byte(&r.join("stages/train-victim-flat/policy.safetensors")),
            &["stage train-victim-flat: stages/train-victim-flat/policy.safetensors: altered"]),
        ("png-truncated", |r| {
            let p = r.join("fig5.png");
            let n = std::fs::metadata(&p).unwrap().len();
            std::fs::OpenOptions::new().write(true).open(&p).unwrap().set_len(n / 2).unwrap();
        }, &["fig5.png: altered"]),
        ("table-edited", |r| std::fs::write(r.join("table.md"), "| R |\n| 0.971 |\n").unwrap(), &["table.md: altered"]),
        ("extra-files", |r| {
            std::fs::write(r.join("stages/eval-flat-original-none/notes.txt"), "x").unwrap();
            std::fs::write(r.join("fig9.png"), "x").unwrap();
        }, &["stage eval-flat-original-none: stages/eval-flat-original-none/notes.txt: extra", "fig9.png: extra"]),
        ("output-and-record-edited", |r| {
            let s = r.join("stages/eval-flat-original-none");
            let old = agmr_repro::hash::sha256_file(&s.join("summary.ron")).unwrap();
            let t = read(&s.join("summary.ron")).replacen("f: ", "f: 1", 1);
            std::fs::write(s.join("summary.ron"), &t).unwrap();
            let rec = read(&s.join("stage.ron")).replace(&old, &agmr_repro::hash::sha256_bytes(t.as_bytes()));
            std::fs::write(s.join("stage.ron"), rec).unwrap();
        }, &["stage eval-flat-original-none: stages/eval-flat-original-none/stage.ron: differs from the manifest", "summary.ron: altered"]),
    ]
}

/// `repro diff` rehashes every listed file on both sides: a deleted, edited,
/// truncated or extra file is a difference (exit 1) named by stage and path,
/// though the two manifests are equal; a folder that is not a run is an
/// error (exit 2).
#[test]
fn diff_rehashes_every_file_on_both_sides() {
    let a = tmp("diff-a");
    run_spec(&spec_path("smoke"), &a, 2, &[]);
    let d = tmp("diff-cases");
    for (name, tamper, want) in damages() {
        let b = d.join(name);
        copy_run(&a, &b);
        let same = repro(&["diff", a.to_str().unwrap(), b.to_str().unwrap()]);
        assert_eq!(same.status.code(), Some(0), "{name}: a copy is not identical:\n{}", text(&same));
        tamper(&b);
        for (x, y, side) in [(&a, &b, "B ("), (&b, &a, "A (")] {
            let o = repro(&["diff", x.to_str().unwrap(), y.to_str().unwrap()]);
            let out = text(&o);
            assert_eq!(o.status.code(), Some(1), "{name}: {out}");
            assert!(out.contains(side) && out.contains("does not match its own records"), "{name}: {out}");
            for w in want {
                assert!(out.contains(w), "{name}: no {w:?} in:\n{out}");
            }
        }
    }
    // A stage folder of another plan is named, but is no difference.
    let c = d.join("other-plan");
    copy_run(&a, &c);
    copy_run(&a.join("stages/eval-flat-original-none"), &c.join("stages/eval-flat-original-pgd-0.25"));
    let o = repro(&["diff", a.to_str().unwrap(), c.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr)
            .contains("note: B has stage folders its manifest does not list (not compared): eval-flat-original-pgd-0.25"),
        "{}",
        text(&o)
    );
    // Errors: no folder, a folder that is no run.
    for (x, why) in [(d.join("nothing"), "no such folder"), (d.clone(), "manifest.ron")] {
        let o = repro(&["diff", a.to_str().unwrap(), x.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        assert!(text(&o).contains("not a run folder") && text(&o).contains(why), "{}", text(&o));
    }
    remove([a, d]);
}

/// A stage is reused only when its outputs are regular files inside its
/// folder with the sha256 its record and the run's manifest give them: an
/// output edited together with its stage.ron, a `..` output path, and an
/// output replaced by a symbolic link are recomputed in place and not taken
/// through --reuse.
#[test]
fn a_stage_is_reused_only_with_confined_outputs_matching_the_manifest() {
    let clean = tmp("confine-clean");
    run_spec(&spec_path("smoke"), &clean, 2, &[]);
    let want = read(&clean.join("manifest.ron"));
    let stage = "eval-flat-original-none";
    // (case, tamper, what the warning says)
    type Tamper = fn(&Path);
    let cases: [(&str, Tamper, &str); 3] = [
        (
            "record-edited",
            |r| {
                let s = r.join("stages/eval-flat-original-none");
                let old = agmr_repro::hash::sha256_file(&s.join("summary.ron")).unwrap();
                let t = read(&s.join("summary.ron")).replacen("r: (", "r: (0.971", 1);
                std::fs::write(s.join("summary.ron"), &t).unwrap();
                let rec = read(&s.join("stage.ron")).replace(&old, &agmr_repro::hash::sha256_bytes(t.as_bytes()));
                std::fs::write(s.join("stage.ron"), rec).unwrap();
            },
            "not the ones manifest.ron lists",
        ),
        (
            "path-leaves",
            |r| {
                let s = r.join("stages/eval-flat-original-none");
                let outside = r.parent().unwrap().join("outside.bin");
                std::fs::copy(s.join("rollout.bin"), &outside).unwrap();
                let rec = read(&s.join("stage.ron")).replace("\"rollout.bin\"", "\"../../../outside.bin\"");
                std::fs::write(s.join("stage.ron"), rec).unwrap();
                // Without a manifest only the path rule can catch it.
                std::fs::remove_file(r.join("manifest.ron")).unwrap();
            },
            "leaves the stage folder",
        ),
        (
            "symlink",
            |r| {
                let s = r.join("stages/eval-flat-original-none");
                let outside = r.parent().unwrap().join("outside-summary.ron");
                std::fs::rename(s.join("summary.ron"), &outside).unwrap();
                std::os::unix::fs::symlink(&outside, s.join("summary.ron")).unwrap();
            },
            "is a symbolic link",
        ),
    ];
    for (name, tamper, why) in cases {
        let d = tmp(&format!("confine-{name}"));
        let (a, b) = (d.join("a"), d.join("b"));
        copy_run(&clean, &a);
        tamper(&a);
        // Through --reuse: passed over, recomputed.
        let o = run_spec(&spec_path("smoke"), &b, 2, &["--reuse", a.to_str().unwrap()]);
        let out = text(&o);
        // Without a manifest the two renders, which only it vouches for, are computed again too.
        let reused = if name == "path-leaves" { 8 } else { 10 };
        assert!(out.contains(&format!("stages: 11, reused: {reused}")), "{name}: {out}");
        assert!(out.contains(&format!("warning: stage {stage}")) && out.contains(why) && out.contains("not reused"), "{name}: {out}");
        assert_eq!(read(&b.join("manifest.ron")), want, "{name}: --reuse");
        // In place: recomputed. A record that no longer lists rollout.bin
        // leaves it unlisted: the run will not delete it and stops, naming it.
        if name == "path-leaves" {
            let o = repro(&run_args(&spec_path("smoke"), &a, "2"));
            assert_eq!(o.status.code(), Some(2), "{name}: {}", text(&o));
            assert!(text(&o).contains("did not write: rollout.bin"), "{name}: {}", text(&o));
            assert!(d.join("outside.bin").is_file());
            std::fs::remove_file(a.join("stages/eval-flat-original-none/rollout.bin")).unwrap();
        }
        let o = run_spec(&spec_path("smoke"), &a, 2, &[]);
        let out = text(&o);
        assert!(out.contains("stages: 11, reused: 10"), "{name}: {out}");
        assert!(out.contains(&format!("warning: stage {stage}: stored")) && out.contains(why), "{name}: {out}");
        assert_eq!(read(&a.join("manifest.ron")), want, "{name}: in place");
        let _ = std::fs::remove_dir_all(&d);
    }
    let _ = std::fs::remove_dir_all(&clean);
}

/// No data loss: `--out` refuses a non-empty folder that is no run folder;
/// `--fresh` and the recomputation of a stage remove only what the run wrote
/// and listed, and stop, naming the file, where a stage folder holds another.
#[test]
fn a_run_removes_only_what_it_wrote() {
    let d = tmp("keep");
    // A folder of the user's.
    let user = d.join("mine");
    std::fs::create_dir_all(&user).unwrap();
    std::fs::write(user.join("plan.ron"), "my plan").unwrap();
    let o = repro(&run_args(&spec_path("smoke"), &user, "2"));
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("is not empty and is not a run folder"), "{}", text(&o));
    assert_eq!(common::runs::list(&user), ["plan.ron"], "the user's folder was written to");
    assert_eq!(read(&user.join("plan.ron")), "my plan");
    // A run folder with a file of the user's in a stage folder and a folder of the user's in stages/.
    let run = d.join("run");
    run_spec(&spec_path("smoke"), &run, 2, &[]);
    let want = read(&run.join("manifest.ron"));
    let note = run.join("stages/eval-flat-original-none/note.txt");
    std::fs::write(&note, "keep me").unwrap();
    std::fs::create_dir_all(run.join("stages/my-notes")).unwrap();
    std::fs::write(run.join("stages/my-notes/a.txt"), "keep me too").unwrap();
    let o = repro(&run_args(&spec_path("smoke"), &run, "2").into_iter().chain(["--fresh"]).collect::<Vec<_>>());
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("eval-flat-original-none/note.txt") && text(&o).contains("nothing was removed"), "{}", text(&o));
    assert!(run.join("stages/train-victim-flat/stage.ron").is_file(), "--fresh removed stages before refusing");
    // Recomputing a corrupted stage must not take the user's file with it.
    flip_byte(&run.join("stages/eval-flat-original-none/summary.ron"));
    let o = repro(&run_args(&spec_path("smoke"), &run, "2"));
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("note.txt"), "{}", text(&o));
    assert_eq!(read(&note), "keep me");
    // Moved away, --fresh recomputes every stage and leaves the user's folder.
    std::fs::remove_file(&note).unwrap();
    let o = run_spec(&spec_path("smoke"), &run, 2, &["--fresh"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("stages: 11, reused: 0"), "{}", text(&o));
    assert_eq!(read(&run.join("stages/my-notes/a.txt")), "keep me too");
    assert_eq!(read(&run.join("manifest.ron")), want);
    // --reuse of a folder that does not exist, or is no run, is an error naming the flag.
    for r in [d.join("nothing"), user.clone()] {
        let o = repro(&run_args(&spec_path("smoke"), &run, "2").into_iter().chain(["--reuse", r.to_str().unwrap()]).collect::<Vec<_>>());
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        assert!(text(&o).contains(&format!("--reuse {}", r.display())), "{}", text(&o));
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// Replaces `old` by `new` in the run's text files that record hashes.
fn rewrite_records(run: &Path, stage: &str, old: &str, new: &str) {
    for f in [run.join("manifest.ron"), run.join("stages").join(stage).join("stage.ron")] {
        std::fs::write(&f, read(&f).replace(old, new)).unwrap();
    }
}

/// A forgery the records cannot reveal: `file` of `stage` replaced by
/// `bytes` with its stage.ron (and sidecar) to match, the manifest deleted,
/// and the run repeated so that every later stage, results.ron and the
/// manifest are recomputed from the forged file.
fn forge(run: &Path, stage: &str, file: &str, bytes: &[u8]) {
    let dir = run.join("stages").join(stage);
    let old = agmr_repro::hash::sha256_file(&dir.join(file)).unwrap();
    let new = agmr_repro::hash::sha256_bytes(bytes);
    std::fs::write(dir.join(file), bytes).unwrap();
    let sidecar = dir.join(format!("{file}.sha256"));
    if sidecar.exists() {
        std::fs::write(&sidecar, format!("{new}  {file}\n")).unwrap();
    }
    rewrite_records(run, stage, &old, &new);
    std::fs::remove_file(run.join("manifest.ron")).unwrap();
    run_spec(&spec_path("smoke"), run, 2, &[]);
    let (code, out) = {
        let o = repro(&["diff", run.to_str().unwrap(), run.to_str().unwrap()]);
        (o.status.code(), text(&o))
    };
    assert_eq!(code, Some(0), "the forged run is not consistent: {out}");
}

fn audit(run: &Path, extra: &[&str]) -> (Option<i32>, String) {
    let mut args = vec!["audit", run.to_str().unwrap(), "--threads", "2"];
    args.extend_from_slice(extra);
    let o = repro(&args);
    (o.status.code(), text(&o))
}

/// `repro audit` passes a clean run and catches what the records alone
/// cannot: an output edited together with its stage.ron and the manifest
/// (re-execution), a policy replaced consistently (the evaluations that read
/// it, and the training stage with --stage), a stage of older code, a
/// deleted stage and an edited results.ron.
#[test]
fn audit_re_executes_and_catches_consistent_tampering() {
    let clean = tmp("audit-clean");
    run_spec(&spec_path("smoke"), &clean, 2, &[]);
    let (code, out) = audit(&clean, &[]);
    assert_eq!(code, Some(0), "{out}");
    assert!(
        out.contains("eval-flat-original-fgsm-0.125") && out.contains("recomputed-identical") && out.contains("0 tampered, 0 stale"),
        "{out}"
    );
    assert!(out.contains("train-victim-flat") && out.contains(" verified"), "{out}");
    let d = tmp("audit-cases");
    // An evaluation summary with a better R, carried consistently into
    // Table 2: only re-execution can tell.
    let a = d.join("summary");
    copy_run(&clean, &a);
    let s = a.join("stages/eval-flat-original-fgsm-0.125/summary.ron");
    let t = read(&s);
    let i = t.find("r: (").unwrap() + 4;
    let j = i + t[i..].find(')').unwrap();
    let mean_end = i + t[i..j].find(',').unwrap();
    forge(&a, "eval-flat-original-fgsm-0.125", "summary.ron", format!("{}0.971{}", &t[..i], &t[mean_end..]).as_bytes());
    assert!(read(&a.join("results.ron")).contains("r: (0.971"), "the forged R did not reach the results");
    let (code, out) = audit(&a, &[]);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains("eval-flat-original-fgsm-0.125") && out.contains("tampered: re-executed, summary.ron has sha256"), "{out}");
    // The victim's policy replaced, every later stage computed from it: the
    // default audit (evaluations and renders) cannot tell, re-training it can.
    let b = d.join("policy");
    copy_run(&clean, &b);
    forge(&b, "train-victim-flat", "policy.safetensors", &std::fs::read(clean.join("stages/defend-flat/policy.safetensors")).unwrap());
    let (code, out) = audit(&b, &[]);
    assert_eq!(code, Some(0), "{out}");
    let (code, out) = audit(&b, &["--stage", "train-victim-flat"]);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains("train-victim-flat") && out.contains("tampered: re-executed, policy.safetensors"), "{out}");
    // A record whose inputs are not its inputs' outputs.
    let r = d.join("inputs");
    copy_run(&clean, &r);
    let p = r.join("stages/train-victim-flat/policy.safetensors");
    let (old, other) =
        (agmr_repro::hash::sha256_file(&p).unwrap(), std::fs::read(clean.join("stages/defend-flat/policy.safetensors")).unwrap());
    std::fs::write(&p, &other).unwrap();
    rewrite_records(&r, "train-victim-flat", &old, &agmr_repro::hash::sha256_bytes(&other));
    let (code, out) = audit(&r, &[]);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains("eval-flat-original-none") && out.contains("tampered: its recorded inputs are not its inputs' outputs"), "{out}");
    // A stage keyed by the previous code version.
    let c = d.join("stale");
    copy_run(&clean, &c);
    let plan: agmr_repro::spec::Plan = ron::from_str(&read(&c.join("plan.ron"))).unwrap();
    let m: agmr_repro::stage::Manifest = ron::from_str(&read(&c.join("manifest.ron"))).unwrap();
    let def = agmr_repro::stage::graph(&plan).into_iter().find(|s| s.name == "eval-flat-original-none").unwrap();
    let rec = m.stages.iter().find(|s| s.name == def.name).unwrap();
    let v = agmr_repro::stage::CODE_VERSION.eval - 1;
    rewrite_records(&c, &def.name, &rec.key, &agmr_repro::stage::stage_key_of_version(&def, &rec.inputs, v));
    let (code, out) = audit(&c, &[]);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains(&format!("stale code version (keyed by code version {v}")), "{out}");
    // A deleted stage and an edited results.ron.
    let e = d.join("deleted");
    copy_run(&clean, &e);
    std::fs::remove_dir_all(e.join("stages/render-fig5")).unwrap();
    flip_byte(&e.join("results.ron"));
    let (code, out) = audit(&e, &[]);
    assert_eq!(code, Some(1), "{out}");
    assert!(
        out.contains("render-fig5") && out.contains("tampered: stages/render-fig5: missing") && out.contains("results.ron: altered"),
        "{out}"
    );
    // Every damage repro diff reports, repro audit reports too.
    for (name, tamper, want) in damages() {
        let x = d.join(format!("damage-{name}"));
        copy_run(&clean, &x);
        tamper(&x);
        let (code, out) = audit(&x, &[]);
        assert_eq!(code, Some(1), "{name}: {out}");
        assert!(out.contains("tampered") || out.contains("altered") || out.contains("extra"), "{name}: {out}");
        for w in want.iter().filter(|w| !w.starts_with("stage ")) {
            assert!(out.contains(w), "{name}: no {w:?} in:\n{out}");
        }
    }
    // No run: an error.
    let (code, out) = audit(&d.join("nothing"), &[]);
    assert_eq!(code, Some(2), "{out}");
    remove([clean, d]);
}

/// Each run writes platform.ron (CPU, ISA, OS, rustc, crates, git) outside
/// every hash: runs from other machines are still identical, and diff shows
/// both records.
#[test]
fn the_platform_record_is_beside_the_run_outside_every_hash() {
    let a = tmp("platform-a");
    run_spec(&spec_path("smoke"), &a, 2, &[]);
    let p = read(&a.join("platform.ron"));
    for f in ["cpu:", "isa:", "os:", "rustc: \"rustc ", "rapier3d", "git_commit:", "git_dirty:"] {
        assert!(p.contains(f), "platform.ron has no {f}:\n{p}");
    }
    assert!(!read(&a.join("manifest.ron")).contains("platform"), "the manifest lists the platform record");
    let b = tmp("platform-b");
    copy_run(&a, &b);
    std::fs::write(b.join("platform.ron"), p.replacen("cpu: \"", "cpu: \"Another CPU, ", 1)).unwrap();
    let o = repro(&["diff", a.to_str().unwrap(), b.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), "identical");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("the runs come from different machines") && err.contains("Another CPU"), "{err}");
    remove([a, b]);
}

/// Every `repro run` into a folder adds its row to `journal.csv` as it
/// ends, finished or stopped by a signal (a run resumed across machines sums
/// its rows to its whole wall time). The journal is in no hash, and the
/// audit counts it as the run's own.
#[test]
fn each_run_into_a_folder_adds_its_row_to_the_journal() {
    use std::os::unix::process::ExitStatusExt;
    let a = tmp("journal");
    run_spec(&spec_path("smoke"), &a, 2, &[]);
    let want = read(&a.join("manifest.ron"));
    let mut stopped = None;
    for _ in 0..5 {
        // The victim's training to recompute: a run that lasts long enough to be stopped.
        std::fs::remove_dir_all(a.join("stages/train-victim-flat")).unwrap();
        let mut child = spawn_run(&spec_path("smoke"), &a);
        let pid = child.id();
        // Stopped once it trains (its journal row is started by then), or
        // not at all if it ends first.
        let training = a.join(format!("stages/train-victim-flat.tmp-{pid}"));
        let in_training = wait_for_lock(&a, &mut child) && {
            while !training.exists() && child.try_wait().unwrap().is_none() {
                std::thread::sleep(Duration::from_millis(1));
            }
            training.exists()
        };
        let kill = Command::new("kill").arg("-TERM").arg(pid.to_string()).status().unwrap();
        let o = child.wait_with_output().unwrap();
        if in_training && kill.success() && o.status.signal() == Some(15) {
            stopped = Some(pid);
            break;
        }
        assert!(o.status.success(), "neither stopped nor finished:\n{}", text(&o));
    }
    let stopped = stopped.expect("every run finished before SIGTERM reached it");
    run_spec(&spec_path("smoke"), &a, 2, &[]);
    assert_eq!(read(&a.join("manifest.ron")), want, "the journal changed a hash");
    let journal = read(&a.join("journal.csv"));
    let mut lines = journal.lines();
    assert_eq!(lines.next(), Some("started,ended,wall_s,host,pid,how"), "{journal}");
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap();
    for r in &rows {
        assert_eq!(r.len(), 6, "{journal}");
        assert!(r[0].ends_with(" UTC") && r[1].ends_with(" UTC") && r[0] <= r[1], "{journal}");
        assert!(r[2].parse::<f64>().is_ok_and(|w| w >= 0.0) && r[3] == host.trim(), "{journal}");
    }
    let how: Vec<&str> = rows.iter().map(|r| r[5]).collect();
    assert_eq!(how.first(), Some(&"finished"), "{journal}");
    assert_eq!(how.last(), Some(&"finished"), "{journal}");
    let stop = rows.iter().find(|r| r[5] == "SIGTERM").unwrap_or_else(|| panic!("no SIGTERM row: {journal}"));
    assert_eq!(stop[4], stopped.to_string(), "{journal}");
    assert_eq!(audit(&a, &[]).0, Some(0), "the audit refuses the journal");
    // A journal that is no file of the run's own is refused before the run
    // computes anything, and what it points at is left alone.
    let target = a.with_extension("elsewhere");
    std::fs::write(&target, "a file of the user's\n").unwrap();
    std::fs::remove_file(a.join("journal.csv")).unwrap();
    std::os::unix::fs::symlink(&target, a.join("journal.csv")).unwrap();
    let fifo = a.with_extension("fifo-run");
    copy_run(&a, &fifo);
    std::fs::remove_file(fifo.join("journal.csv")).unwrap();
    assert!(Command::new("mkfifo").arg(fifo.join("journal.csv")).status().unwrap().success());
    for (run, what) in [(&a, "a symbolic link"), (&fifo, "a FIFO")] {
        std::fs::remove_dir_all(run.join("stages/train-victim-flat")).unwrap();
        let o = repro(&run_args(&spec_path("smoke"), run, "2"));
        assert_eq!(o.status.code(), Some(2), "{what}: {}", text(&o));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(&format!("{}: it is {what}", run.join("journal.csv").display())), "{what}: {err}");
        assert!(!run.join("stages/train-victim-flat").exists(), "{what}: the run computed a stage");
    }
    assert_eq!(read(&target), "a file of the user's\n");
    remove([a, fifo, target]);
}

/// A folder a run is writing is not audited.
#[test]
fn audit_refuses_a_folder_being_written() {
    let a = tmp("audit-busy");
    run_spec(&spec_path("smoke"), &a, 2, &[]);
    let held = agmr_repro::stage::lock::RunLock::acquire(&a).unwrap();
    let (code, out) = audit(&a, &[]);
    assert_eq!(code, Some(2), "{out}");
    assert!(out.contains("is in use by another run") && out.contains(&format!("pid: {}", std::process::id())), "{out}");
    drop(held);
    assert_eq!(audit(&a, &[]).0, Some(0));
    remove([a]);
}

/// A copy at `a` of the finished smoke run `clean` as a run killed while
/// training the flat victim leaves it: that stage back in the temporary
/// folder of process `pid` with its outputs and `extra` files removed, and
/// no manifest. Returns the temporary folder.
fn killed_in_training(clean: &Path, a: &Path, pid: &str, extra: &[&str]) -> std::path::PathBuf {
    copy_run(clean, a);
    let stage = a.join("stages/train-victim-flat");
    let left = a.join(format!("stages/train-victim-flat.tmp-{pid}"));
    let rec: agmr_repro::stage::StageRecord = ron::from_str(&read(&stage.join("stage.ron"))).unwrap();
    std::fs::rename(&stage, &left).unwrap();
    for f in ["stage.ron", "curve.csv", "policy.safetensors", "policy.safetensors.sha256"].iter().chain(extra) {
        std::fs::remove_file(left.join(f)).unwrap();
    }
    std::fs::write(left.join("pending.key"), &rec.key).unwrap();
    std::fs::remove_file(a.join("manifest.ron")).unwrap();
    left
}

/// A run folder carried to another path mid-training (as a committed run
/// folder is checked out on another machine: its lock file still names the
/// process of the machine it left) resumes there from the newest checkpoint
/// to the manifest of the run that never stopped, and says whose lock it
/// found.
#[test]
fn a_run_folder_moved_mid_training_resumes_to_the_same_manifest() {
    let clean = tmp("moved-clean");
    run_spec(&spec_path("smoke"), &clean, 2, &[]);
    let want = read(&clean.join("manifest.ron"));
    let a = tmp("moved-a");
    // As a run stopped after the victim's first of two checkpoints leaves it.
    let left = killed_in_training(&clean, &a, "4000001", &["ckpt/iter-000002.safetensors", "ckpt/iter-000002.safetensors.sha256"]);
    std::fs::write(left.join("ckpt/latest"), "iter-000001.safetensors\n").unwrap();
    let holder = "pid: 4000001\nhost: another-machine\ncommand: repro run specs/smoke.ron\nstarted: 2026-12-24 09:00:00 UTC\n";
    std::fs::write(a.join("repro.lock"), holder).unwrap();
    let b = tmp("moved-b").join("elsewhere/run");
    std::fs::create_dir_all(b.parent().unwrap()).unwrap();
    std::fs::rename(&a, &b).unwrap();
    // --plan counts only what is left of the stopped training.
    let plan = repro(&["run", spec_path("smoke").to_str().unwrap(), "--scale", "smoke", "--out", b.to_str().unwrap(), "--plan"]);
    let plan = String::from_utf8_lossy(&plan.stdout).into_owned();
    let victim = plan.lines().find(|l| l.starts_with("train-victim-flat ")).unwrap_or_default();
    assert!(victim.contains("resumes at 1/2"), "{plan}");
    assert!(plan.contains("1 resume from their checkpoints"), "{plan}");
    let o = repro(&["run", spec_path("smoke").to_str().unwrap(), "--scale", "smoke", "--out", b.to_str().unwrap(), "--threads", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("was left by a run that no longer holds it (pid: 4000001, host: another-machine,"), "{err}");
    assert!(String::from_utf8_lossy(&o.stdout).contains("stages: 11, reused: 10"), "{}", text(&o));
    assert_eq!(read(&b.join("manifest.ron")), want, "the moved run resumed to other bits");
    assert!(leftovers(&b).is_empty(), "{:?}", leftovers(&b));
    remove([clean, b.parent().unwrap().parent().unwrap().to_path_buf()]);
}

/// A training stage a killed run left in its temporary folder (another,
/// dead process's `<stage>.tmp-<pid>`) is adopted by the next run and
/// resumed from its checkpoints, with the same result.
#[test]
fn a_killed_runs_training_is_resumed_from_its_temporary_folder() {
    let clean = tmp("resume-clean");
    run_spec(&spec_path("smoke"), &clean, 2, &[]);
    let want = read(&clean.join("manifest.ron"));
    let a = tmp("resume-a");
    // As a run killed after the victim's last checkpoint leaves it.
    let left = killed_in_training(&clean, &a, "4000000", &[]);
    // The last checkpoint, dated long ago: resumed from, it is not written again.
    let then = std::time::UNIX_EPOCH + Duration::from_secs(1_000_000_000);
    std::fs::File::options().write(true).open(left.join("ckpt/iter-000002.safetensors")).unwrap().set_modified(then).unwrap();
    let o = run_spec(&spec_path("smoke"), &a, 2, &[]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("stages: 11, reused: 10"), "{}", text(&o));
    let ckpt = std::fs::metadata(a.join("stages/train-victim-flat/ckpt/iter-000002.safetensors")).unwrap();
    assert_eq!(ckpt.modified().unwrap(), then, "the victim was trained again instead of resumed");
    assert_eq!(read(&a.join("manifest.ron")), want, "the resumed run differs");
    assert!(leftovers(&a).is_empty(), "{:?}", leftovers(&a));
    remove([clean, a]);
}
