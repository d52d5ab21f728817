//! PPO on a toy env: same final weights natively and under qemu Nehalem,
//! with 1 and 2 threads, and straight vs killed-mid-iteration-and-resumed;
//! plus GAE, the normaliser and agent save/load.

#![allow(clippy::assign_op_pattern)] // the written-out order is the point

mod common;

use common::toy::PointMass;

use agmr_repro::rl::gae::{gae, normalise_advantages};
use agmr_repro::rl::normaliser::Normaliser;
use agmr_repro::rl::ppo::{Agent, PpoConfig};
use agmr_repro::rl::train::{run, RunOpts};
use agmr_repro::rl::vecenv::TrainConfig;
use std::path::PathBuf;

/// The toy env is given to `run` as it is, so the config's terrain and env are not read.
fn small_cfg(num_envs: usize, steps: usize, hidden: usize, iterations: u64) -> TrainConfig {
    TrainConfig {
        seed: 3,
        iterations,
        checkpoint_every: 1,
        ppo: PpoConfig { num_envs, steps, hidden: vec![hidden, hidden], gamma: 0.99, ..PpoConfig::default() },
        ..TrainConfig::default()
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("agmr-ppo-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn train_hash(cfg: &TrainConfig, limit: u32, name: &str) -> String {
    let out = tmp(name);
    let mut env = PointMass::new(cfg.ppo.num_envs, limit, 11);
    let s = run(&mut env, cfg, &out, false, &RunOpts::default()).unwrap();
    let _ = std::fs::remove_dir_all(&out);
    s.weights_hash
}

/// Pinned (the same in debug and release builds): a change here is a change
/// of the numerics and must be deliberate. Small enough for qemu: 3
/// iterations of 4 envs x 24 steps.
#[test]
fn ppo_hash_is_pinned() {
    let hash = train_hash(&small_cfg(4, 24, 32, 3), 10, "pinned");
    // Leading newline: libtest prints "test name ... " on the same line first.
    println!("\nHASH={hash}");
    assert_eq!(hash, PPO_HASH);
}

#[test]
fn ppo_native_equals_qemu_nehalem() {
    let other = common::qemu_test_hash("ppo_hash_is_pinned");
    assert_eq!(other, PPO_HASH, "PPO result differs between this CPU and qemu -cpu {}", common::OTHER_CPU);
}

const PPO_HASH: &str = "2e9f66086361668781f2421a1cbf7a2e9980591a82f564a6a5863b3c23f1f4d9";

#[test]
fn trains_on_the_real_env_keeps_snapshots_and_logs_torque_outside_the_curve() {
    // A smoke test of the VecEnv wiring: 3 iterations of 2 envs x 20 steps.
    use agmr_repro::rl::vecenv::{train, TrainConfig};
    let mut cfg = TrainConfig { iterations: 3, checkpoint_every: 10, ..TrainConfig::default() };
    cfg.ppo.num_envs = 2;
    cfg.ppo.steps = 20;
    let out = tmp("vecenv");
    let s = train(&cfg, &out, false, 1, &RunOpts { snapshots: vec![1], ..RunOpts::default() }).unwrap();
    assert_eq!(s.iterations, 3);
    assert!(out.join("policy.safetensors.sha256").is_file());
    // The snapshot after iteration 1 is kept beside the rolling checkpoints,
    // and keeping it changes nothing.
    assert!(out.join("snapshots/iter-000001.safetensors").is_file());
    assert!(out.join("snapshots/iter-000001.safetensors.sha256").is_file());
    let plain = tmp("vecenv-plain");
    assert_eq!(train(&cfg, &plain, false, 1, &RunOpts::default()).unwrap().policy_sha256, s.policy_sha256);
    assert!(!plain.join("snapshots").exists());
    // log.csv has the torque RMS of the rollouts and the clip fraction of the
    // update; curve.csv leaves them and the wall-clock column out.
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 4, "{log}");
    let header: Vec<&str> = log.lines().next().unwrap().split(',').collect();
    assert_eq!(header[header.len() - 3..], ["torque_rms", "clip_frac", "samples_per_s"]);
    let row: Vec<f64> = log.lines().nth(1).unwrap().split(',').map(|c| c.parse().unwrap()).collect();
    let (tau, clipped) = (row[header.len() - 3], row[header.len() - 2]);
    assert!(tau > 1.0 && tau < 80.0, "torque RMS {tau} N m");
    assert!((0.0..=1.0).contains(&clipped), "clip fraction {clipped}");
    agmr_repro::stage::exec::write_curve(&out, agmr_repro::spec::StageKind::TrainVictim).unwrap();
    let curve = std::fs::read_to_string(out.join("curve.csv")).unwrap();
    assert!(curve.starts_with("iteration,reward_per_step,vx,falls,episode_len,kl,lr,std,value_loss,surrogate_loss\n"), "{curve}");
    assert_eq!(curve.lines().nth(1).unwrap().split(',').count(), header.len() - 3);
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&plain);
}

#[test]
fn ppo_independent_of_threads() {
    // Minibatches of 256 rows x 64 wide: big enough for the matmuls to split.
    let cfg = small_cfg(16, 64, 64, 2);
    let run_t = |t: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap();
        pool.install(|| train_hash(&cfg, 30, &format!("threads{t}")))
    };
    assert_eq!(run_t(1), run_t(2));
}

#[test]
fn resume_after_kill_mid_iteration_is_bit_exact() {
    let cfg = small_cfg(4, 24, 32, 4);
    let straight = tmp("straight");
    let mut env = PointMass::new(4, 10, 11);
    let a = run(&mut env, &cfg, &straight, false, &RunOpts::default()).unwrap();

    let killed = tmp("killed");
    let mut env = PointMass::new(4, 10, 11);
    let stop = RunOpts { stop_at: Some((2, 7)), ..RunOpts::default() };
    let e = run(&mut env, &cfg, &killed, false, &stop).unwrap_err();
    assert_eq!(common::stopped_at(&e), Some((2, 7)), "{e:?}");
    // Not resuming into a folder with a run is refused.
    let mut env = PointMass::new(4, 10, 11);
    let e = run(&mut env, &cfg, &killed, false, &RunOpts::default()).unwrap_err();
    assert!(matches!(e, agmr_repro::rl::TrainError::AlreadyRun { .. }), "{e:?}");
    // Resuming with other PPO settings is refused, and says so.
    let mut other = cfg.clone();
    other.ppo.lr *= 2.0;
    let e = run(&mut PointMass::new(4, 10, 11), &other, &killed, true, &RunOpts::default()).unwrap_err();
    let refused = matches!(common::resume_error(&e), Some(agmr_repro::rl::checkpoint::ResumeError::OtherSettings { learner: "PPO", .. }));
    assert!(refused, "{e:#}");
    // A fresh process: new env, new learner, resume from the last checkpoint (iteration 2).
    let mut env = PointMass::new(4, 10, 11);
    let b = run(&mut env, &cfg, &killed, true, &RunOpts::default()).unwrap();
    assert_eq!(b.resumed_from, 2);
    assert_eq!(a.weights_hash, b.weights_hash, "resumed run differs from the straight run");
    assert_eq!(a.policy_sha256, b.policy_sha256);
    // The logs agree except for the wall-clock column.
    let strip = |p: &PathBuf| -> Vec<String> {
        std::fs::read_to_string(p.join("log.csv")).unwrap().lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect()
    };
    assert_eq!(strip(&straight), strip(&killed));
    assert_eq!(strip(&straight).len(), 5);
    // The exported policy loads back to the same agent.
    let (agent, pcfg) = Agent::load(&straight.join("policy.safetensors")).unwrap();
    assert_eq!(pcfg, cfg.ppo);
    assert_eq!(agent.hash(), a.weights_hash);
    let _ = std::fs::remove_dir_all(&straight);
    let _ = std::fs::remove_dir_all(&killed);
}

/// A log begun by a build that wrote fewer diagnostic columns is carried
/// over on resume under the new header, column by name, with an empty cell
/// where an old row has no value (not shifted into the wrong columns).
#[test]
fn resume_rewrites_an_older_log_under_the_new_header() {
    let cfg = small_cfg(2, 8, 8, 2);
    let out = tmp("old-log");
    run(&mut PointMass::new(2, 10, 11), &cfg, &out, false, &RunOpts::default()).unwrap();
    let path = out.join("log.csv");
    let log = std::fs::read_to_string(&path).unwrap();
    let header: Vec<&str> = log.lines().next().unwrap().split(',').collect();
    let c = header.iter().position(|h| *h == "clip_frac").unwrap();
    assert!(c + 1 < header.len(), "clip_frac is not the last column: {log}");
    // The log as a build without the clip-fraction column wrote it.
    let without = |line: &str| line.split(',').enumerate().filter(|(i, _)| *i != c).map(|(_, v)| v).collect::<Vec<_>>().join(",");
    std::fs::write(&path, log.lines().map(without).collect::<Vec<_>>().join("\n") + "\n").unwrap();
    run(&mut PointMass::new(2, 10, 11), &TrainConfig { iterations: 3, ..cfg }, &out, true, &RunOpts::default()).unwrap();
    let resumed = std::fs::read_to_string(&path).unwrap();
    let rows: Vec<Vec<&str>> = resumed.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 4, "{resumed}");
    assert_eq!(rows[0], header);
    for (i, line) in log.lines().enumerate().skip(1) {
        let mut want: Vec<&str> = line.split(',').collect();
        want[c] = "";
        assert_eq!(rows[i], want, "row {i} of {resumed}");
    }
    assert!(rows[3][c].parse::<f64>().is_ok(), "{resumed}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn ppo_learns_the_toy_task() {
    // 12 iterations of 8 envs x 64 steps: reward per step must go up.
    let cfg = small_cfg(8, 64, 32, 12);
    let out = tmp("learn");
    let mut env = PointMass::new(8, 64, 5);
    run(&mut env, &cfg, &out, false, &RunOpts::default()).unwrap();
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    let r: Vec<f64> = log.lines().skip(1).map(|l| l.split(',').nth(1).unwrap().parse().unwrap()).collect();
    let first: f64 = r[..3].iter().sum::<f64>() / 3.0;
    let last: f64 = r[r.len() - 3..].iter().sum::<f64>() / 3.0;
    assert!(last > first, "reward per step did not improve: {r:?}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn gae_matches_hand_computation() {
    // 2 envs, 3 steps; env 0 ends at t=1.
    let (g, l) = (0.9f32, 0.5f32);
    let r = [1.0, 2.0, 0.5, 0.0, 1.0, 1.0];
    let v = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6];
    let d = [false, false, true, false, false, false];
    let last = [0.7, 0.8];
    let (adv, ret) = gae(&r, &v, &d, &last, 2, g, l);
    // Time-major (k = t*2 + e). env 0: t=2: delta = 1 + 0.9*0.7 - 0.5; t=1 (done): 0.5 - 0.3; t=0: 1 + 0.9*0.3 - 0.1.
    let a2 = 1.0 + g * 0.7 - 0.5;
    let a1 = 0.5f32 - 0.3;
    let a0 = (1.0 + g * 0.3 - 0.1) + g * l * a1;
    for (got, want) in [(adv[4], a2), (adv[2], a1), (adv[0], a0)] {
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }
    assert!((ret[0] - (a0 + 0.1)).abs() < 1e-6);
    let mut a = vec![1.0f32, 2.0, 3.0, 4.0];
    normalise_advantages(&mut a);
    let m: f32 = a.iter().sum::<f32>() / 4.0;
    let var: f32 = a.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / 4.0;
    assert!(m.abs() < 1e-6 && (var - 1.0).abs() < 1e-5);
}

#[test]
fn normaliser_follows_raisims_update() {
    let mut n = Normaliser::new(2, Some(10.0));
    let b1 = [1.0f32, 10.0, 3.0, 30.0];
    let b2 = [5.0f32, -10.0];
    n.update(&b1);
    n.update(&b2);
    // With count starting at 1e-4 the result is the plain mean/var of all rows
    // (up to the tiny prior weight).
    let xs = [1.0f64, 3.0, 5.0];
    let mean = xs.iter().sum::<f64>() / 3.0;
    let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / 3.0;
    assert!((n.mean[0] - mean).abs() < 1e-3 && (n.var[0] - var).abs() < 1e-3, "{:?} {:?}", n.mean, n.var);
    assert!((n.count - 3.0001).abs() < 1e-12);
    let z = n.normalise(&[mean as f32, 1e9]);
    assert!(z[0].abs() < 1e-3 && z[1] == 10.0);
}
