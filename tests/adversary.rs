//! The AGMR adversary's training and the defence: the same bits with 1 and
//! 2 threads, natively and under qemu Nehalem, straight and killed-then-
//! resumed; the mask network equal bit for bit in its training form (src/nn
//! Mlp) and its attack form (AgmrPolicy); the training-time attack equal to
//! the evaluation-time one; the PPO ratio exactly 1 before the first update.

#![allow(clippy::assign_op_pattern)]

mod common;

use common::toy::{FixedObs, PointMass};

use agmr_repro::attack::agmr::{self, bernoulli_log_prob, AgmrPolicy};
use agmr_repro::attack::units::RawView;
use agmr_repro::attack::{self, AttackConfig};
use agmr_repro::env::EnvConfig;
use agmr_repro::nn::dev;
use agmr_repro::nn::mlp::Mlp;
use agmr_repro::nn::Mat;
use agmr_repro::rl::head::Head;
use agmr_repro::rl::ppo::{Agent, Hooks, Plain, Ppo, PpoConfig};
use agmr_repro::rl::train::RunOpts;
use agmr_repro::seed::SeedKey;
use agmr_repro::train::adversary::{bernoulli_log_prob_t, masked_step, MaskAgent};
use agmr_repro::train::adversary::{
    load_agmr_policy, mlp_to_agmr_policy, run_adversary, train_adversary, Adversary, AdversaryConfig, AdversaryStats, AdversaryTrain,
};
use agmr_repro::train::defense::{defend, run_defense, Control, DefenseConfig, DefenseTrain};
use dfdx::prelude::*;
use rand::Rng;
use std::path::{Path, PathBuf};

// ------------------------------------------------------------------ helpers

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("agmr-adv-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A small untrained victim with a non-trivial normaliser.
fn victim(obs_dim: usize, act_dim: usize, seed: u64) -> (Agent, PpoConfig) {
    let cfg = PpoConfig { hidden: vec![32, 32], ..PpoConfig::default() };
    let mut a = Agent::new(&cfg, obs_dim, act_dim, &mut SeedKey::root(seed).stream("victim"));
    let mut r = SeedKey::root(seed).stream("norm");
    let batch: Vec<f32> = (0..8 * obs_dim).map(|k| r.gen_range(-1.0f32..1.0) * (1 + k % 3) as f32 + 0.1).collect();
    a.norm.update(&batch);
    (a, cfg)
}

/// Adversary settings for the toy env.
fn toy_cfg(envs: usize, steps: usize, iterations: u64) -> AdversaryConfig {
    let mut train = AdversaryTrain { iterations, checkpoint_every: 1, ..AdversaryTrain::default() };
    (train.ppo.num_envs, train.ppo.steps, train.ppo.gamma) = (envs, steps, 0.99);
    AdversaryConfig { train, ..AdversaryConfig::default() }
}

/// Adversary settings for the real env: short episodes so time-limit ends occur.
fn real_cfg(envs: usize, steps: usize, iterations: u64) -> AdversaryConfig {
    let mut train = AdversaryTrain { iterations, checkpoint_every: 1, ..AdversaryTrain::default() };
    (train.ppo.num_envs, train.ppo.steps) = (envs, steps);
    AdversaryConfig { env: EnvConfig { max_steps: 15, ..EnvConfig::default() }, train, ..AdversaryConfig::default() }
}

fn strip_log(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("log.csv")).unwrap().lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect()
}

fn mask_mlp(seed: u64, d: usize) -> Mlp {
    let (v, _) = victim(d, 2, seed);
    Adversary::new(
        &AdversaryConfig { train: AdversaryTrain { mask_out_gain: 1.4, ..AdversaryTrain::default() }, ..AdversaryConfig::default() },
        v,
        &SeedKey::root(seed),
    )
    .unwrap()
    .mask()
    .clone()
}

// ------------------------------------------------------------------ numerics

#[test]
fn mask_probs_of_mlp_and_agmr_policy_are_identical() {
    let d = 34;
    let mlp = mask_mlp(5, d);
    let pol = mlp_to_agmr_policy(&mlp).unwrap();
    let mut r = SeedKey::root(1).stream("x");
    let n = 257;
    let x: Vec<f32> = (0..n * d).map(|_| r.gen_range(-4.0f32..4.0)).collect();
    let z = mlp.infer(&x, n);
    let zp = pol.logits(&x);
    assert_eq!(z.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), zp.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    let p_mlp: Vec<u32> = z.iter().map(|&v| agmr_repro::attack::agmr::sigmoid(v).to_bits()).collect();
    let p_pol: Vec<u32> = pol.probs(&x).iter().map(|v| v.to_bits()).collect();
    assert_eq!(p_mlp, p_pol);
    // Logits are not trivially 0 or saturated.
    assert!(z.iter().any(|&v| v > 0.5) && z.iter().any(|&v| v < -0.5), "{:?}", &z[..8]);
}

#[test]
fn log_prob_op_matches_the_rollout_formula_and_its_gradient() {
    let (b, d) = (5, 7);
    let mut r = SeedKey::root(2).stream("lp");
    let z: Vec<f32> = (0..b * d).map(|_| r.gen_range(-6.0f32..6.0)).collect();
    let m: Vec<f32> = (0..b * d).map(|_| if r.gen_bool(0.5) { 1.0 } else { 0.0 }).collect();
    let zt: Mat = dev().tensor_from_vec(z.clone(), (b, d));
    let lp = bernoulli_log_prob_t(zt.leaky_trace(), &m);
    assert_eq!(lp.as_vec(), bernoulli_log_prob(&z, &m, d), "forward must be the rollout's formula bit for bit");
    let g = lp.sum::<(), _>().backward();
    let gz = g.get(&zt).as_vec();
    for k in 0..b * d {
        let h = 1e-2f32;
        let (mut zp, mut zm) = (z.clone(), z.clone());
        zp[k] += h;
        zm[k] -= h;
        let i = k / d;
        let fd = (bernoulli_log_prob(&zp, &m, d)[i] as f64 - bernoulli_log_prob(&zm, &m, d)[i] as f64) / (2.0 * h as f64);
        assert!((fd - gz[k] as f64).abs() < 2e-3, "k {k}: fd {fd} vs {}", gz[k]);
    }
}

/// The victim, a mask network (its training and attack forms) and six rows
/// of U(-2, 2) observations: the case of the training-equals-evaluation tests.
fn attack_case() -> (Agent, Mlp, AgmrPolicy, Vec<f32>) {
    let (v, _) = victim(34, 12, 3);
    let mlp = mask_mlp(4, 34);
    let pol = mlp_to_agmr_policy(&mlp).unwrap();
    let mut r = SeedKey::root(9).stream("obs");
    let obs = (0..6 * 34).map(|_| r.gen_range(-2.0f32..2.0)).collect();
    (v, mlp, pol, obs)
}

/// The mask adversary training draws on `obs` from `rng` (its PPO action).
fn training_mask(mlp: &Mlp, v: &Agent, obs: &[f32], rng: &mut rand_chacha::ChaCha8Rng) -> Vec<f32> {
    let head = MaskAgent { mask: mlp.clone(), value: mask_mlp(5, 1), norm: v.norm.clone() };
    let n = obs.len() / 34;
    head.sample(&head.outputs(obs, n), n, rng).0
}

#[test]
fn training_attack_equals_the_evaluation_attack() {
    // Adversary training's AGMR step (the mask head's draw, then
    // agmr::step_masked on the same stream) and attack::build("agmr").perturb
    // with the same stream and network give the same bits (mask, beta and s + eta).
    let (v, mlp, pol, s) = attack_case();
    for sample_action in [false, true] {
        let cfg =
            AttackConfig { agmr: agmr_repro::attack::AgmrSettings { sample_action, ..Default::default() }, ..AttackConfig::default() };
        let rng = SeedKey::root(10).stream("attack");
        let mut a = attack::build(attack::Method::Agmr, &cfg, rng.clone(), Some(attack::Learned::Mask(pol.clone()))).unwrap().unwrap();
        let p = a.perturb(&v.policy, &s);
        let mut rng = rng.clone();
        let mask = training_mask(&mlp, &v, &s, &mut rng);
        let st = agmr::step_masked(&v.policy, mask, &s, &agmr::Params::of(&cfg), &mut rng);
        assert_eq!(p.obs, st.obs);
        let m = p.masked.unwrap();
        assert_eq!(m.mask, st.mask);
        assert_eq!(m.beta, st.beta);
        assert!(st.obs.iter().zip(&s).any(|(a, b)| a != b));
    }
}

#[test]
fn raw_unit_training_attack_equals_the_evaluation_attack() {
    // With eps in raw units (`eps_units: Raw`), adversary training's step is
    // the evaluation's: attack::build("agmr") on the victim's RawView, then
    // the exact projection onto the raw ball, which the victim sees
    // normalised. The normalised-unit step on the same draws is another.
    let (v, mlp, pol, raw) = attack_case();
    let s = v.norm.normalise(&raw);
    let cfg = AttackConfig { eps_units: attack::EpsUnits::Raw, ..AttackConfig::default() };
    let w = cfg.eps_units.raw_weights(34).unwrap();
    let rng = SeedKey::root(10).stream("attack");
    let mut a = attack::build(attack::Method::Agmr, &cfg, rng.clone(), Some(attack::Learned::Mask(pol))).unwrap().unwrap();
    let view = RawView::new(&v, w.clone());
    let p = a.perturb(&view, &view.to_z(&raw));
    let moved = view.project_raw(&raw, &p.obs, cfg.eps);
    let mut rng_t = rng.clone();
    let mask = training_mask(&mlp, &v, &s, &mut rng_t);
    let (st, eta) = masked_step(&v, Some(&w), &raw, &s, mask.clone(), &agmr::Params::of(&cfg), &mut rng_t);
    let m = p.masked.unwrap();
    assert_eq!((&m.mask, &m.beta), (&st.mask, &st.beta));
    assert_eq!(st.obs, v.norm.normalise(&moved), "the victim sees the raw-ball point, normalised");
    let want: Vec<f32> = moved.iter().zip(&raw).map(|(x, y)| x - y).collect();
    assert_eq!(eta, want);
    assert!(eta.iter().all(|e| e.abs() <= cfg.eps) && eta.iter().any(|&e| e != 0.0));
    let mut rng_n = rng.clone();
    let _ = training_mask(&mlp, &v, &s, &mut rng_n);
    let (normalised, _) = masked_step(&v, None, &raw, &s, mask, &agmr::Params::of(&AttackConfig::default()), &mut rng_n);
    assert_ne!(normalised.obs, st.obs);
}

/// A raw-unit adversary trains (`repro train-adversary --eps-units raw`:
/// its log's mean |eta| is in raw units, within eps), `repro eval` attacks
/// with it in raw units, and the defence, which perturbs normalised
/// observations, refuses its mask and a raw-unit budget of its own.
#[test]
fn a_raw_unit_adversary_trains_and_the_defence_refuses_it() {
    let d = tmp("raw-units");
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/victims/flat.safetensors");
    let (v, _) = Agent::load(&path).unwrap();
    let cli = |args: &[&str]| {
        let o = std::process::Command::new(common::repro()).args(args).output().unwrap();
        assert!(o.status.success(), "repro {args:?}: {}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout).unwrap()
    };
    let (raw_dir, normalised_dir) = (d.join("raw"), d.join("normalised"));
    let victim = path.to_str().unwrap();
    let sizes = ["--terrain", "flat", "--iterations", "1", "--envs", "2", "--steps", "20", "--threads", "1"];
    cli(&[&["train-adversary", "--victim", victim, "--eps-units", "raw", "--out", raw_dir.to_str().unwrap()], &sizes[..]].concat());
    train_adversary(&real_cfg(2, 20, 1), v, &normalised_dir, false, 1, &RunOpts::default()).unwrap();
    let mut etas = Vec::new();
    for dir in [&raw_dir, &normalised_dir] {
        let log = std::fs::read_to_string(dir.join("log.csv")).unwrap();
        let col = log.lines().next().unwrap().split(',').position(|c| c == "eta_abs").unwrap();
        let eta: f64 = log.lines().nth(1).unwrap().split(',').nth(col).unwrap().parse().unwrap();
        assert!(eta > 0.0 && eta <= 0.125, "{}: mean |eta| {eta}", dir.display());
        etas.push(eta);
    }
    assert_ne!(etas[0], etas[1], "the two units perturb differently");
    let (raw, normalised) = (raw_dir.join("adversary.safetensors"), normalised_dir.join("adversary.safetensors"));
    for (file, units) in [(&raw, Some("eps_units: Raw,")), (&normalised, None)] {
        let eval = ["eval", "--victim", victim, "--terrain", "flat", "--attack", "agmr", "--episodes", "1", "--threads", "1"];
        let out = cli(&[&eval[..], &["--adversary", file.to_str().unwrap()]].concat());
        assert_eq!(out.contains("eps_units"), units.is_some(), "{out}");
        assert!(units.is_none_or(|u| out.contains(u)), "{out}");
        let max = out.lines().find_map(|l| l.trim().strip_prefix("max_abs_perturbation: ")).unwrap();
        assert!(max.trim_end_matches(',').parse::<f32>().unwrap() <= 0.125, "{out}");
    }
    let train = DefenseTrain { iterations: 1, num_envs: Some(2), steps: Some(20), ..DefenseTrain::default() };
    let dcfg = DefenseConfig { train, ..DefenseConfig::default() };
    let e = defend(&dcfg, &path, Some(&raw), &d.join("defend"), false, 1, &RunOpts::default()).unwrap_err();
    assert!(format!("{e:#}").contains("trained with eps in Raw units; the defence attacks in normalised units"), "{e:#}");
    let pol = load_agmr_policy(&normalised).unwrap();
    let budget = AttackConfig { eps_units: attack::EpsUnits::Raw, ..AttackConfig::default() };
    let e = agmr_repro::train::defense::AgmrHook::new(pol, budget, SeedKey::root(1).stream("attack"), true).err().unwrap();
    assert!(format!("{e:#}").contains("defense.attack.eps_units must be Normalised"), "{e:#}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn ppo_ratio_is_exactly_one_before_the_first_update() {
    let (v, _) = victim(4, 2, 1);
    let cfg = toy_cfg(3, 12, 1);
    let mut a = Adversary::new(&cfg, v, &SeedKey::root(1)).unwrap();
    let mut env = PointMass::new(3, 10, 2);
    let mut st = AdversaryStats::default();
    let b = a.collect(&mut env, &mut st, None).unwrap();
    let rows = b.log_prob.len();
    let x: Mat = dev().tensor_from_vec(b.obs.clone(), (rows, 4));
    let lp = bernoulli_log_prob_t(a.mask().forward(x.leaky_trace(), false), &b.actions);
    assert_eq!(lp.as_vec(), b.log_prob);
    assert!(st.mask_frac > 0.0 && st.mask_frac < 1.0 && st.beta >= 0.5, "{st:?}");
}

// ------------------------------------------------------------------ determinism: adversary

fn toy_adversary_hash(envs: usize, steps: usize, iterations: u64, name: &str) -> String {
    let (v, _) = victim(4, 2, 7);
    let out = tmp(name);
    let mut env = PointMass::new(envs, 10, 11);
    let s = run_adversary(&mut env, &toy_cfg(envs, steps, iterations), v, &out, false, &RunOpts::default()).unwrap();
    let _ = std::fs::remove_dir_all(&out);
    s.weights_hash
}

fn toy_defense_hash(envs: usize, steps: usize, iterations: u64, name: &str) -> String {
    let (v, mut vcfg) = victim(4, 2, 7);
    vcfg.num_envs = envs;
    vcfg.steps = steps;
    vcfg.gamma = 0.99;
    let pol = AgmrPolicy::init(4, &mut SeedKey::root(8).stream("mask"));
    let out = tmp(name);
    let mut env = PointMass::new(envs, 10, 11);
    let cfg =
        DefenseConfig { train: DefenseTrain { iterations, checkpoint_every: 1, ..DefenseTrain::default() }, ..DefenseConfig::default() };
    let s = run_defense(&mut env, &cfg, (v, vcfg), Some(pol), &out, false, &RunOpts::default()).unwrap();
    let _ = std::fs::remove_dir_all(&out);
    s.weights_hash
}

/// Pinned (the same in debug and release builds): a change here is a change
/// of the numerics and must be deliberate. Small enough for qemu: 2
/// iterations of 4 envs x 24 steps, each stage.
#[test]
fn adversary_and_defense_hash_is_pinned() {
    let a = toy_adversary_hash(4, 24, 2, "pinned-adv");
    let d = toy_defense_hash(4, 24, 2, "pinned-def");
    println!("\nHASH={a}-{d}");
    assert_eq!(format!("{a}-{d}"), ADV_HASH);
}

#[test]
fn adversary_and_defense_native_equal_qemu_nehalem() {
    let other = common::qemu_test_hash("adversary_and_defense_hash_is_pinned");
    assert_eq!(other, ADV_HASH, "adversary/defence results differ between this CPU and qemu -cpu {}", common::OTHER_CPU);
}

const ADV_HASH: &str =
    "ea1a3b6bb7e66aa11fb23d9490648bdc61cfc8dcbafc57e5b456cc12250d9d4d-1eeff9cbfd8709c1015b8fb596de6f638544c837fbaafe62c8f823a490acb0a3";

#[test]
fn adversary_independent_of_threads_on_the_real_env() {
    let (v, _) = victim(34, 12, 3);
    let cfg = real_cfg(4, 20, 2);
    let run_t = |t: usize| {
        let out = tmp(&format!("threads{t}"));
        let s = train_adversary(&cfg, v.clone(), &out, false, t, &RunOpts::default()).unwrap();
        let log = strip_log(&out);
        let _ = std::fs::remove_dir_all(&out);
        (s.weights_hash, s.result_sha256, log)
    };
    let (a, b) = (run_t(1), run_t(2));
    assert_eq!(a, b);
    assert_eq!(a.2.len(), 3);
}

#[test]
fn adversary_resume_after_kill_is_bit_exact() {
    let (v, _) = victim(34, 12, 3);
    let cfg = real_cfg(2, 20, 3);
    let straight = tmp("adv-straight");
    let a = train_adversary(&cfg, v.clone(), &straight, false, 1, &RunOpts::default()).unwrap();
    let killed = tmp("adv-killed");
    let stop = RunOpts { stop_at: Some((2, 7)), ..RunOpts::default() };
    let e = train_adversary(&cfg, v.clone(), &killed, false, 1, &stop).unwrap_err();
    assert_eq!(common::stopped_at(&e), Some((2, 7)), "{e:?}");
    assert!(
        train_adversary(&cfg, v.clone(), &killed, false, 1, &RunOpts::default()).is_err(),
        "a folder with a run must not be overwritten"
    );
    // Another victim, or other settings, are refused on resume, and say so.
    use agmr_repro::rl::checkpoint::ResumeError;
    let (other, _) = victim(34, 12, 4);
    let e = train_adversary(&cfg, other, &killed, true, 1, &RunOpts::default()).unwrap_err();
    assert!(matches!(common::resume_error(&e), Some(ResumeError::OtherInput { input: "victim", .. })), "{e:#}");
    let mut changed = cfg.clone();
    let p = &mut changed.train.ppo;
    (p.lr, p.lr_min, p.lr_max) = (p.lr * 2.0, p.lr_min * 2.0, p.lr_max * 2.0);
    let e = train_adversary(&changed, v.clone(), &killed, true, 1, &RunOpts::default()).unwrap_err();
    assert!(matches!(common::resume_error(&e), Some(ResumeError::OtherSettings { learner: "adversary", .. })), "{e:#}");
    let b = train_adversary(&cfg, v, &killed, true, 1, &RunOpts::default()).unwrap();
    assert_eq!(b.resumed_from, 2);
    assert_eq!(a.weights_hash, b.weights_hash, "resumed adversary differs from the straight run");
    assert_eq!(a.result_sha256, b.result_sha256);
    assert_eq!(strip_log(&straight), strip_log(&killed));
    // The log carries the victim's torque RMS, as every PPO learner's does,
    // and the mask probability of every dimension, in (0, 1); the stage's
    // curve leaves them out.
    let log = std::fs::read_to_string(straight.join("log.csv")).unwrap();
    let header: Vec<&str> = log.lines().next().unwrap().split(',').collect();
    let cols: Vec<usize> = (0..header.len()).filter(|&i| header[i].starts_with("mask_p_")).collect();
    assert_eq!(cols.len(), 34, "{:?}", header);
    assert_eq!(header[cols[0]], "mask_p_base_z");
    let tau = header.iter().position(|h| *h == "torque_rms").unwrap_or_else(|| panic!("no torque_rms in {header:?}"));
    for line in log.lines().skip(1) {
        let cells: Vec<&str> = line.split(',').collect();
        assert!(cols.iter().all(|&i| cells[i].parse::<f64>().is_ok_and(|p| p > 0.0 && p < 1.0)), "{line}");
        assert!(cells[tau].parse::<f64>().is_ok_and(|t| t > 1.0 && t < 80.0), "torque RMS: {line}");
    }
    agmr_repro::stage::exec::write_curve(&straight, agmr_repro::spec::StageKind::TrainAdversary).unwrap();
    let curve = std::fs::read_to_string(straight.join("curve.csv")).unwrap();
    assert!(!curve.contains("mask_p_"), "{curve}");
    // The adversary's clip fraction is a column of its pinned curve.
    assert!(curve.lines().next().unwrap().split(',').any(|c| c == "clip_frac"), "{curve}");
    let _ = std::fs::remove_dir_all(&straight);
    let _ = std::fs::remove_dir_all(&killed);
}

// ------------------------------------------------------------------ determinism: defence

/// A hook that changes nothing must leave PPO's bits alone.
struct Identity;
impl Hooks<Agent> for Identity {
    fn observe(&mut self, _: &Agent, obs: Vec<f32>) -> Result<Vec<f32>, agmr_repro::rl::TrainError> {
        Ok(obs)
    }
    fn actuate(
        &mut self,
        _: &[f32],
        _: &[f32],
        _: &[f32],
        action: &[f32],
        _: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Vec<f32>, agmr_repro::rl::TrainError> {
        Ok(action.to_vec())
    }
}

#[test]
fn identity_hook_keeps_ppo_bits() {
    let cfg = PpoConfig { num_envs: 3, steps: 16, hidden: vec![16, 16], ..PpoConfig::default() };
    let key = SeedKey::root(5);
    let mut a = Ppo::new(&cfg, 4, 2, &key).unwrap();
    let mut b = Ppo::new(&cfg, 4, 2, &key).unwrap();
    let sa = a.iterate_with(&mut PointMass::new(3, 10, 1), &mut Plain, None).unwrap();
    let sb = b.iterate_with(&mut PointMass::new(3, 10, 1), &mut Identity, None).unwrap();
    assert_eq!(a.agent.hash(), b.agent.hash());
    assert_eq!(sa, sb);
}

fn real_defense(
    out: &Path,
    threads: usize,
    resume: bool,
    opts: &RunOpts,
) -> Result<agmr_repro::rl::train::LoopSummary<agmr_repro::train::defense::DefenseStats>, agmr_repro::rl::TrainError> {
    real_tuning(None, out, threads, resume, opts)
}

/// The defence (`control` None) or one of its controls on the real env.
fn real_tuning(
    control: Option<Control>,
    out: &Path,
    threads: usize,
    resume: bool,
    opts: &RunOpts,
) -> Result<agmr_repro::rl::train::LoopSummary<agmr_repro::train::defense::DefenseStats>, agmr_repro::rl::TrainError> {
    let (v, vcfg) = victim(34, 12, 3);
    let pol = control.is_none().then(|| AgmrPolicy::init(34, &mut SeedKey::root(8).stream("mask")));
    let train = DefenseTrain { iterations: 3, checkpoint_every: 1, num_envs: Some(2), steps: Some(20), control, ..DefenseTrain::default() };
    let cfg = DefenseConfig { env: EnvConfig { max_steps: 15, ..EnvConfig::default() }, train, ..DefenseConfig::default() };
    let mut env = cfg.build_env(2, threads)?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    pool.install(|| run_defense(&mut env, &cfg, (v, vcfg), pol, out, resume, opts))
}

/// The defence's controls: the same bits on 1 and 2 threads and after a
/// kill; the clean one perturbs nothing, the random one every dimension by
/// |U(-eps, eps)| = eps / 2 on average; and each is its own training.
#[test]
fn controls_perturb_as_named_and_keep_their_bits() {
    let eps = f64::from(agmr_repro::attack::AttackConfig::default().eps);
    let defence = tmp("ctl-defence");
    let mut hashes = vec![real_defense(&defence, 1, false, &RunOpts::default()).unwrap().weights_hash];
    let _ = std::fs::remove_dir_all(&defence);
    for (control, eta, moved) in [(Control::Clean, (0.0, 0.0), (0.0, 0.0)), (Control::Random, (0.45 * eps, 0.55 * eps), (0.99, 1.0))] {
        let name = control.name();
        let straight = tmp(&format!("ctl-{name}"));
        let a = real_tuning(Some(control), &straight, 1, false, &RunOpts::default()).unwrap();
        let two = tmp(&format!("ctl-{name}-two"));
        assert_eq!(
            real_tuning(Some(control), &two, 2, false, &RunOpts::default()).unwrap().weights_hash,
            a.weights_hash,
            "{name}: threads"
        );
        let killed = tmp(&format!("ctl-{name}-killed"));
        let e = real_tuning(Some(control), &killed, 1, false, &RunOpts { stop_at: Some((1, 5)), ..RunOpts::default() }).unwrap_err();
        assert_eq!(common::stopped_at(&e), Some((1, 5)), "{e:?}");
        let b = real_tuning(Some(control), &killed, 1, true, &RunOpts::default()).unwrap();
        assert_eq!((b.resumed_from, &b.weights_hash), (1, &a.weights_hash), "{name}: resumed");
        assert_eq!(strip_log(&straight), strip_log(&killed));
        let log = std::fs::read_to_string(straight.join("log.csv")).unwrap();
        let header: Vec<&str> = log.lines().next().unwrap().split(',').collect();
        for row in log.lines().skip(1) {
            let row: Vec<&str> = row.split(',').collect();
            let col = |c: &str| row[header.iter().position(|h| *h == c).unwrap()].parse::<f64>().unwrap();
            assert!((eta.0..=eta.1).contains(&col("eta_abs")) && (moved.0..=moved.1).contains(&col("mask_frac")), "{name}: {log}");
            assert_eq!(col("beta"), 0.0);
        }
        hashes.push(a.weights_hash);
        for d in [straight, two, killed] {
            let _ = std::fs::remove_dir_all(d);
        }
    }
    hashes.sort();
    hashes.dedup();
    assert_eq!(hashes.len(), 3, "the defence and its controls are three trainings");
}

#[test]
fn defense_threads_and_resume_are_bit_exact() {
    let straight = tmp("def-straight");
    let a = real_defense(&straight, 1, false, &RunOpts::default()).unwrap();
    let two = tmp("def-two");
    let t2 = real_defense(&two, 2, false, &RunOpts::default()).unwrap();
    assert_eq!(a.weights_hash, t2.weights_hash, "defence differs with 2 threads");
    assert_eq!(strip_log(&straight), strip_log(&two));
    let killed = tmp("def-killed");
    let e = real_defense(&killed, 1, false, &RunOpts { stop_at: Some((1, 5)), ..RunOpts::default() }).unwrap_err();
    assert_eq!(common::stopped_at(&e), Some((1, 5)), "{e:?}");
    let b = real_defense(&killed, 1, true, &RunOpts::default()).unwrap();
    assert_eq!(b.resumed_from, 1);
    assert_eq!(a.weights_hash, b.weights_hash, "resumed defence differs from the straight run");
    assert_eq!(a.result_sha256, b.result_sha256);
    assert_eq!(strip_log(&straight), strip_log(&killed));
    // The attack acted: beta and |eta| are logged and positive.
    let log = std::fs::read_to_string(straight.join("log.csv")).unwrap();
    let header: Vec<&str> = log.lines().next().unwrap().split(',').collect();
    let row: Vec<&str> = log.lines().nth(1).unwrap().split(',').collect();
    let col = |name: &str| row[header.iter().position(|h| *h == name).unwrap()].parse::<f64>().unwrap();
    assert!(col("beta") >= 0.5 && col("eta_abs") > 0.0, "{log}");
    // The result loads as a victim.
    let (agent, pcfg) = Agent::load(&straight.join("policy.safetensors")).unwrap();
    assert_eq!(agent.hash(), a.weights_hash);
    assert_eq!(pcfg.lr, 3e-4);
    for d in [straight, two, killed] {
        let _ = std::fs::remove_dir_all(d);
    }
}

// ------------------------------------------------------------------ files, end to end

#[test]
fn victim_adversary_defense_pipeline_through_files() {
    use agmr_repro::rl::vecenv::{train, TrainConfig};
    let root = tmp("pipeline");
    // A tiny victim: 1 iteration of 2 envs x 20 steps.
    let mut tc = TrainConfig { iterations: 1, ..TrainConfig::default() };
    tc.ppo.num_envs = 2;
    tc.ppo.steps = 20;
    tc.ppo.hidden = vec![32, 32];
    let vs = train(&tc, &root.join("victim"), false, 1, &Default::default()).unwrap();
    let (victim, _) = Agent::load(&vs.policy_path).unwrap();
    // The adversary: 1 iteration; its file loads into the attack's AgmrPolicy.
    let acfg = real_cfg(2, 20, 1);
    let adv_out = root.join("adversary");
    let s = train_adversary(&acfg, victim, &adv_out, false, 1, &RunOpts::default()).unwrap();
    let pol = load_agmr_policy(&s.result_path).unwrap();
    let l = agmr_repro::nn::io::load(&s.result_path).unwrap();
    for name in ["mask.0.weight", "mask.6.bias", "value.0.weight", "value.6.bias"] {
        assert!(l.tensors.contains_key(name), "{name} missing");
    }
    assert_eq!(pol.layers.len(), 4);
    assert_eq!((pol.layers[0].in_dim, pol.layers[0].out_dim, pol.layers[3].out_dim), (34, 64, 34));
    // The same probabilities as the trained Mlp (rebuilt from the checkpoint).
    let ck = agmr_repro::rl::checkpoint::latest(&adv_out).unwrap().unwrap();
    assert_eq!(load_agmr_policy(&ck).unwrap(), pol);
    // The defence: 1 iteration from the files.
    let train = DefenseTrain { iterations: 1, num_envs: Some(2), steps: Some(20), ..DefenseTrain::default() };
    let dcfg = DefenseConfig { train, ..DefenseConfig::default() };
    let d = defend(&dcfg, &vs.policy_path, Some(&s.result_path), &root.join("defend"), false, 1, &RunOpts::default()).unwrap();
    let (def, pcfg) = Agent::load(&d.result_path).unwrap();
    assert_eq!(def.hash(), d.weights_hash);
    assert_eq!((pcfg.num_envs, pcfg.steps, pcfg.lr, pcfg.hidden.clone()), (2, 20, 3e-4, vec![32, 32]));
    let _ = std::fs::remove_dir_all(&root);
}

/// Beta per step of `repro eval --attack agmr --record`.
fn recorded_betas(adversary: &Path, dir: &Path) -> Vec<f32> {
    let rec = dir.join("rec");
    common::eval_flat_record(&rec, &["--attack", "agmr", "--adversary", adversary.to_str().unwrap(), "--episodes", "1"]);
    let text = std::fs::read_to_string(rec.join("records.csv")).unwrap();
    let mut lines = text.lines();
    let col = lines.next().unwrap().split(',').position(|c| c == "beta").expect("a beta column");
    lines.map(|l| l.split(',').nth(col).unwrap().parse().unwrap()).collect()
}

/// `repro train-adversary --agmr-beta-gain` trains under the centred beta
/// rule, and `repro eval` attacks with the rule the adversary was trained
/// with (its metadata), not the default: betas below 1/2 appear, which
/// Eq. 10 as written can never give. The committed Eq. 10 adversary keeps
/// every beta in [1/2, sigmoid(1)].
#[test]
fn eval_attacks_with_the_beta_rule_the_adversary_was_trained_with() {
    let d = tmp("beta-rule");
    let victim = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/victims/flat.safetensors");
    let out = d.join("adv");
    let args = [
        "train-adversary",
        "--victim",
        victim.to_str().unwrap(),
        "--terrain",
        "flat",
        "--iterations",
        "1",
        "--envs",
        "2",
        "--steps",
        "8",
        "--threads",
        "1",
        "--agmr-beta-gain",
        "8",
        "--out",
        out.to_str().unwrap(),
    ];
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_repro")).args(args).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let centred = recorded_betas(&out.join("adversary.safetensors"), &d.join("centred"));
    assert_eq!(centred.len(), 400);
    assert!(centred.iter().any(|&b| b < 0.5), "no beta below 1/2 under the centred rule");
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/adversaries/training/flat");
    let committed = dir.join(std::fs::read_to_string(dir.join("latest")).unwrap().trim());
    let paper = recorded_betas(&committed, &d.join("paper"));
    let hi = 1.0 / (1.0 + (-1.0f32).exp());
    assert!(paper.iter().all(|&b| (0.5..=hi + 1e-6).contains(&b)), "an Eq. 10 beta outside [0.5, {hi}]");
    let _ = std::fs::remove_dir_all(&d);
}

/// AGMR training really learns: where its reward is J itself (a world in
/// which the victim's reward is minus the squared distance of the action it
/// took from its own clean mean action, on fixed observations: a larger
/// perturbation along AGMR's ascent direction always pays), the
/// adversary's reward rises and its mask comes to
/// select nearly every dimension (under Eq. 10 the most it can do: then
/// beta = sigmoid(1) on every dimension).
#[test]
fn the_adversary_learns_where_its_reward_is_j() {
    let (v, _) = victim(4, 2, 7);
    let out = tmp("learns");
    let clean = v.clone();
    let deviation = move |obs: &[f32], a: &[f32]| -> f32 {
        let m = clean.act(obs);
        -(0..2).map(|j| (a[j] - m[j]).powi(2)).sum::<f32>()
    };
    let mut env = FixedObs::new(32, 20, 12, deviation);
    let mut cfg = toy_cfg(32, 40, 30);
    cfg.attack.eps = 0.5;
    // A fixed lr: the schedule's bounds move with it.
    (cfg.train.ppo.lr, cfg.train.ppo.lr_min, cfg.train.ppo.lr_max) = (3e-3, 3e-3, 3e-3);
    run_adversary(&mut env, &cfg, v, &out, false, &RunOpts::default()).unwrap();
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    let mut lines = log.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|c| *c == n).unwrap();
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|x| x.parse().unwrap_or(f64::NAN)).collect()).collect();
    let mean = |r: &[Vec<f64>], c: usize| r.iter().map(|x| x[c]).sum::<f64>() / r.len() as f64;
    let (first, last) = (&rows[..3], &rows[rows.len() - 3..]);
    let (adv, mask) = (col("adv_reward_per_step"), col("mask_frac"));
    eprintln!(
        "adv reward {:.5} -> {:.5}, mask fraction {:.3} -> {:.3}",
        mean(first, adv),
        mean(last, adv),
        mean(first, mask),
        mean(last, mask)
    );
    assert!(mean(last, mask) > 0.8, "the mask did not learn to select (nearly) every dimension");
    assert!(mean(last, adv) > mean(first, adv), "the adversary's reward did not rise");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn training_refuses_a_reference_that_evaluation_would_take_otherwise() {
    // attack.reference Sample without agmr_sample_action: evaluation samples
    // the reference action, so training on the mean would differ from it.
    let attack = AttackConfig { reference: agmr_repro::attack::Reference::Sample, ..AttackConfig::default() };
    let e = AdversaryConfig { attack: attack.clone(), ..AdversaryConfig::default() }.validate().unwrap_err();
    assert!(format!("{e:#}").contains("adversary.attack.reference"), "{e:#}");
    let ok = AttackConfig { agmr: agmr_repro::attack::AgmrSettings { sample_action: true, ..attack.agmr.clone() }, ..attack.clone() };
    AdversaryConfig { attack: ok, ..AdversaryConfig::default() }.validate().unwrap();
    let pol = mlp_to_agmr_policy(&mask_mlp(4, 34)).unwrap();
    let e = agmr_repro::train::defense::AgmrHook::new(pol, attack, SeedKey::root(1).stream("attack"), true).err().unwrap();
    assert!(format!("{e:#}").contains("defense.attack.reference"), "{e:#}");
}

/// The adversary's settings embed the PPO core's, its fall reward its own
/// (+10); keys and files keep the flat record they were first written in,
/// the victim's fall reward in it, and write a PPO setting that record had
/// no field for only when it is not the value the record implied.
#[test]
fn the_adversarys_ppo_settings_keep_the_flat_record_of_keys() {
    #[derive(serde::Serialize, serde::Deserialize)]
    struct Keyed(#[serde(with = "agmr_repro::train::adversary::wire")] AdversaryTrain);
    let d = AdversaryTrain::default();
    assert_eq!(d.ppo.fall_reward, 10.0);
    let text = ron::to_string(&Keyed(d.clone())).unwrap();
    assert!(text.contains("num_envs:100") && text.contains("fall_reward:-10.0"), "{text}");
    assert!(!text.contains("ppo") && !text.contains("target_kl") && !text.contains("value_coef"), "{text}");
    assert_eq!(ron::from_str::<Keyed>(&text).unwrap().0, d);
    let mut other = d.clone();
    (other.ppo.target_kl, other.ppo.entropy_coef, other.ppo.fall_reward) = (Some(0.02), 0.01, 5.0);
    let text = ron::to_string(&Keyed(other.clone())).unwrap();
    assert!(text.contains("target_kl:Some(Some(0.02))") && text.contains("entropy_coef:Some(0.01)"), "{text}");
    assert!(text.contains("fall_reward:-5.0"), "{text}");
    assert_eq!(ron::from_str::<Keyed>(&text).unwrap().0, other);
}
