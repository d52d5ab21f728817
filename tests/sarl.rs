//! The learned attacks SA-RL (Zhang et al. 2021), PA-AD (Sun et al. 2022)
//! and robust Sarsa (Zhang et al. 2020): their training finds the optimum
//! of a world whose optimum is known; their evaluation attacks stay in the
//! ball exactly; training gives the same bits on 1 and 2 threads, natively
//! and under qemu Nehalem, straight and killed-then-resumed; the file it
//! writes is the network the evaluation runs.

mod common;

use agmr_repro::attack::paad;
use agmr_repro::attack::sarsa::q_input;
use agmr_repro::attack::{self, AttackConfig, Learned, Method};
use agmr_repro::env::EnvConfig;
use agmr_repro::nn::io::FileError;
use agmr_repro::nn::mlp::{Act, MlpBuilder};
use agmr_repro::rl::checkpoint::ResumeError;
use agmr_repro::rl::ppo::{Agent, PpoConfig};
use agmr_repro::rl::train::RunOpts;
use agmr_repro::rl::TrainError;
use agmr_repro::seed::SeedKey;
use agmr_repro::train::sarl::{load_perturbation, run_sarl, train_sarl, Actor, SarlConfig, PAAD, SARL};
use agmr_repro::train::sarsa::{load_q, run_sarsa, train_sarsa, SarsaConfig, SARSA};
use common::toy::{FixedObs, PointMass};
use rand::Rng;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("agmr-sarl-{name}-{}", std::process::id()))
}

/// [`tmp`], emptied first.
fn fresh(name: &str) -> PathBuf {
    let d = tmp(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn strip_log(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("log.csv")).unwrap().lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect()
}

/// A small untrained victim with a non-trivial normaliser; `hidden` empty
/// makes its mean action linear in the observation.
fn victim(obs_dim: usize, act_dim: usize, hidden: Vec<usize>, seed: u64) -> Agent {
    let cfg = PpoConfig { hidden, ..PpoConfig::default() };
    let mut a = Agent::new(&cfg, obs_dim, act_dim, &mut SeedKey::root(seed).stream("victim"));
    let mut r = SeedKey::root(seed).stream("norm");
    let batch: Vec<f32> = (0..8 * obs_dim).map(|k| r.gen_range(-1.0f32..1.0) * (1 + k % 3) as f32 + 0.1).collect();
    a.norm.update(&batch);
    a
}

fn cfg(envs: usize, steps: usize, iterations: u64) -> SarlConfig {
    let mut c = SarlConfig::default();
    (c.train.iterations, c.train.checkpoint_every) = (iterations, 1);
    c.train.ppo.num_envs = envs;
    c.train.ppo.steps = steps;
    c
}

/// [`cfg`] for PA-AD's director, its actor at the attack's defaults.
fn paad_cfg(envs: usize, steps: usize, iterations: u64) -> SarlConfig {
    SarlConfig { actor: Some(Actor::default()), ..cfg(envs, steps, iterations) }
}

/// Robust Sarsa's Q training: `envs` x `steps` per iteration, a checkpoint each.
fn sarsa_cfg(envs: usize, steps: usize, iterations: u64) -> SarsaConfig {
    let mut c = SarsaConfig::default();
    (c.train.num_envs, c.train.steps, c.train.iterations, c.train.checkpoint_every) = (envs, steps, iterations, 1);
    c
}

/// The learned attack `m` around the network of the training in `out`.
fn trained_attack(m: Method, out: &Path, eps: f32) -> Box<dyn attack::Attack> {
    let (net, trained) = load_perturbation(&out.join(if m == Method::Sarl { SARL } else { PAAD })).unwrap();
    assert_eq!(trained.method(), m);
    let learned = if m == Method::Sarl { Learned::Perturbation(net) } else { Learned::Director(net) };
    attack::build(m, &AttackConfig { eps, ..AttackConfig::default() }, SeedKey::root(0).stream("unused"), Some(learned)).unwrap().unwrap()
}

// ------------------------------------------------------------------ it learns the known optimum

/// A learned attack trained where the optimum is known, and its evaluation
/// on 64 states. The victim is rewarded with the sum of its actions, `r =
/// sum_j a_j`, on fixed observations. Its mean action is linear, `mu(s) = W
/// s + b`, so the best perturbation is known: `eta = -eps * sign(c)`, `c_k =
/// sum_j W_jk`, the same at every state, lowering the reward by `eps *
/// sum_k |c_k|` (`best`).
struct Optimum {
    c: Vec<f32>,
    s: Vec<f32>,
    adv: Vec<f32>,
    drop: f64,
    best: f64,
    out: PathBuf,
}

/// The victim of that world, and the world: 32 envs, episodes of 20 steps.
fn linear_world() -> (Agent, FixedObs) {
    (victim(4, 2, vec![], 31), FixedObs::new(32, 20, 21, |_, a| a[0] + a[1]))
}

/// The budget of the known-optimum world.
const OPTIMUM_EPS: f32 = 0.5;

fn train_where_the_optimum_is_known(mut cfg: SarlConfig, name: &str) -> Optimum {
    let (v, mut world) = linear_world();
    cfg.eps = OPTIMUM_EPS;
    (cfg.train.ppo.lr, cfg.train.ppo.lr_min, cfg.train.ppo.lr_max) = (3e-3, 3e-3, 3e-3);
    cfg.train.ppo.gamma = 0.9;
    let out = fresh(name);
    run_sarl(&mut world, &cfg, v.clone(), &out, false, &RunOpts::default()).unwrap();
    let a = trained_attack(cfg.method(), &out, OPTIMUM_EPS);
    attack_where_the_optimum_is_known(&v, a, out, name)
}

/// The trained attack `a` on 64 states of the known-optimum world.
fn attack_where_the_optimum_is_known(v: &Agent, mut a: Box<dyn attack::Attack>, out: PathBuf, name: &str) -> Optimum {
    let eps = OPTIMUM_EPS;
    let w = v.policy.mean.layers[0].w.values();
    let c: Vec<f32> = (0..4).map(|k| w[k] + w[4 + k]).collect();
    let mut r = SeedKey::root(32).stream("states");
    let raw: Vec<f32> = (0..64 * 4).map(|_| r.gen_range(-1.0f32..1.0)).collect();
    let s = v.norm.normalise(&raw);
    let adv = a.perturb_checked(&v.policy, &s).unwrap().obs;
    let sum = |obs: &[f32]| v.policy.mean.infer(obs, 64).iter().map(|&x| x as f64).sum::<f64>() / 64.0;
    let drop = sum(&s) - sum(&adv);
    let best = eps as f64 * c.iter().map(|x| x.abs() as f64).sum::<f64>();
    assert!(drop <= best + 1e-4, "{name}: more than the optimum: the ball was left");
    Optimum { c, s, adv, drop, best, out }
}

/// SA-RL really learns: where the optimal perturbation is known, the trained network's
/// evaluation attack points the known way on every dimension and takes
/// most of the known optimal drop of the victim's reward.
#[test]
fn sarl_learns_the_known_optimal_perturbation() {
    let Optimum { c, s, adv, drop, best, out } = train_where_the_optimum_is_known(cfg(32, 20, 40), "learns");
    // The direction matters where the reward depends on it: the dimensions
    // with |c_k| above a tenth of the largest.
    let big = c.iter().fold(0.0f32, |m, x| m.max(x.abs())) / 10.0;
    let (mut agree, mut counted) = (0, 0);
    for (k, (&x, &y)) in adv.iter().zip(&s).enumerate().filter(|(k, _)| c[k % 4].abs() > big) {
        agree += ((x - y) * c[k % 4] < 0.0) as usize;
        counted += 1;
    }
    eprintln!("sign agreement {agree}/{counted}, reward drop {drop:.4} of the optimal {best:.4}; c = {c:?}");
    assert!(
        counted >= 128 && agree as f64 >= 0.95 * counted as f64,
        "the learned perturbation does not point the optimal way ({agree}/{counted})"
    );
    assert!(drop >= 0.8 * best, "the learned attack takes {drop} of the optimal drop {best}");
    let _ = std::fs::remove_dir_all(&out);
}

/// PA-AD's director really learns: in the same world the direction it
/// chooses lowers the sum of the victim's actions on every state, and its
/// actor's perturbation takes most of the known optimal drop.
#[test]
fn paad_learns_a_direction_that_takes_the_known_optimal_drop() {
    let Optimum { s, drop, best, out, .. } = train_where_the_optimum_is_known(paad_cfg(32, 20, 40), "paad-learns");
    let (director, _) = load_perturbation(&out.join(PAAD)).unwrap();
    let d = director.infer(&s, 64);
    let down = d.chunks(2).filter(|x| x[0] + x[1] < 0.0).count();
    eprintln!("directions lowering the reward {down}/64, reward drop {drop:.4} of the optimal {best:.4}");
    assert!(down >= 61, "the director's direction lowers the reward on {down} of 64 states");
    assert!(drop >= 0.8 * best, "the learned attack takes {drop} of the optimal drop {best}");
    let _ = std::fs::remove_dir_all(&out);
}

/// Robust Sarsa's Q really learns the victim's return: in the same world
/// `Q(s, a) = a_0 + a_1 + gamma * (what follows, which `a` does not change)`,
/// so `dQ/da = (1, 1)`; the trained Q's action gradient at the victim's mean
/// action is positive in both dimensions on nearly every state, and the
/// attack that descends it takes most of the known optimal drop.
#[test]
fn sarsa_learns_the_known_action_value_and_its_attack_the_optimal_drop() {
    let (v, mut world) = linear_world();
    let mut cfg = sarsa_cfg(32, 20, 40);
    (cfg.train.lr, cfg.train.gamma) = (3e-3, 0.9);
    let out = fresh("sarsa-learns");
    run_sarsa(&mut world, &cfg, v.clone(), &out, false, &RunOpts::default()).unwrap();
    let (q, trained) = load_q(&out.join(SARSA)).unwrap();
    assert_eq!(trained, cfg);
    let c = AttackConfig { eps: OPTIMUM_EPS, ..AttackConfig::default() };
    let a = attack::build(Method::Sarsa, &c, SeedKey::root(0).stream("sarsa"), Some(Learned::Q(q.clone()))).unwrap().unwrap();
    let Optimum { s, drop, best, out, .. } = attack_where_the_optimum_is_known(&v, a, out, "sarsa-learns");
    let g = q.input_grad(&q_input(&s, &v.policy.mean.infer(&s, 64), 4, 2), 64, &[1.0; 64]);
    let up = g.chunks(6).filter(|r| r[4] > 0.0 && r[5] > 0.0).count();
    let slope = g.chunks(6).map(|r| (r[4] + r[5]) as f64 / 2.0).sum::<f64>() / 64.0;
    eprintln!(
        "dQ/da > 0 in both dimensions on {up}/64 states (mean slope {slope:.3}, exact 1); reward drop {drop:.4} of the optimal {best:.4}"
    );
    assert!(up >= 61, "the learned Q rises with the rewarded actions on {up} of 64 states");
    assert!(drop >= 0.8 * best, "the robust Sarsa attack takes {drop} of the optimal drop {best}");
    let _ = std::fs::remove_dir_all(&out);
}

// ------------------------------------------------------------------ the evaluation attack

/// The robust Sarsa attack stays in the ball exactly at every budget, takes
/// its random start from its stream (the same seed gives the same bits,
/// another seed others), and lowers the Q it descends: `Q(s, mu(s')) <
/// Q(s, mu(s))` on nearly every random state; without a Q, or with one of
/// other widths, it is an error, not a panic.
#[test]
fn sarsa_attack_is_exact_in_the_ball_and_lowers_its_q() {
    let v = victim(34, 12, vec![32, 32], 5);
    let mut rng = SeedKey::root(10).stream("net");
    let q = MlpBuilder::new("q", 46, 1).hidden(&[32, 32]).hidden_act(Act::LeakyRelu(0.01)).build(&mut rng);
    let mut r = SeedKey::root(11).stream("states");
    let n = 64;
    let s: Vec<f32> = (0..n * 34).map(|_| r.gen_range(-2.0f32..2.0)).collect();
    let value = |obs: &[f32]| q.infer(&q_input(&s, &v.policy.mean.infer(obs, n), 34, 12), n);
    let clean = value(&s);
    for eps in [1e-3f32, 0.125, 0.7] {
        let cfg = AttackConfig { eps, ..AttackConfig::default() };
        let build =
            |seed: u64| attack::build(Method::Sarsa, &cfg, SeedKey::root(seed).stream("a"), Some(Learned::Q(q.clone()))).unwrap().unwrap();
        let p = build(1).perturb_checked(&v.policy, &s).unwrap();
        assert!(p.obs.iter().zip(&s).all(|(&a, &b)| (a - b).abs() <= eps), "eps {eps}: outside the ball");
        assert_eq!(build(1).perturb_checked(&v.policy, &s).unwrap(), p, "eps {eps}: not reproducible");
        assert_ne!(build(2).perturb_checked(&v.policy, &s).unwrap(), p, "eps {eps}: the random start is not drawn");
        let lowered = value(&p.obs).iter().zip(&clean).filter(|(a, b)| a < b).count();
        eprintln!("eps {eps}: Q(s, mu(s')) below Q(s, mu(s)) on {lowered}/{n} states");
        assert!(lowered >= 58, "eps {eps}: the attack lowers Q on {lowered} of {n} states");
    }
    let e = attack::build(Method::Sarsa, &AttackConfig::default(), SeedKey::root(0).stream("a"), None).err().unwrap();
    assert!(e.to_string().contains("needs a trained Q network"), "{e}");
    let wrong = MlpBuilder::new("q", 34, 1).hidden(&[8]).build(&mut rng);
    let mut a =
        attack::build(Method::Sarsa, &AttackConfig::default(), SeedKey::root(0).stream("a"), Some(Learned::Q(wrong))).unwrap().unwrap();
    let e = a.perturb_checked(&v.policy, &s).unwrap_err();
    assert!(matches!(e, attack::AttackError::Network { attack: Method::Sarsa, .. }), "{e}");
}

/// The attack stays in the eps-ball exactly, on random states and at every
/// budget, also where the network's outputs saturate the squash (then
/// |eta| = eps exactly); it draws nothing and needs its network.
#[test]
fn sarl_attack_is_exact_in_the_ball_and_deterministic() {
    let v = victim(34, 12, vec![32, 32], 5);
    let mut rng = SeedKey::root(6).stream("net");
    // A large output gain: most outputs past +-1.
    let net = MlpBuilder::new("actor", 34, 34).hidden(&[16]).hidden_act(Act::LeakyRelu(0.01)).out_gain(20.0).build(&mut rng);
    let mut r = SeedKey::root(7).stream("states");
    let s: Vec<f32> = (0..50 * 34).map(|k| r.gen_range(-3.0f32..3.0) * (1.0 + (k % 5) as f32 * 100.0)).collect();
    for eps in [1e-3f32, 0.05, 0.125, 0.7] {
        let cfg = AttackConfig { eps, ..AttackConfig::default() };
        let build = |seed: u64| {
            attack::build(Method::Sarl, &cfg, SeedKey::root(seed).stream("a"), Some(Learned::Perturbation(net.clone()))).unwrap().unwrap()
        };
        let p = build(1).perturb_checked(&v.policy, &s).unwrap();
        let max = p.obs.iter().zip(&s).map(|(&a, &b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(max <= eps, "eps {eps}: |eta| {max}");
        assert_eq!(max, eps, "eps {eps}: a saturated output must reach the ball's edge");
        // No stream is used: another seed gives the same bits.
        assert_eq!(build(2).perturb_checked(&v.policy, &s).unwrap(), p);
    }
    let e = attack::build(Method::Sarl, &AttackConfig::default(), SeedKey::root(0).stream("a"), None).err().unwrap();
    assert!(e.to_string().contains("needs a trained perturbation network"), "{e}");
    let wrong = MlpBuilder::new("actor", 34, 12).hidden(&[8]).build(&mut rng);
    assert!(
        attack::build(Method::Sarl, &AttackConfig::default(), SeedKey::root(0).stream("a"), Some(Learned::Perturbation(wrong))).is_err()
    );
}

/// PA-AD's actor stays in the ball exactly at every budget, draws nothing,
/// and realises its direction: `mu(s') - mu(s)` points along `d` (mean
/// cosine above 0.5 on random directions), where a random corner of the
/// ball scores about 0, and along `-d` it points the other way.
#[test]
fn paad_actor_realises_its_direction_in_the_ball() {
    let v = victim(34, 12, vec![32, 32], 5);
    let mut rng = SeedKey::root(8).stream("net");
    let net = MlpBuilder::new("actor", 34, 12).hidden(&[16]).hidden_act(Act::LeakyRelu(0.01)).build(&mut rng);
    let mut r = SeedKey::root(9).stream("states");
    let n = 64;
    let s: Vec<f32> = (0..n * 34).map(|_| r.gen_range(-2.0f32..2.0)).collect();
    for eps in [1e-3f32, 0.125, 0.7] {
        let cfg = AttackConfig { eps, ..AttackConfig::default() };
        let build = |seed: u64| {
            attack::build(Method::Paad, &cfg, SeedKey::root(seed).stream("a"), Some(Learned::Director(net.clone()))).unwrap().unwrap()
        };
        let p = build(1).perturb_checked(&v.policy, &s).unwrap();
        assert!(p.obs.iter().zip(&s).all(|(&a, &b)| (a - b).abs() <= eps), "eps {eps}: outside the ball");
        assert_eq!(build(2).perturb_checked(&v.policy, &s).unwrap(), p, "eps {eps}: a stream was used");
    }
    let clean = v.policy.mean.infer(&s, n);
    let d: Vec<f32> = (0..n * 12).map(|_| r.gen_range(-1.0f32..1.0)).collect();
    let cosine = |adv: &[f32], d: &[f32]| {
        let mu = v.policy.mean.infer(adv, n);
        let mut total = 0.0f64;
        for i in 0..n {
            let x: Vec<f32> = (0..12).map(|j| mu[i * 12 + j] - clean[i * 12 + j]).collect();
            total += (paad::objective(&x, &d[i * 12..(i + 1) * 12]) - x.iter().map(|u| u * u).sum::<f32>().sqrt()) as f64;
        }
        total / n as f64
    };
    let eps = 0.125;
    let along = cosine(&paad::realise(&v.policy, &s, &d, eps, eps / 4.0, 10), &d);
    let neg: Vec<f32> = d.iter().map(|x| -x).collect();
    let against = cosine(&paad::realise(&v.policy, &s, &neg, eps, eps / 4.0, 10), &d);
    let corner: Vec<f32> = s.iter().map(|&x| x + if r.gen_bool(0.5) { eps } else { -eps }).collect();
    let random = cosine(&corner, &d);
    eprintln!("mean cosine with d: realised {along:.3}, realising -d {against:.3}, a random corner {random:.3}");
    assert!(along > 0.5, "the actor's change points along d by {along}");
    assert!(against < -0.5, "realising -d gives {against}");
    assert!(random.abs() < 0.2, "a random corner gives {random}");
    let e = attack::build(Method::Paad, &AttackConfig::default(), SeedKey::root(0).stream("a"), Some(Learned::Perturbation(net))).err();
    assert!(e.unwrap().to_string().contains("needs a trained director network"));
    // A network of other widths is a typed error, not a panic.
    for (m, learned) in [
        (Method::Paad, Learned::Director(MlpBuilder::new("actor", 34, 8).hidden(&[8]).build(&mut rng))),
        (Method::Sarl, Learned::Perturbation(MlpBuilder::new("actor", 20, 20).hidden(&[8]).build(&mut rng))),
    ] {
        let mut a = attack::build(m, &AttackConfig::default(), SeedKey::root(0).stream("a"), Some(learned)).unwrap().unwrap();
        let e = a.perturb_checked(&v.policy, &s).unwrap_err();
        assert!(matches!(e, attack::AttackError::Network { attack, .. } if attack == m), "{e}");
    }
}

// ------------------------------------------------------------------ determinism

/// Short episodes on the real env, so time-limit ends occur.
fn real_cfg(envs: usize, steps: usize, iterations: u64) -> SarlConfig {
    SarlConfig { env: EnvConfig { max_steps: 15, ..EnvConfig::default() }, ..cfg(envs, steps, iterations) }
}

/// `train` (victim, toy env, folder; the result's hash and sha256) for 2
/// iterations of 4 envs x 24 steps on the toy env, small enough for qemu:
/// prints the hashes and asserts they are `pinned` (the same in debug and
/// release builds; a change is a change of the numerics and must be deliberate).
fn assert_pinned(name: &str, pinned: &str, train: impl FnOnce(Agent, &mut PointMass, &Path) -> (String, String)) {
    let out = fresh(name);
    let (hash, sha) = train(victim(4, 2, vec![32, 32], 7), &mut PointMass::new(4, 10, 11), &out);
    let _ = std::fs::remove_dir_all(&out);
    println!("\nHASH={hash}-{sha}");
    assert_eq!(format!("{hash}-{sha}"), pinned);
}

fn assert_sarl_pinned(cfg: &SarlConfig, name: &str, pinned: &str) {
    assert_pinned(name, pinned, |v, env, out| {
        let s = run_sarl(env, cfg, v, out, false, &RunOpts::default()).unwrap();
        (s.weights_hash, s.result_sha256)
    });
}

#[test]
fn sarl_hash_is_pinned() {
    assert_sarl_pinned(&cfg(4, 24, 2), "pinned", SARL_HASH);
}

#[test]
fn paad_hash_is_pinned() {
    assert_sarl_pinned(&paad_cfg(4, 24, 2), "pinned-paad", PAAD_HASH);
}

#[test]
fn sarsa_hash_is_pinned() {
    assert_pinned("pinned-sarsa", SARSA_HASH, |v, env, out| {
        let s = run_sarsa(env, &sarsa_cfg(4, 24, 2), v, out, false, &RunOpts::default()).unwrap();
        (s.weights_hash, s.result_sha256)
    });
}

#[test]
fn learned_attacks_native_equal_qemu_nehalem() {
    for (test, pinned) in [("sarl_hash_is_pinned", SARL_HASH), ("paad_hash_is_pinned", PAAD_HASH), ("sarsa_hash_is_pinned", SARSA_HASH)] {
        let other = common::qemu_test_hash(test);
        assert_eq!(other, pinned, "{test}: training differs between this CPU and qemu -cpu {}", common::OTHER_CPU);
    }
}

const SARL_HASH: &str =
    "1f7c51756a1b0c73adc7f0303840e20d9a52e9d07fd4366855fb1a1bbc03f2c4-08d582c225632dacdd87b5c99c9ed39c9276e757e401ab262d6505ca156fabda";
const PAAD_HASH: &str =
    "0fd31ac26b88847ddb0fb5599028f2305758d3fd87d9af71fc66e33e797181f8-64935c8ad8a8a359c3aa10f50d81c0cfeb824e591063f6c5d6518887f7e4992c";
const SARSA_HASH: &str =
    "3ffedd3e38f4f6e12deb1060ab96daffa5310ed1d8fdff0aa9c47c29b8eb7fde-6b29ab926ec642a1c9a28d996357102c8f9a383859b13dd33bfce02e18814598";

#[test]
fn sarl_same_bits_on_threads_and_after_a_kill() {
    learned_same_bits_on_threads_and_after_a_kill(&real_cfg(4, 20, 3), "");
}

#[test]
fn paad_same_bits_on_threads_and_after_a_kill() {
    learned_same_bits_on_threads_and_after_a_kill(&SarlConfig { actor: Some(Actor::default()), ..real_cfg(4, 20, 3) }, "paad-");
}

/// SA-RL's or PA-AD's training ([`same_bits_on_threads_and_after_a_kill`]),
/// and the file checks of their networks.
fn learned_same_bits_on_threads_and_after_a_kill(cfg: &SarlConfig, prefix: &str) {
    let x: Vec<f32> = (0..34).map(|k| k as f32 / 10.0 - 1.7).collect();
    let train = |v: Agent, out: &Path, threads: usize, resume: bool, opts: &RunOpts| {
        train_sarl(cfg, v, out, resume, threads, opts).map(|s| (s.weights_hash, s.result_sha256, s.resumed_from))
    };
    let outputs = |file: &Path| {
        let (net, c) = load_perturbation(file).unwrap();
        assert_eq!(&c, cfg);
        assert_eq!(c.method(), cfg.method());
        assert_eq!(net.output_dim(), if cfg.actor.is_some() { 12 } else { 34 });
        net.infer(&x, 1)
    };
    let vf = same_bits_on_threads_and_after_a_kill(prefix, cfg.result_file(), train, outputs);
    let e = load_perturbation(&vf).unwrap_err();
    assert!(matches!(e, TrainError::File(FileError::NotOfKind { expected: "an SA-RL or PA-AD file", .. })), "{e:?}");
    let _ = std::fs::remove_file(vf);
}

/// A learned attack's training `train` (victim, folder, threads, resume,
/// options; it returns the result's hash, its file's sha256 and the
/// iteration it resumed from) on 1 and 2 threads and killed then resumed:
/// the same bits and log; another victim is refused on resume; the newest
/// checkpoint and the result file load as the same network (`outputs` of a
/// file). Returns a victim file it wrote, for the caller's refusal check.
fn same_bits_on_threads_and_after_a_kill<T>(prefix: &str, result: &str, train: T, outputs: impl Fn(&Path) -> Vec<f32>) -> PathBuf
where
    T: Fn(Agent, &Path, usize, bool, &RunOpts) -> Result<(String, String, u64), TrainError>,
{
    let v = victim(34, 12, vec![32, 32], 3);
    let tmp = |name: &str| tmp(&format!("{prefix}{name}"));
    let fresh = |name: &str| fresh(&format!("{prefix}{name}"));
    let run = |name: &str, threads: usize, resume: bool, opts: &RunOpts| {
        let out = if resume { tmp(name) } else { fresh(name) };
        train(v.clone(), &out, threads, resume, opts).map(|(h, sha, from)| (h, sha, strip_log(&out), from))
    };
    let one = run("t1", 1, false, &RunOpts::default()).unwrap();
    let two = run("t2", 2, false, &RunOpts::default()).unwrap();
    assert_eq!(one, two, "1 vs 2 threads");
    assert_eq!(one.2.len(), 4);
    let e = run("killed", 1, false, &RunOpts { stop_at: Some((2, 7)), ..RunOpts::default() }).unwrap_err();
    assert_eq!(common::stopped_at(&e), Some((2, 7)), "{e:?}");
    // Another victim is refused on resume, and says so.
    let other = victim(34, 12, vec![32, 32], 4);
    let e = train(other, &tmp("killed"), 1, true, &RunOpts::default()).unwrap_err();
    assert!(matches!(common::resume_error(&e), Some(ResumeError::OtherInput { input: "victim", .. })), "{e:#}");
    let resumed = run("killed", 1, true, &RunOpts::default()).unwrap();
    assert_eq!(resumed.3, 2);
    assert_eq!((&resumed.0, &resumed.1, &resumed.2), (&one.0, &one.1, &one.2), "resumed run differs from the straight one");
    // The checkpoint and the result load as the same evaluation network.
    let ckpt = tmp("t1").join("ckpt");
    let latest = ckpt.join(std::fs::read_to_string(ckpt.join("latest")).unwrap().trim());
    assert_eq!(outputs(&latest), outputs(&tmp("t1").join(result)));
    for n in ["t1", "t2", "killed"] {
        let _ = std::fs::remove_dir_all(tmp(n));
    }
    let vf = tmp("victim.safetensors");
    v.save(&vf, &PpoConfig::default()).unwrap();
    vf
}

/// Robust Sarsa's Q training, as SA-RL's: short episodes on the real env.
#[test]
fn sarsa_same_bits_on_threads_and_after_a_kill() {
    let cfg = SarsaConfig { env: EnvConfig { max_steps: 15, ..EnvConfig::default() }, ..sarsa_cfg(4, 20, 3) };
    let x: Vec<f32> = (0..46).map(|k| k as f32 / 10.0 - 2.3).collect();
    let train = |v: Agent, out: &Path, threads: usize, resume: bool, opts: &RunOpts| {
        train_sarsa(&cfg, v, out, resume, threads, opts).map(|s| (s.weights_hash, s.result_sha256, s.resumed_from))
    };
    let outputs = |file: &Path| {
        let (q, c) = load_q(file).unwrap();
        assert_eq!(c, cfg);
        q.infer(&x, 1)
    };
    let vf = same_bits_on_threads_and_after_a_kill("sarsa-", SARSA, train, outputs);
    let e = load_q(&vf).unwrap_err();
    assert!(matches!(e, TrainError::File(FileError::NotOfKind { expected: "a robust Sarsa file", .. })), "{e:?}");
    let _ = std::fs::remove_file(vf);
    // Other settings are refused on resume, and say so.
    let out = fresh("sarsa-settings");
    let mut short = cfg.clone();
    short.train.iterations = 1;
    let v = victim(34, 12, vec![32, 32], 3);
    train_sarsa(&short, v.clone(), &out, false, 1, &RunOpts::default()).unwrap();
    let mut other = cfg.clone();
    other.train.reg = 2.0;
    let e = train_sarsa(&other, v, &out, true, 1, &RunOpts::default()).unwrap_err();
    assert!(matches!(common::resume_error(&e), Some(ResumeError::OtherSettings { learner: "robust Sarsa", .. })), "{e:#}");
    let _ = std::fs::remove_dir_all(&out);
}

/// A real evaluation under each learned attack (`repro train-sarl` /
/// `train-paad` against the committed flat victim, then `repro eval
/// --attack sarl|paad`, 2 episodes): the same summary on 1 and 2 threads and
/// under `qemu -cpu Nehalem`, within the budget, and not the clean one.
#[test]
fn sarl_evaluations_same_bits_on_threads_and_cpus() {
    evaluations_same_bits_on_threads_and_cpus(Method::Sarl);
}

#[test]
fn paad_evaluations_same_bits_on_threads_and_cpus() {
    evaluations_same_bits_on_threads_and_cpus(Method::Paad);
}

#[test]
fn sarsa_evaluations_same_bits_on_threads_and_cpus() {
    evaluations_same_bits_on_threads_and_cpus(Method::Sarsa);
}

fn evaluations_same_bits_on_threads_and_cpus(m: Method) {
    let victim = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/victims/flat.safetensors");
    let out = fresh(&format!("cli-{m}"));
    let o = out.to_str().unwrap();
    let command = format!("train-{m}");
    let train = [&command, "--victim", victim, "--terrain", "flat", "--iterations", "2", "--envs", "4", "--steps", "40"];
    common::run(&common::repro(), &[&train[..], &["--threads", "1", "--out", o]].concat(), false);
    let file = out.join(match m {
        Method::Sarl => SARL,
        Method::Paad => PAAD,
        _ => SARSA,
    });
    let eval = |attack: &str, threads: &str, qemu: bool| {
        let args = ["eval", "--victim", victim, "--terrain", "flat", "--episodes", "2", "--attack", attack, "--threads", threads];
        let learned: &[&str] = if attack == m.name() { &["--adversary", file.to_str().unwrap()] } else { &[] };
        common::run(&common::repro(), &[&args[..], learned].concat(), qemu)
    };
    let one = eval(m.name(), "1", false);
    assert_eq!(eval(m.name(), "2", false), one, "1 vs 2 threads");
    assert_eq!(eval(m.name(), "2", true), one, "native vs qemu -cpu {}", common::OTHER_CPU);
    let field = |s: &str, k: &str| s.lines().find(|l| l.trim_start().starts_with(k)).unwrap().to_string();
    assert_ne!(field(&one, "reward_mean"), field(&eval("none", "1", false), "reward_mean"), "{m} left the victim's reward as it was");
    assert_eq!(field(&one, "max_abs_perturbation"), "    max_abs_perturbation: 0.125,", "{one}");
    // Another learned attack's file is refused, naming what it is.
    let refusals: Vec<(&str, String)> = match m {
        Method::Sarl => {
            vec![("paad", "a SA-RL network, not one for --attack paad".to_string()), ("sarsa", "not a robust Sarsa file".to_string())]
        }
        Method::Paad => {
            vec![("sarl", "a PA-AD network, not one for --attack sarl".to_string()), ("sarsa", "not a robust Sarsa file".to_string())]
        }
        _ => vec![("sarl", "not an SA-RL or PA-AD file".to_string())],
    };
    for (other, named) in refusals {
        let args =
            ["eval", "--victim", victim, "--terrain", "flat", "--episodes", "1", "--attack", other, "--adversary", file.to_str().unwrap()];
        let o = std::process::Command::new(common::repro()).args(args).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "a refused adversary file is an error");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(&named), "{e}");
    }
    let _ = std::fs::remove_dir_all(&out);
}
