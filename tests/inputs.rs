//! Bounded, validated input: every bad spec value, input file and flag below
//! is an error (exit 2) that names the spec's file:line:col or the flag —
//! never a panic (exit 101), an abort on allocation (134) or a hang.

mod common;

use common::runs::{read, spec_path, text, tmp};
use std::path::Path;
use std::time::{Duration, Instant};

/// (case, text in specs/smoke.ron, its replacement, words of the message).
/// The error must point at the line of the replacement (a `//` comment of
/// the original is kept after it).
const SPEC_CASES: &[(&str, &str, &str, &str)] = &[
    ("envs_max", "num_envs: 100,              // raisimGymTorch", "num_envs: 18446744073709551615,", "victim.ppo.num_envs"),
    ("envs_1e9", "num_envs: 100,              // raisimGymTorch", "num_envs: 1000000000,", "out of bounds (1 to 4096)"),
    ("steps_big", "steps: 400,                 // 100 x 400", "steps: 1000000,", "victim.ppo.steps"),
    ("samples", "steps: 400,                 // 100 x 400", "steps: 100000,", "samples an iteration may have"),
    ("hidden_wide", "hidden: [128, 128],", "hidden: [1000000000, 128],", "victim.ppo.hidden"),
    ("hidden_zero", "hidden: [128, 128],", "hidden: [128, 0],", "victim.ppo.hidden"),
    ("hidden_none", "hidden: [128, 128],", "hidden: [],", "0 layers"),
    ("epochs", "epochs: 4,", "epochs: 0,", "victim.ppo.epochs"),
    ("iterations", "iterations: 3000,", "iterations: 18446744073709551615,", "victim.iterations"),
    ("dt_nan", "dt: 0.0025,", "dt: NaN,", "victim.env.dt"),
    ("dt_negative", "dt: 0.0025,", "dt: -0.0025,", "victim.env.dt"),
    ("dt_inf", "dt: 0.0025,", "dt: inf,", "victim.env.dt"),
    ("substeps", "substeps: 4,", "substeps: 0,", "victim.env.substeps"),
    ("solver", "solver_iterations: 4,", "solver_iterations: 0,", "victim.env.solver_iterations"),
    ("pgs", "solver_iterations: 4,", "solver_iterations: 4, passes: (pgs_iterations: 0),", "victim.env.passes.pgs_iterations"),
    ("ccd_huge", "solver_iterations: 4,", "solver_iterations: 4, passes: (ccd_substeps: 18446744073709551615),", "victim.env.passes.ccd_substeps"),
    ("passes_unknown", "solver_iterations: 4,", "solver_iterations: 4, passes: (pgs_iteration: 2),", "pgs_iteration"),
    ("max_steps", "max_steps: 400,", "max_steps: 0,", "victim.env.max_steps"),
    ("joint_noise", "reset_joint_noise: 0.05,", "reset_joint_noise: -1.0,", "victim.env.reset_joint_noise"),
    ("tolerance", "contact_tolerance: 0.002,", "contact_tolerance: NaN,", "victim.env.contact_tolerance"),
    ("torque", "torque_coef: -4e-5,", "torque_coef: -inf,", "victim.env.torque_coef"),
    ("clearance", "base_clearance: 0.05,", "base_clearance: NaN,", "victim.env.base_clearance"),
    ("gamma", "gamma: 0.998,               // paper", "gamma: 2.0,", "victim.ppo.gamma"),
    ("clip", "clip: 0.2,                  // paper", "clip: NaN,", "victim.ppo.clip"),
    ("obs_clip", "obs_clip: Some(10.0),", "obs_clip: Some(NaN),", "victim.ppo.obs_clip"),
    ("grad_norm", "max_grad_norm: 0.5,\n            clip_value_loss", "max_grad_norm: -1.0,\n            clip_value_loss", "victim.ppo.max_grad_norm"),
    ("adv_iterations", "iterations: 2000,", "iterations: 18446744073709551615,", "adversary.iterations"),
    ("adv_hidden", "hidden: [64, 64, 64],", "hidden: [64, 1000000, 64],", "adversary.ppo.hidden"),
    ("adv_envs", "num_envs: 100,\n            steps: 400,", "num_envs: 1000000000,\n            steps: 400,", "adversary.ppo.num_envs"),
    ("def_iterations", "iterations: 200, ", "iterations: 10000000000, ", "defense.iterations"),
    ("def_envs", "num_envs: None,", "num_envs: Some(1000000000),", "defense.num_envs"),
    ("attack_steps", "steps: 10,", "steps: 1000000000,", "attack.steps"),
    ("eot_iter", "eotpgd: (iter: 2,", "eotpgd: (iter: 1000000000,", "attack.eotpgd.iter"),
    ("episodes", "episodes: 10, ", "episodes: 18446744073709551615, ", "evaluate.episodes"),
    ("rollout", "rollout_episodes: 1, ", "rollout_episodes: 11, ", "more than the 10 episodes"),
    ("resamples", "resamples: 2000,", "resamples: 18446744073709551615,", "evaluate.resamples"),
    ("scale_envs", "num_envs: Some(4),", "num_envs: Some(1000000000),", "scale smoke: victim.ppo.num_envs"),
    ("scale_episodes", "episodes: Some(2),", "episodes: Some(18446744073709551615),", "scale smoke: evaluate.episodes"),
    ("scale_steps", "steps: Some(32),", "steps: Some(100000000),", "scale smoke: victim.ppo.steps"),
    ("scale_iterations", "victim_iterations: Some(2),", "victim_iterations: Some(18446744073709551615),", "scale smoke: victim.iterations"),
    ("scale_max_steps", "max_steps: Some(40),", "max_steps: Some(4000000000),", "scale smoke: victim.env.max_steps"),
    (
        "victim_outside",
        "max_steps: Some(40),",
        "victim_files: Some([(terrain: flat, file: \"../../../etc/passwd\", sha256: \"8b8691c6eba53b702f6bbd63b3b5087fc04fe6982cb8825c5023c6f7a16349f0\")]), max_steps: Some(40),",
        "leaves the spec's project",
    ),
];

/// Runs `repro ARGS` with a time limit; returns (exit code, output).
fn run_bounded(args: &[&str]) -> (Option<i32>, String) {
    let mut child = std::process::Command::new(common::repro())
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            panic!("repro {args:?} hangs");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let o = child.wait_with_output().unwrap();
    (o.status.code(), text(&o))
}

fn assert_usage_error(case: &str, code: Option<i32>, out: &str, want: &[&str]) {
    assert!(!out.contains("panicked") && code != Some(101) && code != Some(134), "{case}: crashed ({code:?}):\n{out}");
    assert_eq!(code, Some(2), "{case}: exit {code:?}:\n{out}");
    for w in want {
        assert!(out.contains(w), "{case}: no {w:?} in:\n{out}");
    }
}

#[test]
fn bad_inputs_are_errors_naming_the_file_line_or_flag() {
    let d = tmp("inputs");
    let good = read(&spec_path("smoke"));
    let mut n = 0;
    for (case, from, to, what) in SPEC_CASES {
        assert!(good.contains(from), "{case}: specs/smoke.ron has no {from:?}");
        // A comment that makes `from` unique stays a comment.
        let to = &match from.find("//") {
            Some(i) => format!("{to} {}", &from[i..]),
            None => to.to_string(),
        };
        let text = good.replacen(from, to, 1);
        let line = text[..text.find(to).unwrap()].matches('\n').count() + 1;
        let p = d.join(format!("{case}.ron"));
        std::fs::write(&p, &text).unwrap();
        let out = d.join(format!("run-{case}"));
        let (code, msg) = run_bounded(&["run", p.to_str().unwrap(), "--scale", "smoke", "--out", out.to_str().unwrap(), "-q"]);
        assert_usage_error(case, code, &msg, &[&format!("{case}.ron:{line}:"), what]);
        assert!(!out.exists(), "{case}: a rejected spec created its run folder");
        n += 1;
    }
    // Files that are no spec: a device, a FIFO, a folder, one too large.
    let fifo = d.join("fifo.ron");
    assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let big = d.join("big.ron");
    std::fs::write(&big, " ".repeat(2 << 20)).unwrap();
    for (case, f, what) in [
        ("device", Path::new("/dev/zero"), "not a regular file"),
        ("fifo", &fifo, "not a regular file"),
        ("folder", &d, "not a regular file"),
        ("big", &big, "more than the 1048576"),
    ] {
        let (code, msg) = run_bounded(&["run", f.to_str().unwrap(), "--out", d.join("run-file").to_str().unwrap(), "-q"]);
        assert_usage_error(case, code, &msg, &[f.to_str().unwrap(), what]);
        n += 1;
    }
    // Flags.
    let victim = common::runs::root().join("assets/victims/flat.safetensors");
    let v = victim.to_str().unwrap();
    let smoke = spec_path("smoke");
    let s = smoke.to_str().unwrap();
    let o = d.join("flag-out");
    let o = o.to_str().unwrap();
    let flags: &[(&str, &[&str], &str)] = &[
        ("train_envs", &["train", "--terrain", "flat", "--envs", "1000000000000", "--out", o], "--envs"),
        ("train_envs_zero", &["train", "--terrain", "flat", "--envs", "0", "--out", o], "--envs"),
        ("train_steps", &["train", "--terrain", "flat", "--steps", "1000000000", "--out", o], "--steps"),
        (
            "train_samples",
            &["train", "--terrain", "flat", "--envs", "4096", "--steps", "100000", "--out", o],
            "--envs 4096 x --steps 100000",
        ),
        ("train_iterations", &["train", "--terrain", "flat", "--iterations", "0", "--out", o], "--iterations"),
        ("train_threads", &["train", "--terrain", "flat", "--threads", "100000", "--out", o], "--threads"),
        ("eval_episodes_float", &["eval", "--victim", v, "--terrain", "flat", "--episodes", "1e12"], "--episodes"),
        ("eval_episodes_max", &["eval", "--victim", v, "--terrain", "flat", "--episodes", "18446744073709551615"], "--episodes"),
        ("eval_eps_nan", &["eval", "--victim", v, "--terrain", "flat", "--eps", "NaN"], "--eps"),
        ("eval_victim_device", &["eval", "--victim", "/dev/zero", "--terrain", "flat"], "--victim"),
        ("eval_victim_missing", &["eval", "--victim", "/nonexistent.safetensors", "--terrain", "flat"], "--victim"),
        ("run_threads", &["run", s, "--threads", "100000", "--out", o], "--threads"),
        ("run_threads_zero", &["run", s, "--threads", "0", "--out", o], "--threads"),
        ("sim_envs", &["sim", "--terrain", "flat", "--envs", "1000000000"], "--envs"),
        ("sim_steps", &["sim", "--terrain", "flat", "--steps", "18446744073709551615"], "--steps"),
        ("bench_batch", &["bench", "nn", "--batch", "0"], "--batch"),
        ("bench_secs", &["bench", "nn", "--secs", "inf"], "--secs"),
        ("bench_instances", &["bench", "terrain", "--instances", "0"], "--instances"),
        ("eval_adversary_unused", &["eval", "--victim", v, "--terrain", "flat", "--attack", "pgd", "--adversary", v], "--adversary"),
        ("sarl_eps_nan", &["train-sarl", "--victim", v, "--terrain", "flat", "--eps", "NaN", "--out", o], "--eps"),
        (
            "sarl_samples",
            &["train-sarl", "--victim", v, "--terrain", "flat", "--envs", "4096", "--steps", "100000", "--out", o],
            "--envs 4096 x --steps 100000",
        ),
        ("paad_actor_steps", &["train-paad", "--victim", v, "--terrain", "flat", "--actor-steps", "0", "--out", o], "--actor-steps"),
        ("paad_alpha", &["train-paad", "--victim", v, "--terrain", "flat", "--alpha-frac", "inf", "--out", o], "--alpha-frac"),
        ("paad_victim", &["train-paad", "--victim", o, "--terrain", "flat", "--out", o], "--victim"),
        ("sarsa_reg_nan", &["train-sarsa", "--victim", v, "--terrain", "flat", "--reg", "NaN", "--out", o], "--reg"),
        ("sarsa_reg_eps", &["train-sarsa", "--victim", v, "--terrain", "flat", "--reg-eps=-1", "--out", o], "--reg-eps"),
        (
            "sarsa_samples",
            &["train-sarsa", "--victim", v, "--terrain", "flat", "--envs", "4096", "--steps", "100000", "--out", o],
            "--envs 4096 x --steps 100000",
        ),
        (
            "adversary_gain",
            &["train-adversary", "--victim", v, "--terrain", "flat", "--agmr-beta-gain", "NaN", "--out", o],
            "--agmr-beta-gain",
        ),
    ];
    for (case, args, flag) in flags {
        let (code, msg) = run_bounded(args);
        assert_usage_error(case, code, &msg, &[flag]);
        n += 1;
    }
    assert!(!Path::new(o).exists(), "a rejected command wrote {o}");
    assert!(n >= 30, "only {n} bad inputs");
    let _ = std::fs::remove_dir_all(&d);
}

/// A victim file changed after it was written is refused by its sha256,
/// once: it is not tried again as a checkpoint, which repeated the refusal.
#[test]
fn a_corrupt_victim_is_refused_once_naming_its_sidecar() {
    let d = tmp("corrupt-victim");
    let src = common::runs::root().join("assets/victims/flat.safetensors");
    let v = d.join("flat.safetensors");
    let mut bytes = std::fs::read(&src).unwrap();
    *bytes.last_mut().unwrap() ^= 1;
    std::fs::write(&v, bytes).unwrap();
    std::fs::copy(src.with_extension("safetensors.sha256"), d.join("flat.safetensors.sha256")).unwrap();
    let (code, msg) = run_bounded(&["eval", "--victim", v.to_str().unwrap(), "--terrain", "flat", "--episodes", "1"]);
    let want = [v.to_str().unwrap(), "is corrupt or was changed", "flat.safetensors.sha256 says"];
    assert_usage_error("corrupt victim", code, &msg, &want);
    assert_eq!(msg.matches("is corrupt or was changed").count(), 1, "{msg}");
    let _ = std::fs::remove_dir_all(&d);
}

/// A committed victim reached through a symbolic link that leaves the
/// spec's project is refused, naming the stage and the real path; a
/// `victim_files` path that leaves it lexically is a located spec error.
#[test]
fn victim_files_stay_in_the_specs_project() {
    let d = tmp("victim-link");
    let outside = tmp("victim-outside");
    let real = outside.join("flat.safetensors");
    std::fs::copy(common::runs::root().join("assets/victims/flat.safetensors"), &real).unwrap();
    let sha = agmr_repro::hash::sha256_file(&real).unwrap();
    std::fs::create_dir_all(d.join("assets")).unwrap();
    std::os::unix::fs::symlink(&real, d.join("assets/flat.safetensors")).unwrap();
    let from = "max_steps: Some(40), episodes: Some(2), rollout_episodes: Some(1),";
    for (file, want) in
        [("../assets/flat.safetensors", "outside the spec's project"), ("../../assets/flat.safetensors", "leaves the spec's project")]
    {
        let entry = format!("{from}\n            victim_files: Some([(terrain: flat, file: \"{file}\", sha256: \"{sha}\")]),");
        let spec = common::runs::modified_smoke(&d, from, &entry);
        let (c, out) = run_bounded(&["run", spec.to_str().unwrap(), "--scale", "smoke", "--out", d.join("run").to_str().unwrap(), "-q"]);
        assert_usage_error(file, c, &out, &[want]);
        // The refused import leaves no temporary folder behind.
        if let Ok(entries) = std::fs::read_dir(d.join("run/stages")) {
            let left: Vec<_> = entries.map(|e| e.unwrap().file_name()).collect();
            assert!(left.is_empty(), "{file}: left {left:?}");
        }
    }
    common::runs::remove([d, outside]);
}

/// `repro curves` draws the given columns of training logs, each point a
/// window's mean; a log without the column, a figure format it cannot
/// write and a `--log` without its label are errors naming them.
#[test]
fn repro_curves_draws_training_logs_and_names_what_is_wrong() {
    let d = tmp("curves");
    let log = d.join("log.csv");
    std::fs::write(&log, "iteration,reward_per_step,falls\n0,0.5,3\n1,0.7,1\n2,0.9,0\n").unwrap();
    let arg = format!("a={}", log.display());
    let svg = d.join("c.svg");
    let (code, out) =
        run_bounded(&["curves", "--log", &arg, "--columns", "reward_per_step,falls", "--window", "2", "--out", svg.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{out}");
    let drawn = read(&svg);
    for title in ["reward_per_step, means over 2 iterations", "falls, means over 2 iterations"] {
        assert!(drawn.contains(title), "no panel {title:?} in {}", svg.display());
    }
    let (code, out) = run_bounded(&["curves", "--log", &arg, "--columns", "vx", "--out", svg.to_str().unwrap()]);
    assert_usage_error("missing column", code, &out, &[log.to_str().unwrap(), "no column vx"]);
    let pdf = d.join("c.pdf");
    let (code, out) = run_bounded(&["curves", "--log", &arg, "--columns", "falls", "--out", pdf.to_str().unwrap()]);
    assert_usage_error("format", code, &out, &["c.pdf", "written as .svg or .png"]);
    let (code, out) = run_bounded(&["curves", "--log", log.to_str().unwrap(), "--columns", "falls", "--out", svg.to_str().unwrap()]);
    assert_usage_error("no label", code, &out, &["--log", "give LABEL=PATH"]);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn repro_eval_offers_every_attack_by_its_name() {
    // The list comes from the method registry, so an attack added there is
    // offered by --help and named by the usage error of a misspelt one.
    let help = std::process::Command::new(common::repro()).args(["eval", "--help"]).output().unwrap();
    let help = text(&help);
    let values = help.lines().find(|l| l.contains("[possible values:")).unwrap_or_else(|| panic!("no possible values in:\n{help}"));
    let (code, err) = run_bounded(&["eval", "--victim", "assets/victims/flat.safetensors", "--terrain", "flat", "--attack", "pgdd"]);
    assert_usage_error("eval_attack_unknown", code, &err, &["--attack", "'pgdd'", "'pgd'"]);
    for m in agmr_repro::attack::Method::all() {
        let name = m.name();
        assert!(values.split([' ', ',', ']']).any(|w| w == name), "--attack's help leaves out {name}: {values}");
        assert!(err.split([' ', ',', ']']).any(|w| w == name), "the usage error leaves out {name}:\n{err}");
    }
}
