//! `repro run --executor slurm` on a real single-node Slurm cluster
//! (`scripts/slurm-cluster`, which `scripts/test` brings up and stops; this
//! test brings it up itself when nothing answers, and stops what it
//! started): the manifest of a Slurm run is the local run's, and a job
//! cancelled in the middle of its training stage is reported and, once
//! resubmitted, finishes with the same manifest.

mod common;

use common::runs::{modified_smoke, read, remove, root, run_spec, spec_path, text, tmp};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The cluster for this test; stopped on drop when this test started it.
struct Cluster {
    started: bool,
}

fn answers() -> bool {
    Command::new("sinfo").args(["-h", "-o", "%T"]).output().is_ok_and(|o| o.status.success())
}

fn script(arg: &str) -> std::process::Output {
    Command::new(root().join("scripts/slurm-cluster")).arg(arg).output().expect("scripts/slurm-cluster runs")
}

impl Cluster {
    fn up() -> Cluster {
        if answers() {
            return Cluster { started: false };
        }
        let o = script("up");
        assert!(
            o.status.success() && answers(),
            "scripts/slurm-cluster up failed (it needs root and Debian's Slurm packages):\n{}",
            text(&o)
        );
        Cluster { started: true }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        if self.started {
            let _ = script("down");
        }
    }
}

fn slurm_args<'a>(spec: &'a Path, out: &'a Path) -> Vec<&'a str> {
    vec!["run", spec.to_str().unwrap(), "--scale", "smoke", "--out", out.to_str().unwrap(), "--executor", "slurm", "--cpus-per-stage", "1"]
}

fn job_state(id: &str) -> String {
    let o = Command::new("squeue").args(["-h", "--states=all", "-o", "%T", "-j", id]).output().unwrap();
    String::from_utf8_lossy(&o.stdout).trim().to_string()
}

#[test]
fn slurm_runs_give_the_local_manifest_and_survive_a_cancelled_job() {
    let _cluster = Cluster::up();
    let d = tmp("slurm");

    // The smoke spec, one job per stage, against a local run.
    let (local, slurm) = (d.join("local"), d.join("slurm"));
    run_spec(&spec_path("smoke"), &local, 2, &[]);
    let o = common::runs::repro(&slurm_args(&spec_path("smoke"), &slurm));
    assert!(o.status.success(), "{}", text(&o));
    for f in ["manifest.ron", "results.ron"] {
        assert_eq!(read(&local.join(f)), read(&slurm.join(f)), "{f} of the Slurm run differs from the local run's");
    }
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("stages: 11, reused: 0"), "every stage was computed by a job:\n{out}");
    assert!(slurm.join("jobs/render-fig5.out").is_file() && slurm.join("jobs/defend-flat.job").is_file());
    // The jobs' folder is the run's own: audit and diff find nothing amiss.
    let o = common::runs::repro(&["audit", slurm.to_str().unwrap()]);
    assert!(o.status.success() && text(&o).contains("0 other problem(s)"), "{}", text(&o));
    let o = common::runs::repro(&["diff", local.to_str().unwrap(), slurm.to_str().unwrap()]);
    assert!(o.status.success() && !text(&o).contains("note:"), "{}", text(&o));
    // A rerun submits nothing.
    let o = common::runs::repro(&slurm_args(&spec_path("smoke"), &slurm));
    assert!(o.status.success() && !text(&o).contains("submitted as job"), "{}", text(&o));

    // A victim training long enough to cancel in its middle.
    let spec = modified_smoke(&d, "victim_iterations: Some(2)", "victim_iterations: Some(150)");
    let (local, slurm) = (d.join("local-long"), d.join("slurm-long"));
    run_spec(&spec, &local, 1, &[]);
    let submitter =
        Command::new(common::repro()).args(slurm_args(&spec, &slurm)).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let job = slurm.join("jobs/train-victim-flat.job");
    let t0 = Instant::now();
    let id = loop {
        assert!(t0.elapsed() < Duration::from_secs(60), "the victim's job never got to its checkpoints");
        let ckpt = std::fs::read_dir(slurm.join("stages")).ok().and_then(|mut e| {
            e.find(|e| {
                e.as_ref().is_ok_and(|e| {
                    e.file_name().to_string_lossy().starts_with("train-victim-flat.tmp-") && e.path().join("ckpt/latest").is_file()
                })
            })
        });
        if let (Ok(id), Some(_)) = (std::fs::read_to_string(&job), ckpt) {
            if job_state(id.trim()) == "RUNNING" {
                break id.trim().to_string();
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(Command::new("scancel").arg(&id).status().unwrap().success());
    let o = submitter.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let msg = text(&o);
    assert!(msg.contains(&format!("stage train-victim-flat: job {id} CANCELLED")), "{msg}");
    assert!(
        msg.contains("jobs/train-victim-flat.out")
            && msg.contains("never started (cancelled, or an input's job failed): train-adversary-flat (job"),
        "{msg}"
    );
    assert!(!slurm.join("manifest.ron").exists());
    // Resubmitted: the killed training resumes from its checkpoints, and the
    // run ends with the local run's manifest.
    let o = common::runs::repro(&slurm_args(&spec, &slurm));
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("train-victim-flat: submitted as job"), "{}", text(&o));
    let log = read(&slurm.join("jobs/train-victim-flat.out"));
    assert!(!log.contains("iteration 1/150"), "the resubmitted training started over instead of resuming:\n{log}");
    assert_eq!(read(&local.join("manifest.ron")), read(&slurm.join("manifest.ron")), "the resubmitted run's manifest differs");

    // The submitter killed while its jobs run: a rerun waits for those jobs
    // instead of submitting them again.
    let again = d.join("slurm-again");
    let mut submitter =
        Command::new(common::repro()).args(slurm_args(&spec, &again)).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let job = again.join("jobs/render-fig5.job");
    let t0 = Instant::now();
    while !job.is_file() {
        assert!(t0.elapsed() < Duration::from_secs(30), "the jobs were never submitted");
        std::thread::sleep(Duration::from_millis(50));
    }
    submitter.kill().unwrap();
    submitter.wait().unwrap();
    let o = common::runs::repro(&slurm_args(&spec, &again));
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("render-fig5: job") && !text(&o).contains("render-fig5: submitted"), "{}", text(&o));
    assert_eq!(read(&local.join("manifest.ron")), read(&again.join("manifest.ron")));
    remove([d]);
}
