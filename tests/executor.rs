//! Where the stages of a run are computed never changes a bit: `--jobs N`
//! (stages side by side in one process) and `repro stage` (one stage at a
//! time, as each cluster job runs it) give the manifest of a sequential run.

mod common;

use common::runs::{read, remove, repro, run_spec, spec_path, text, tmp};

#[test]
fn stages_side_by_side_give_the_sequential_manifest() {
    for spec in ["smoke", "table2"] {
        let (one, three) = (tmp(&format!("jobs1-{spec}")), tmp(&format!("jobs3-{spec}")));
        run_spec(&spec_path(spec), &one, 2, &["--jobs", "1"]);
        // table2 at smoke scale has three terrains: their trainings overlap.
        let o = run_spec(&spec_path(spec), &three, 1, &["--jobs", "3"]);
        assert!(text(&o).contains("up to 3 stages at once, 1 thread each"), "{}", text(&o));
        for f in ["manifest.ron", "results.ron"] {
            assert_eq!(read(&one.join(f)), read(&three.join(f)), "{spec}: {f} of --jobs 3 differs from --jobs 1");
        }
        remove([one, three]);
    }
}

#[test]
fn a_failed_stage_stops_new_starts_and_keeps_what_was_computed() {
    let d = tmp("jobs-fail");
    let out = d.join("run");
    run_spec(&spec_path("smoke"), &out, 1, &[]);
    let stages = out.join("stages");
    for gone in ["train-adversary-flat", "defend-flat", "eval-flat-defended-none", "eval-flat-defended-fgsm-0.125", "manifest.ron"] {
        let p = if gone.ends_with(".ron") { out.join(gone) } else { stages.join(gone) };
        let _ = std::fs::remove_dir_all(&p).or_else(|_| std::fs::remove_file(&p));
    }
    // A foreign file in the defence's folder makes exactly that stage fail.
    std::fs::create_dir_all(stages.join("defend-flat")).unwrap();
    std::fs::write(stages.join("defend-flat/notes.txt"), "mine").unwrap();
    let o = repro(&["run", spec_path("smoke").to_str().unwrap(), "--out", out.to_str().unwrap(), "--jobs", "2", "--threads", "1", "-q"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("stage defend-flat") && text(&o).contains("notes.txt"), "{}", text(&o));
    assert_eq!(read(&out.join("stages/defend-flat/notes.txt")), "mine", "the user's file is kept");
    assert!(stages.join("train-adversary-flat/stage.ron").is_file(), "the adversary was computed again and kept");
    for reader in ["eval-flat-defended-none", "eval-flat-defended-fgsm-0.125"] {
        assert!(!stages.join(reader).exists(), "{reader}, a reader of the failed stage, never started");
    }
    assert!(!out.join("manifest.ron").exists());
    remove([d]);
}

#[test]
fn repro_stage_computes_one_stage_of_a_planned_run() {
    let full = tmp("stage-full");
    run_spec(&spec_path("smoke"), &full, 2, &[]);
    let run = full.to_str().unwrap();
    let eval = "eval-flat-defended-agmr-0.125";
    let stage_of = |name: &str| read(&full.join("stages").join(name).join("stage.ron"));
    let (want_eval, want_adv) = (stage_of(eval), stage_of("train-adversary-flat"));
    std::fs::remove_dir_all(full.join("stages").join(eval)).unwrap();
    std::fs::remove_dir_all(full.join("stages/train-adversary-flat")).unwrap();

    // An input that is not stored: refused, naming it.
    let o = repro(&["stage", run, eval, "-q"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("reads train-adversary-flat, which is not stored"), "{}", text(&o));
    assert!(!full.join("stages").join(eval).exists());

    // Inputs first, then the reader: the records of the sequential run.
    for (name, want) in [("train-adversary-flat", &want_adv), (eval, &want_eval)] {
        let o = repro(&["stage", run, name, "--base", spec_path("smoke").parent().unwrap().to_str().unwrap(), "-q"]);
        assert!(o.status.success(), "{}", text(&o));
        assert!(String::from_utf8_lossy(&o.stdout).contains("status: \"computed\""), "{}", text(&o));
        assert_eq!(&stage_of(name), want, "{name}");
    }
    let o = repro(&["stage", run, eval, "-q"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("status: \"stored\""), "{}", text(&o));

    // An unknown stage and an edited plan are refused, naming plan.ron.
    let o = repro(&["stage", run, "eval-nowhere", "-q"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("plan.ron: the plan has no stage eval-nowhere"), "{}", text(&o));
    let plan = read(&full.join("plan.ron"));
    std::fs::write(full.join("plan.ron"), format!("// edited\n{plan}")).unwrap();
    let o = repro(&["stage", run, eval, "-q"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("plan.ron: not in the canonical form"), "{}", text(&o));
    std::fs::write(full.join("plan.ron"), &plan).unwrap();

    let o = run_spec(&spec_path("smoke"), &full, 2, &["--check"]);
    assert!(text(&o).contains("reused: 11"), "{}", text(&o));
    remove([full]);
}

#[test]
fn flags_of_the_other_executor_are_refused_naming_them() {
    let out = tmp("flags");
    let spec = spec_path("smoke");
    let spec = spec.to_str().unwrap();
    let o = out.to_str().unwrap();
    for (args, says) in [
        (vec!["--partition", "p"], "--partition, --sbatch-arg and --cpus-per-stage are for --executor slurm"),
        (vec!["--cpus-per-stage", "2"], "--partition, --sbatch-arg and --cpus-per-stage are for --executor slurm"),
        (vec!["--executor", "slurm", "--jobs", "2"], "--jobs is for the local executor"),
        (vec!["--executor", "slurm", "--threads", "2"], "--threads is for the local executor"),
    ] {
        let mut all = vec!["run", spec, "--out", o];
        all.extend(&args);
        let r = repro(&all);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {}", text(&r));
        assert!(text(&r).contains(says), "{args:?}: {}", text(&r));
    }
    assert!(common::runs::list(&out).is_empty(), "a refused run writes nothing");
    remove([out]);
}
