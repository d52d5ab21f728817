//! Hostile input at the command line: paths that are no UTF-8, files that
//! are no regular files (FIFOs, devices) or never end, and outputs that
//! would replace an input or a file of the user's. Each must give a clear
//! error (exit 2) or the documented safe behaviour: never a panic (101), an
//! abort (134), a kill (137) or a hang. Every command runs with a deadline
//! and a cap on its address space, so that a hang or an unbounded read fails
//! the test instead of stalling or exhausting the machine.

mod common;

use common::runs::{spec_path, tmp};
use std::ffi::{OsStr, OsString};
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The address space a command may use (KiB, as `ulimit -v` takes it):
/// far above what any case needs, far below what an unbounded read takes.
const MEMORY_KIB: u64 = 4 << 20;

/// How long a command may take; every case here takes a few seconds.
const DEADLINE: Duration = Duration::from_secs(60);

/// Runs `repro args` under [`MEMORY_KIB`] and [`DEADLINE`]; panics (after
/// killing it) if it outlives the deadline.
fn repro<S: AsRef<OsStr>>(args: &[S]) -> Output {
    wait(args, spawn(args, &[]))
}

/// Starts `repro args` under [`MEMORY_KIB`] with the variables `env` set
/// (`exec`: the child's pid is repro's).
fn spawn<S: AsRef<OsStr>>(args: &[S], env: &[(&str, &OsStr)]) -> std::process::Child {
    Command::new("sh")
        .arg("-c")
        .arg(format!("ulimit -v {MEMORY_KIB} && exec \"$0\" \"$@\""))
        .arg(common::repro())
        .args(args)
        .envs(env.iter().copied())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("repro starts")
}

/// Waits for the started `repro args` under [`DEADLINE`].
fn wait<S: AsRef<OsStr>>(args: &[S], mut child: std::process::Child) -> Output {
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > DEADLINE {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!("repro {:?} hung (killed after {DEADLINE:?}):\n{}", os(args), text(&o));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn os<S: AsRef<OsStr>>(args: &[S]) -> Vec<OsString> {
    args.iter().map(|a| a.as_ref().to_owned()).collect()
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// Asserts exit `code`; returns stderr.
fn exits(o: &Output, code: i32, what: &str) -> String {
    assert_eq!(o.status.code(), Some(code), "{what}: {}\n{}", o.status, text(o));
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `dir/name` with `name` given as raw bytes.
fn raw(dir: &Path, name: &[u8]) -> PathBuf {
    dir.join(OsStr::from_bytes(name))
}

/// `repro run specs/smoke.ron` at smoke scale into `out`, quietly, with `extra`.
fn run_smoke(out: &Path, extra: &[&OsStr]) -> Output {
    let spec = spec_path("smoke");
    let mut args: Vec<&OsStr> = vec!["run".as_ref(), spec.as_os_str()];
    args.extend(["--scale", "smoke", "--threads", "2", "-q", "--out"].map(OsStr::new));
    args.push(out.as_os_str());
    args.extend_from_slice(extra);
    repro(&args)
}

/// A run folder, a `--reuse` folder and `repro stage`'s folder whose names
/// are no UTF-8: each command works, as with any other name (the lock's
/// holder record writes the bad bytes as U+FFFD).
#[test]
fn paths_that_are_no_utf8_work_as_any_other() {
    let d = tmp("hostile-utf8");
    let out = raw(&d, b"run\xff");
    exits(&run_smoke(&out, &[]), 0, "run --out (no UTF-8)");
    assert!(out.join("manifest.ron").is_file(), "no manifest in the run folder");
    let other = d.join("other");
    let o = run_smoke(&other, &["--reuse".as_ref(), out.as_os_str()]);
    exits(&o, 0, "run --reuse (no UTF-8)");
    assert!(String::from_utf8_lossy(&o.stdout).contains("reused: 11"), "{}", text(&o));
    let manifest = std::fs::read_to_string(out.join("manifest.ron")).unwrap();
    let o = repro(&["stage".as_ref(), out.as_os_str(), OsStr::new(first_stage(&manifest)), "-q".as_ref()]);
    let err = exits(&o, 0, "stage (no UTF-8)");
    assert!(String::from_utf8_lossy(&o.stdout).contains("stored"), "{}{err}", text(&o));
    let _ = std::fs::remove_dir_all(&d);
}

/// The first stage's name in a manifest.ron (`name: "..."`).
fn first_stage(manifest: &str) -> &str {
    let at = manifest.find("name: \"").expect("manifest.ron names its stages") + "name: \"".len();
    &manifest[at..at + manifest[at..].find('"').unwrap()]
}

/// Arguments of mixed kinds (text, paths) as one list.
fn a(parts: &[&dyn AsRef<OsStr>]) -> Vec<OsString> {
    parts.iter().map(|p| p.as_ref().to_owned()).collect()
}

fn mkfifo(p: &Path) {
    assert!(Command::new("mkfifo").arg(p).status().expect("mkfifo runs").success(), "mkfifo {}", p.display());
}

/// A copy of the committed flat victim in `dir`, with its sidecar.
fn victim(dir: &Path) -> PathBuf {
    let from = common::runs::root().join("assets/victims/flat.safetensors");
    let to = dir.join("v.safetensors");
    std::fs::copy(&from, &to).unwrap();
    std::fs::copy(agmr_repro::nn::io::sha_path(&from), agmr_repro::nn::io::sha_path(&to)).unwrap();
    to
}

/// A training log that is a device (its read never ends) or a FIFO (its
/// open blocks until a writer comes): `repro curves` refuses it at once,
/// naming it.
#[test]
fn a_log_that_is_no_regular_file_is_refused() {
    let d = tmp("hostile-log");
    let fifo = d.join("log.csv");
    mkfifo(&fifo);
    for (log, kind) in [(Path::new("/dev/zero"), "a character device"), (&fifo, "a FIFO")] {
        let label = OsString::from_iter([OsStr::new("a="), log.as_os_str()]);
        let o = repro(&a(&[&"curves", &"--log", &label, &"--columns", &"reward", &"--out", &d.join("c.svg")]));
        let err = exits(&o, 2, &format!("curves --log a={}", log.display()));
        assert!(err.contains(&format!("{}: it is {kind}, not a regular file", log.display())), "{err}");
        assert!(!d.join("c.svg").exists(), "a figure was drawn");
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// No hash covers a weights file's `.sha256` sidecar, so it is read before
/// anything is checked: as a FIFO, or a link to /dev/zero, it is refused at
/// once, naming it (`repro eval --victim`, and `repro audit` re-executing
/// the stages that load a stored policy).
#[test]
fn a_sidecar_that_is_no_regular_file_is_refused() {
    let d = tmp("hostile-sidecar");
    let v = victim(&d);
    let side = agmr_repro::nn::io::sha_path(&v);
    std::fs::remove_file(&side).unwrap();
    mkfifo(&side);
    let eval = |what: &str| {
        let o = repro(&a(&[&"eval", &"--victim", &v, &"--terrain", &"flat", &"--episodes", &"1", &"--threads", &"1"]));
        exits(&o, 2, what)
    };
    let err = eval("eval, the sidecar a FIFO");
    assert!(err.contains(&format!("{}: it is a FIFO, not a regular file", side.display())), "{err}");
    std::fs::remove_file(&side).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &side).unwrap();
    let err = eval("eval, the sidecar /dev/zero");
    assert!(err.contains(&format!("{}: it is a character device", side.display())), "{err}");

    let out = d.join("run");
    exits(&run_smoke(&out, &[]), 0, "run");
    let side = out.join("stages/train-victim-flat/policy.safetensors.sha256");
    std::fs::remove_file(&side).unwrap();
    mkfifo(&side);
    let o = repro(&a(&[&"audit", &out, &"--threads", &"2"]));
    assert_eq!(o.status.code(), Some(1), "audit, a policy's sidecar a FIFO: {}", text(&o));
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(said.contains("tampered") && said.contains("it is a FIFO, not a regular file"), "{said}");
    let _ = std::fs::remove_dir_all(&d);
}

/// `path` and its sidecar's bytes, to tell whether they were touched.
fn bytes(path: &Path) -> (Vec<u8>, Vec<u8>) {
    (std::fs::read(path).unwrap(), std::fs::read(agmr_repro::nn::io::sha_path(path)).unwrap())
}

/// A copy of the committed paper-scale flat training's last checkpoint (Adam
/// state and all) in `dir`, with its sidecar.
fn checkpoint(dir: &Path, name: &str) -> PathBuf {
    let training = common::runs::root().join("assets/victims/training/paper/flat");
    let from = training.join(std::fs::read_to_string(training.join("latest")).unwrap().trim());
    let to = dir.join(name);
    std::fs::copy(&from, &to).unwrap();
    std::fs::copy(agmr_repro::nn::io::sha_path(&from), agmr_repro::nn::io::sha_path(&to)).unwrap();
    to
}

/// `repro export` never writes over the checkpoint it reads (under any
/// name), and replaces an existing --out only when it is a policy file an
/// export wrote, or with --force: a checkpoint or any other file there is
/// left as it was, with exit 2.
#[test]
fn export_keeps_its_input_and_every_file_it_did_not_write() {
    let d = tmp("hostile-export");
    let ck = checkpoint(&d, "ck.safetensors");
    let want = bytes(&ck);
    let link = d.join("link.safetensors");
    std::os::unix::fs::symlink(&ck, &link).unwrap();
    let export = |out: &Path, force: bool| {
        let mut args = a(&[&"export", &"--checkpoint", &ck, &"--out", &out]);
        if force {
            args.push("--force".into());
        }
        repro(&args)
    };
    for (out, what) in [(&ck, "the checkpoint"), (&link, "a link to the checkpoint")] {
        for force in [false, true] {
            let err = exits(&export(out, force), 2, &format!("export --out {what} (--force: {force})"));
            assert!(err.contains("is the checkpoint read"), "{err}");
            assert_eq!(bytes(&ck), want, "export --out {what} (--force: {force}) changed the checkpoint");
        }
    }
    // Another checkpoint, and a file of the user's, are no export's.
    let other = checkpoint(&d, "other.safetensors");
    let notes = d.join("notes.safetensors");
    std::fs::write(&notes, "the user's notes").unwrap();
    for out in [&other, &notes] {
        let before = std::fs::read(out).unwrap();
        let err = exits(&export(out, false), 2, &format!("export --out {}", out.display()));
        assert!(err.contains("exists and is no policy file written by repro") && err.contains("--force"), "{err}");
        assert_eq!(std::fs::read(out).unwrap(), before, "export replaced {}", out.display());
    }
    // An export's own file is replaced; any with --force.
    let policy = d.join("policy.safetensors");
    exits(&export(&policy, false), 0, "export to a new file");
    exits(&export(&policy, false), 0, "export over an export");
    exits(&export(&notes, true), 0, "export --force over a file of the user's");
    // The same policy (each sidecar names its own file).
    assert_eq!(bytes(&notes).0, bytes(&policy).0);
    assert_eq!(bytes(&ck), want);
    let _ = std::fs::remove_dir_all(&d);
}

/// `repro eval --record DIR` replaces only the records an earlier --record
/// wrote: a records.csv of the user's there is left as it was (exit 2),
/// unless --force.
#[test]
fn eval_record_keeps_files_it_did_not_write() {
    let d = tmp("hostile-record");
    let v = victim(&d);
    let eval = |dir: &Path, force: bool| {
        let mut args = a(&[&"eval", &"--victim", &v, &"--terrain", &"flat", &"--episodes", &"1", &"--threads", &"1", &"--record", &dir]);
        if force {
            args.push("--force".into());
        }
        repro(&args)
    };
    let rec = d.join("rec");
    exits(&eval(&rec, false), 0, "eval --record into a new folder");
    exits(&eval(&rec, false), 0, "eval --record over its own records");
    let mine = d.join("mine");
    std::fs::create_dir_all(&mine).unwrap();
    std::fs::write(mine.join("records.csv"), "the user's table\n").unwrap();
    let err = exits(&eval(&mine, false), 2, "eval --record over a user's records.csv");
    assert!(err.contains("records.csv exists and is no record written by repro") && err.contains("--force"), "{err}");
    assert_eq!(std::fs::read_to_string(mine.join("records.csv")).unwrap(), "the user's table\n");
    assert!(!mine.join("records.safetensors").exists(), "a refused --record wrote records");
    exits(&eval(&mine, true), 0, "eval --record --force");
    assert_eq!(std::fs::read(mine.join("records.csv")).unwrap(), std::fs::read(rec.join("records.csv")).unwrap());
    let _ = std::fs::remove_dir_all(&d);
}

/// The names in a folder, sorted (nothing written there shows as a change).
fn names(dir: &Path) -> Vec<OsString> {
    let mut v: Vec<OsString> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    v.sort();
    v
}

/// `stages/`, or one stage folder, a symbolic link to a folder outside the
/// run folder: `repro run` writes nothing there, and `repro diff` and
/// `repro audit` refuse the folder (exit 2), naming the link.
#[test]
fn a_run_folder_whose_stages_are_links_is_refused() {
    let d = tmp("hostile-layout");
    let clean = d.join("clean");
    exits(&run_smoke(&clean, &[]), 0, "run");
    let stage = "eval-flat-original-none";
    for (case, moved) in [("stages", "stages".to_string()), ("stage", format!("stages/{stage}"))] {
        let run = d.join(case);
        exits(&run_smoke(&run, &[]), 0, "run");
        let (from, outside) = (run.join(&moved), d.join(format!("outside-{case}")));
        std::fs::rename(&from, &outside).unwrap();
        std::os::unix::fs::symlink(&outside, &from).unwrap();
        let before = names(&outside);
        let said = |o: &Output, what: &str| {
            let err = exits(o, 2, &format!("{what}, {moved} a link"));
            assert!(err.contains(&format!("{}: a symbolic link", from.display())), "{what}: {err}");
        };
        said(&repro(&a(&[&"diff", &clean, &run])), "diff");
        said(&repro(&a(&[&"audit", &run, &"--threads", &"2"])), "audit");
        said(&run_smoke(&run, &["--fresh".as_ref()]), "run --fresh");
        said(&run_smoke(&run, &[]), "run");
        assert_eq!(names(&outside), before, "{case}: a run wrote through the link");
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// `--reuse` copies a stage's record and the outputs it lists, each a
/// regular file checked against its sha256, and nothing else: a FIFO
/// training log (which would hang the copy) or a log linked to a file
/// outside is left where it is, and the copy leaves no temporary folder.
#[test]
fn reuse_copies_only_what_the_stage_record_lists() {
    let d = tmp("hostile-reuse");
    let other = d.join("other");
    exits(&run_smoke(&other, &[]), 0, "run");
    let stages = other.join("stages");
    let log = stages.join("train-victim-flat/log.csv");
    std::fs::remove_file(&log).unwrap();
    mkfifo(&log);
    let secret = d.join("secret.txt");
    std::fs::write(&secret, "not the run's").unwrap();
    let linked = stages.join("train-adversary-flat/log.csv");
    std::fs::remove_file(&linked).unwrap();
    std::os::unix::fs::symlink(&secret, &linked).unwrap();
    let out = d.join("out");
    let o = run_smoke(&out, &["--reuse".as_ref(), other.as_os_str()]);
    exits(&o, 0, "run --reuse");
    assert!(String::from_utf8_lossy(&o.stdout).contains("reused: 11"), "{}", text(&o));
    let mine = out.join("stages");
    for stage in ["train-victim-flat", "train-adversary-flat"] {
        let log = mine.join(stage).join("log.csv");
        assert!(std::fs::symlink_metadata(&log).is_err(), "{} was copied", log.display());
    }
    let left: Vec<OsString> = names(&mine).into_iter().filter(|n| n.to_string_lossy().contains(".copy")).collect();
    assert!(left.is_empty(), "left behind: {left:?}");
    // The copies load as the originals do: outputs with their sidecars.
    exits(&repro(&a(&[&"audit", &out, &"--threads", &"2"])), 0, "audit of the copies");
    let _ = std::fs::remove_dir_all(&d);
}

/// `repro diff` of runs whose victims differ, one victim's policy replaced
/// by a FIFO: the diff says the runs differ and that the file is no regular
/// file, without opening it (which would block).
#[test]
fn diff_opens_no_fifo_to_show_a_divergence() {
    let d = tmp("hostile-diff");
    let (a_run, b_run) = (d.join("a"), d.join("b"));
    exits(&run_smoke(&a_run, &[]), 0, "run a");
    let spec = common::runs::modified_smoke(&d, "clip: 0.2,", "clip: 0.25,");
    let o = repro(&a(&[&"run", &spec, &"--scale", &"smoke", &"--threads", &"2", &"-q", &"--out", &b_run]));
    exits(&o, 0, "run b");
    let policy = b_run.join("stages/train-victim-flat/policy.safetensors");
    std::fs::remove_file(&policy).unwrap();
    mkfifo(&policy);
    let o = repro(&a(&[&"diff", &a_run, &b_run]));
    exits(&o, 1, "diff");
    let said = text(&o);
    assert!(said.contains("policy.safetensors") && said.contains("a FIFO, not a regular file"), "{said}");
    let _ = std::fs::remove_dir_all(&d);
}

/// Input files whose paths are no UTF-8 (a spec, a victim, a training log)
/// are read as any other: the flags take paths as bytes.
#[test]
fn input_paths_that_are_no_utf8_are_read() {
    let d = tmp("hostile-utf8-in");
    let specs = raw(&d, b"specs\xff");
    std::fs::create_dir_all(&specs).unwrap();
    let spec = specs.join("smoke.ron");
    std::fs::copy(spec_path("smoke"), &spec).unwrap();
    let o = repro(&a(&[&"run", &spec, &"--scale", &"smoke", &"--threads", &"2", &"-q", &"--out", &d.join("run")]));
    exits(&o, 0, "run SPEC (no UTF-8)");
    let v = victim(&d);
    let odd = raw(&d, b"v\xff.safetensors");
    std::fs::rename(&v, &odd).unwrap();
    std::fs::rename(agmr_repro::nn::io::sha_path(&v), agmr_repro::nn::io::sha_path(&odd)).unwrap();
    // The sidecar names the file it was written for; only the hash is checked.
    let o = repro(&a(&[&"eval", &"--victim", &odd, &"--terrain", &"flat", &"--episodes", &"1", &"--threads", &"1"]));
    exits(&o, 0, "eval --victim (no UTF-8)");
    let log = raw(&d, b"log\xff.csv");
    std::fs::copy(common::runs::root().join("assets/victims/training/paper/flat/log.csv"), &log).unwrap();
    let label = OsString::from_iter([OsStr::new("flat="), log.as_os_str()]);
    let o = repro(&a(&[&"curves", &"--log", &label, &"--columns", &"reward_per_step", &"--out", &d.join("c.svg")]));
    exits(&o, 0, "curves --log (no UTF-8)");
    assert!(d.join("c.svg").is_file());
    let _ = std::fs::remove_dir_all(&d);
}

/// A link at an output's place (`curves --out`, the timings `--bless`
/// writes, `train --init`'s init.ron) is replaced by the file, never written through: the file it
/// points to is left as it was.
#[test]
fn outputs_replace_a_link_and_never_write_through_it() {
    let d = tmp("hostile-links-out");
    let secret = d.join("secret.txt");
    std::fs::write(&secret, "the user's").unwrap();
    let link_to_secret = |p: &Path| std::os::unix::fs::symlink(&secret, p).unwrap();
    let untouched = |p: &Path, what: &str| {
        assert_eq!(std::fs::read_to_string(&secret).unwrap(), "the user's", "{what} wrote through the link");
        assert!(std::fs::symlink_metadata(p).unwrap().file_type().is_file(), "{what}: {} is no file", p.display());
    };
    let log = common::runs::root().join("assets/victims/training/paper/flat/log.csv");
    let label = OsString::from_iter([OsStr::new("flat="), log.as_os_str()]);
    for ext in ["svg", "png"] {
        let fig = d.join(format!("c.{ext}"));
        link_to_secret(&fig);
        let o = repro(&a(&[&"curves", &"--log", &label, &"--columns", &"reward_per_step", &"--out", &fig]));
        exits(&o, 0, &format!("curves --out a link (.{ext})"));
        untouched(&fig, "curves --out");
    }
    let spec = common::runs::modified_smoke(&d, "seed: 0,", "seed: 0,");
    let golden = d.join("golden");
    std::fs::create_dir_all(&golden).unwrap();
    let timings = golden.join("smoke.smoke.timings.ron");
    link_to_secret(&timings);
    let o = repro(&a(&[&"run", &spec, &"--scale", &"smoke", &"--threads", &"2", &"-q", &"--out", &d.join("run"), &"--bless"]));
    exits(&o, 0, "run --bless");
    untouched(&timings, "--bless");
    let train = d.join("train");
    std::fs::create_dir_all(&train).unwrap();
    link_to_secret(&train.join("init.ron"));
    let init = common::runs::root().join("assets/victims/flat.safetensors");
    let mut args = a(&[&"train", &"--terrain", &"flat", &"--iterations", &"1", &"--envs", &"2", &"--steps", &"16"]);
    args.extend(a(&[&"--threads", &"1", &"--init", &init, &"--out", &train]));
    let o = repro(&args);
    exits(&o, 0, "train --init");
    untouched(&train.join("init.ron"), "train --init");
    let _ = std::fs::remove_dir_all(&d);
}

/// A stage output made a sparse file far larger than any the program writes:
/// `repro diff` reports it from its size, without reading it into memory.
#[test]
fn a_huge_sparse_output_is_reported_unread() {
    let d = tmp("hostile-sparse");
    let (clean, run) = (d.join("clean"), d.join("run"));
    exits(&run_smoke(&clean, &[]), 0, "run");
    exits(&run_smoke(&run, &[]), 0, "run");
    let out = run.join("stages/eval-flat-original-none/rollout.bin");
    std::fs::File::options().write(true).open(&out).unwrap().set_len(16 << 30).unwrap();
    let o = repro(&a(&[&"diff", &clean, &run]));
    exits(&o, 1, "diff");
    let said = text(&o);
    assert!(
        said.contains("rollout.bin") && said.contains(&format!("more than the {} bytes", agmr_repro::fsio::MAX_TENSORS_BYTES)),
        "{said}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// An export that cannot put its file in place (a folder is there, and
/// --force asks to replace it) fails naming it and leaves no temporary file.
#[test]
fn a_failed_export_leaves_no_temporary_file() {
    let d = tmp("hostile-export-fails");
    let ck = checkpoint(&d, "ck.safetensors");
    let out = d.join("out.safetensors");
    std::fs::create_dir_all(out.join("inside")).unwrap();
    let o = repro(&a(&[&"export", &"--checkpoint", &ck, &"--out", &out, &"--force"]));
    let err = exits(&o, 2, "export --force onto a folder");
    assert!(err.contains("out.safetensors"), "{err}");
    let left: Vec<OsString> = names(&d).into_iter().filter(|n| n.to_string_lossy().contains(".tmp")).collect();
    assert!(left.is_empty(), "left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&d);
}

/// An evaluation's summary.ron edited (R of the other sign) with its new sha256 put
/// in its stage.ron, and the run's manifest.ron deleted: every file still
/// hashes as its stage's record says, and the stage still has its key. The
/// render computed from it names its old digest, so `--reuse` takes it no
/// more: it is computed again, with a warning, and the run is the clean
/// one; the render stages, which only the deleted manifest vouched for, are
/// computed again too.
#[test]
fn reuse_refuses_a_stage_edited_with_its_record() {
    let d = tmp("hostile-reuse-edited");
    let other = d.join("other");
    exits(&run_smoke(&other, &[]), 0, "run");
    let want = std::fs::read_to_string(other.join("manifest.ron")).unwrap();
    let s = other.join("stages/eval-flat-original-none");
    let summary = std::fs::read_to_string(s.join("summary.ron")).unwrap();
    let fake = summary.replacen("r: (-", "r: (", 1);
    assert_ne!(fake, summary, "summary.ron has no negative r");
    std::fs::write(s.join("summary.ron"), &fake).unwrap();
    let (old, new) = (agmr_repro::hash::sha256_bytes(summary.as_bytes()), agmr_repro::hash::sha256_bytes(fake.as_bytes()));
    let rec = std::fs::read_to_string(s.join("stage.ron")).unwrap();
    std::fs::write(s.join("stage.ron"), rec.replace(&old, &new)).unwrap();
    std::fs::remove_file(other.join("manifest.ron")).unwrap();
    let out = d.join("out");
    let o = run_smoke(&out, &["--reuse".as_ref(), other.as_os_str()]);
    let err = exits(&o, 0, "run --reuse");
    assert!(String::from_utf8_lossy(&o.stdout).contains("reused: 8"), "{}", text(&o));
    assert!(
        err.contains("warning: stage eval-flat-original-none: stage.ron in")
            && err.contains("names another output digest for it")
            && err.contains("not reused"),
        "{err}"
    );
    assert!(err.contains("no other record of the run vouches for its outputs"), "{err}");
    assert_eq!(std::fs::read_to_string(out.join("manifest.ron")).unwrap(), want, "the edited stage was taken");
    let _ = std::fs::remove_dir_all(&d);
}

/// Training logs with nothing to draw in the column asked for (only a
/// header; every value NaN or text; every value infinite): `repro curves`
/// refuses each, naming the log and the column, and draws no empty figure.
#[test]
fn curves_refuses_a_column_with_nothing_to_draw() {
    let d = tmp("hostile-curves");
    let fig = d.join("c.svg");
    for (case, body) in [("header", ""), ("nan", "0,NaN\n1,x\n2,\n"), ("inf", "0,inf\n1,-inf\n")] {
        let log = d.join(format!("{case}.csv"));
        std::fs::write(&log, format!("iteration,reward\n{body}")).unwrap();
        let label = OsString::from_iter([OsStr::new("a="), log.as_os_str()]);
        let o = repro(&a(&[&"curves", &"--log", &label, &"--columns", &"reward", &"--out", &fig]));
        let err = exits(&o, 2, &format!("curves of a log of {case}"));
        assert!(err.contains(&format!("{}: column reward has no finite value", log.display())), "{case}: {err}");
        assert!(!fig.exists(), "{case}: a figure was drawn");
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// `repro audit` interrupted (Ctrl-C's SIGINT, or SIGTERM) while it
/// re-executes a stage in its scratch folder: the folder is removed and the
/// process ends as the signal ends it.
#[test]
fn an_interrupted_audit_removes_its_scratch_folder() {
    use std::os::unix::process::ExitStatusExt;
    let d = tmp("hostile-audit-signal");
    let run = d.join("run");
    exits(&run_smoke(&run, &[]), 0, "run");
    let temp = d.join("tmp");
    std::fs::create_dir_all(&temp).unwrap();
    for (sig, number) in [("INT", 2), ("TERM", 15)] {
        let args = a(&[&"audit", &run, &"--threads", &"1"]);
        let child = spawn(&args, &[("TMPDIR", temp.as_os_str())]);
        let scratch = temp.join(format!("agmr-audit-{}", child.id()));
        // Signalled once a stage is being re-executed in it.
        let t0 = Instant::now();
        while !std::fs::read_dir(&scratch).is_ok_and(|mut e| e.next().is_some()) {
            assert!(t0.elapsed() < DEADLINE, "no scratch folder {}", scratch.display());
            std::thread::sleep(Duration::from_millis(2));
        }
        let kill = Command::new("kill").arg(format!("-{sig}")).arg(child.id().to_string()).status().unwrap();
        assert!(kill.success(), "kill -{sig}");
        let o = wait(&args, child);
        assert_eq!(o.status.signal(), Some(number), "audit, SIG{sig}: {}\n{}", o.status, text(&o));
        assert!(std::fs::symlink_metadata(&scratch).is_err(), "SIG{sig} left {}", scratch.display());
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// `repro audit` with a `TMPDIR` that names no folder: an error naming it
/// (exit 2), and the folder is not created.
#[test]
fn audit_does_not_create_a_missing_tmpdir() {
    let d = tmp("hostile-audit-tmpdir");
    let run = d.join("run");
    exits(&run_smoke(&run, &[]), 0, "run");
    let missing = d.join("missing");
    let args = a(&[&"audit", &run, &"--threads", &"2"]);
    let o = wait(&args, spawn(&args, &[("TMPDIR", missing.as_os_str())]));
    let err = exits(&o, 2, "audit, TMPDIR missing");
    assert!(err.contains(&format!("the temporary folder {} (TMPDIR) is no folder", missing.display())), "{err}");
    assert!(std::fs::symlink_metadata(&missing).is_err(), "audit created {}", missing.display());
    let _ = std::fs::remove_dir_all(&d);
}

/// A spec in a folder just below the root (`/tmp/x.ron`) would make the
/// whole file system the project its committed files must stay in: a
/// victim it imports is refused (exit 2), whatever path it takes.
#[test]
fn a_spec_without_a_project_folder_imports_nothing() {
    let d = tmp("hostile-no-project");
    // The folder below the root that holds the temporary folder.
    let top = d.ancestors().filter(|p| p.parent().is_some_and(|q| q.parent().is_none())).last().unwrap().to_path_buf();
    let victim = victim(&d);
    let via_root = format!("..{}", victim.display());
    let text = std::fs::read_to_string(spec_path("smoke")).unwrap();
    let scale = "rollout_episodes: Some(1),";
    assert_eq!(text.matches(scale).count(), 1, "specs/smoke.ron's smoke scale");
    let sha = agmr_repro::hash::sha256_file(&victim).unwrap();
    let files = format!("{scale} victim_files: Some([(terrain: flat, file: \"{via_root}\", sha256: \"{sha}\")]),");
    let spec = top.join(format!("agmr-hostile-{}.ron", std::process::id()));
    std::fs::write(&spec, text.replacen(scale, &files, 1)).unwrap();
    let o = repro(&a(&[&"run", &spec, &"--scale", &"smoke", &"--threads", &"2", &"-q", &"--out", &d.join("run")]));
    let _ = std::fs::remove_file(&spec);
    let err = exits(&o, 2, "run of a spec in a top-level folder");
    assert!(err.contains(&format!("victim_files: the spec's folder {} has no project folder above it", top.display())), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

/// A training asked for a snapshot past its last iteration, or to resume
/// a folder that holds no checkpoint: each is refused (exit 2), naming the
/// flag, instead of training without it.
#[test]
fn snapshots_past_the_end_and_resuming_nothing_are_refused() {
    let d = tmp("hostile-train-flags");
    let train = |extra: &[&dyn AsRef<OsStr>]| {
        let mut args = a(&[&"train", &"--terrain", &"flat", &"--iterations", &"2", &"--envs", &"2", &"--steps", &"16", &"--threads", &"1"]);
        args.extend(a(extra));
        repro(&args)
    };
    let err = exits(&train(&[&"--snapshots", &"1,5", &"--out", &d.join("snap")]), 2, "train --snapshots 1,5 --iterations 2");
    assert!(err.contains("a snapshot after iteration 5: the training runs iterations 1 to 2"), "{err}");
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let err = exits(&train(&[&"--resume", &"--out", &empty]), 2, "train --resume of an empty folder");
    assert!(err.contains(&format!("--resume: {} holds no checkpoint", empty.display())), "{err}");
    assert!(names(&empty).is_empty(), "a refused --resume wrote into {}", empty.display());
    let _ = std::fs::remove_dir_all(&d);
}
