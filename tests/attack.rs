//! The attack suite (src/attack): budget, determinism, effectiveness, AGMR's
//! Eq. 6-10 magnitudes, and bit-identity native vs `qemu -cpu Nehalem`.
//!
//! The victim is a small deterministic LeakyReLU MLP (34 -> 32 -> 12) with
//! hand-written backprop, defined here so that these tests do not depend on
//! the real policy.

#![allow(clippy::assign_op_pattern, clippy::needless_range_loop)]

mod common;

use agmr_repro::attack::agmr::{
    agmr_beta, agmr_eta, agmr_grad, agmr_perturb, bernoulli_entropy, bernoulli_log_prob, lp_norm, mode_mask, sample_mask, sigmoid,
};
use agmr_repro::attack::{self, project, AgmrParams, AgmrPolicy, AttackConfig, BetaRule, EotNoise, Method, Victim};

/// The paper's attacks by name.
fn names() -> [&'static str; 10] {
    Method::PAPER.map(Method::name)
}

/// The paper's attacks and the RL attacks, by name.
fn every_name() -> Vec<&'static str> {
    Method::PAPER.iter().chain(&Method::RL).map(|m| m.name()).collect()
}

/// `attack::build` by name: the attack, or the error of an unknown name or of a bad config.
fn build(name: &str, cfg: &AttackConfig, rng: ChaCha8Rng, agmr: Option<AgmrPolicy>) -> anyhow::Result<Box<dyn attack::Attack>> {
    let m = Method::parse(name).map_err(anyhow::Error::msg)?;
    attack::build(m, cfg, rng, agmr.map(attack::Learned::Mask))?.ok_or_else(|| anyhow::anyhow!("{name} is no attack"))
}
use agmr_repro::hash::Hasher;
use rand::Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

const D: usize = 34;
const A: usize = 12;
const H: usize = 32;

/// A fixed random 34 -> 32 -> 12 MLP, LeakyReLU(0.1) hidden, identity
/// output, and a critic `V = c0 + c . h` on the same hidden layer.
struct TestVictim {
    w1: Vec<f32>, // [H, D]
    b1: Vec<f32>,
    w2: Vec<f32>, // [A, H]
    b2: Vec<f32>,
    std: Vec<f32>,
    c: Vec<f32>, // [H]
    c0: f32,
}

const SLOPE: f32 = 0.1;

impl TestVictim {
    fn new(seed: u64) -> Self {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        let mut u = |n: usize, b: f32| -> Vec<f32> { (0..n).map(|_| r.gen_range(-b..b)).collect() };
        let w1 = u(H * D, 1.5 / (D as f32).sqrt());
        let b1 = u(H, 0.5);
        let w2 = u(A * H, 1.5 / (H as f32).sqrt());
        let b2 = u(A, 0.1);
        let std = (0..A).map(|j| 0.3 + 0.05 * j as f32).collect();
        // Drawn last, so the actor's weights are those of before the critic existed.
        let c = u(H, 1.0 / (H as f32).sqrt());
        let c0 = u(1, 0.5)[0];
        TestVictim { w1, b1, w2, b2, std, c, c0 }
    }

    /// V(x) and dV/dx of one row.
    fn value_row(&self, x: &[f32]) -> (f32, Vec<f32>) {
        let (pre, _) = self.row(x);
        let mut v = self.c0;
        let mut dpre = [0.0f32; H];
        for k in 0..H {
            let h = if pre[k] < 0.0 { SLOPE * pre[k] } else { pre[k] };
            v = v + self.c[k] * h;
            dpre[k] = if pre[k] < 0.0 { SLOPE * self.c[k] } else { self.c[k] };
        }
        let mut g = vec![0.0f32; D];
        for i in 0..D {
            let mut acc = 0.0f32;
            for k in 0..H {
                acc = acc + dpre[k] * self.w1[k * D + i];
            }
            g[i] = acc;
        }
        (v, g)
    }

    fn row(&self, x: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let mut pre = vec![0.0f32; H];
        for k in 0..H {
            let mut acc = self.b1[k];
            for i in 0..D {
                acc = acc + x[i] * self.w1[k * D + i];
            }
            pre[k] = acc;
        }
        let h: Vec<f32> = pre.iter().map(|&p| if p < 0.0 { SLOPE * p } else { p }).collect();
        let mut mu = vec![0.0f32; A];
        for j in 0..A {
            let mut acc = self.b2[j];
            for k in 0..H {
                acc = acc + h[k] * self.w2[j * H + k];
            }
            mu[j] = acc;
        }
        (pre, mu)
    }

    /// `g` = d(sum_j dmu_j mu_j)/dx for one row with pre-activations `pre`.
    fn backprop(&self, pre: &[f32], dmu: &[f32], g: &mut [f32]) {
        let mut dpre = [0.0f32; H];
        for k in 0..H {
            let mut acc = 0.0f32;
            for j in 0..A {
                acc = acc + dmu[j] * self.w2[j * H + k];
            }
            dpre[k] = if pre[k] < 0.0 { SLOPE * acc } else { acc };
        }
        for i in 0..D {
            let mut acc = 0.0f32;
            for k in 0..H {
                acc = acc + dpre[k] * self.w1[k * D + i];
            }
            g[i] = acc;
        }
    }
}

impl Victim for TestVictim {
    fn obs_dim(&self) -> usize {
        D
    }
    fn act_dim(&self) -> usize {
        A
    }
    fn mean(&self, obs: &[f32]) -> Vec<f32> {
        obs.chunks(D).flat_map(|x| self.row(x).1).collect()
    }
    fn std(&self) -> Vec<f32> {
        self.std.clone()
    }
    fn sqdist_grad(&self, obs: &[f32], target: &[f32], w: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let n = obs.len() / D;
        assert_eq!(target.len(), n * A);
        assert_eq!(w.len(), A);
        let mut loss = vec![0.0f32; n];
        let mut grad = vec![0.0f32; n * D];
        for r in 0..n {
            let x = &obs[r * D..(r + 1) * D];
            let t = &target[r * A..(r + 1) * A];
            let (pre, mu) = self.row(x);
            let mut l = 0.0f32;
            let mut dmu = [0.0f32; A];
            for j in 0..A {
                let e = mu[j] - t[j];
                l = l + w[j] * (e * e);
                dmu[j] = 2.0 * w[j] * e;
            }
            loss[r] = l;
            self.backprop(&pre, &dmu, &mut grad[r * D..(r + 1) * D]);
        }
        (loss, grad)
    }
    fn mean_vjp(&self, obs: &[f32], g: &[f32]) -> Vec<f32> {
        let mut grad = vec![0.0f32; obs.len()];
        for (r, x) in obs.chunks(D).enumerate() {
            self.backprop(&self.row(x).0, &g[r * A..(r + 1) * A], &mut grad[r * D..(r + 1) * D]);
        }
        grad
    }
    fn has_critic(&self) -> bool {
        true
    }
    fn value_grad(&self, obs: &[f32]) -> Option<(Vec<f32>, Vec<f32>)> {
        let (v, g): (Vec<f32>, Vec<Vec<f32>>) = obs.chunks(D).map(|x| self.value_row(x)).unzip();
        Some((v, g.concat()))
    }
}

/// A victim whose mean and value do not depend on the state (zero gradients everywhere).
struct ConstVictim;

impl Victim for ConstVictim {
    fn obs_dim(&self) -> usize {
        D
    }
    fn act_dim(&self) -> usize {
        A
    }
    fn mean(&self, obs: &[f32]) -> Vec<f32> {
        vec![0.25; obs.len() / D * A]
    }
    fn std(&self) -> Vec<f32> {
        vec![0.5; A]
    }
    fn sqdist_grad(&self, obs: &[f32], target: &[f32], w: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let n = obs.len() / D;
        let loss = (0..n).map(|r| (0..A).map(|j| w[j] * (0.25 - target[r * A + j]) * (0.25 - target[r * A + j])).sum()).collect();
        (loss, vec![0.0; obs.len()])
    }
    fn mean_vjp(&self, obs: &[f32], _g: &[f32]) -> Vec<f32> {
        vec![0.0; obs.len()]
    }
    fn has_critic(&self) -> bool {
        true
    }
    fn value_grad(&self, obs: &[f32]) -> Option<(Vec<f32>, Vec<f32>)> {
        Some((vec![1.5; obs.len() / D], vec![0.0; obs.len()]))
    }
}

/// `n` states: N(0, 1) per dimension, some rows scaled up (x5, and one
/// around 100) to exercise rounding of `s + eta`.
fn states(n: usize, seed: u64) -> Vec<f32> {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    let mut v = Vec::with_capacity(n * D);
    for i in 0..n {
        let scale = match i % 8 {
            6 => 5.0,
            7 => 100.0,
            _ => 1.0,
        };
        for _ in 0..D {
            let z: f32 = r.sample(StandardNormal);
            v.push(scale * z);
        }
    }
    v
}

fn policy(seed: u64) -> AgmrPolicy {
    AgmrPolicy::init(D, &mut ChaCha8Rng::seed_from_u64(seed))
}

fn make(name: &str, cfg: &AttackConfig, seed: u64) -> Box<dyn attack::Attack> {
    build(name, cfg, ChaCha8Rng::seed_from_u64(seed), Some(policy(99))).unwrap()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Configs that exercise every option at least once.
fn configs() -> Vec<AttackConfig> {
    let d = AttackConfig::default();
    let with = |f: &dyn Fn(&mut AttackConfig)| {
        let mut c = d.clone();
        f(&mut c);
        c
    };
    vec![
        d.clone(),
        AttackConfig { eps: 0.05, steps: 3, ..d.clone() },
        with(&|c| {
            c.eps = 0.3;
            c.eotpgd.noise = EotNoise::Policy;
            c.agmr = attack::AgmrSettings {
                beta: BetaRule::Centered { gain: 8.0 },
                sample: false,
                sample_action: true,
                p: 1.0,
                ..c.agmr.clone()
            };
        }),
        with(&|c| {
            c.agmr.p = f32::INFINITY;
            c.alpha_frac = 1.0;
            c.di2fgsm.prob = 1.0;
        }),
        with(&|c| {
            c.agmr.p = 3.0;
            c.di2fgsm.prob = 0.0;
            c.eotpgd.std = 0.0;
        }),
    ]
}

#[test]
fn registry_builds_every_name() {
    let cfg = AttackConfig::default();
    for name in every_name() {
        let a = make(name, &cfg, 1);
        assert_eq!(a.name(), name);
    }
    assert!(build("nope", &cfg, ChaCha8Rng::seed_from_u64(0), None).is_err());
    let e = build("agmr", &cfg, ChaCha8Rng::seed_from_u64(0), None).err().unwrap();
    assert!(e.to_string().contains("needs a trained mask network"), "{e}");
    let bad = AttackConfig { eps: 0.0, ..cfg.clone() };
    assert!(build("pgd", &bad, ChaCha8Rng::seed_from_u64(0), None).is_err());
    let bad = AttackConfig { agmr: attack::AgmrSettings { scale: 1.5, ..cfg.agmr.clone() }, ..cfg };
    assert!(build("fgsm", &bad, ChaCha8Rng::seed_from_u64(0), None).is_err());
}

#[test]
fn config_defaults_and_serde() {
    let c = AttackConfig::default();
    assert_eq!(c.eps, 0.125);
    assert_eq!(c.steps, 10);
    assert_eq!(c.alpha(), 0.125 / 4.0);
    assert_eq!((c.mifgsm.decay, c.nifgsm.decay, c.di2fgsm.decay, c.di2fgsm.prob, c.di2fgsm.resize), (1.0, 1.0, 0.0, 0.5, 0.9));
    assert_eq!((c.eotpgd.iter, c.tpgd.start_std), (2, 0.001));
    assert!(c.agmr.scale > 0.0 && c.agmr.scale <= 1.0);
    assert!(c.agmr.sample && !c.agmr.sample_action && c.agmr.beta == BetaRule::Paper);
    let s = ron::to_string(&c).unwrap();
    let back: AttackConfig = ron::from_str(&s).unwrap();
    assert_eq!(back, c);
    // Missing fields take defaults; unknown fields are errors.
    let part: AttackConfig = ron::from_str("(eps: 0.25, agmr: (beta: Centered(gain: 4.0)))").unwrap();
    assert_eq!(part.eps, 0.25);
    assert_eq!(part.steps, 10);
    assert_eq!(part.agmr, attack::AgmrSettings { beta: BetaRule::Centered { gain: 4.0 }, ..Default::default() });
    assert!(ron::from_str::<AttackConfig>("(epsilon: 0.25)").is_err());
    // The flat form of keys and files reads back to the same settings,
    // NI-FGSM's own decay (written only when it is not MI-FGSM's) included.
    #[derive(serde::Serialize, serde::Deserialize)]
    struct Keyed(#[serde(with = "agmr_repro::attack::wire")] AttackConfig);
    let mut own = c.clone();
    own.nifgsm.decay = 0.5;
    own.agmr_oracle.dims = vec![3];
    let text = ron::to_string(&Keyed(own.clone())).unwrap();
    assert!(text.contains("decay:1.0") && text.contains("ni_decay:Some(0.5)") && text.contains("agmr_oracle_dims:[3]"), "{text}");
    assert_eq!(ron::from_str::<Keyed>(&text).unwrap().0, own);
    assert!(!ron::to_string(&Keyed(c.clone())).unwrap().contains("ni_decay"));
    // A flat field name of the stage keys' form is no spec field.
    let e = ron::from_str::<AttackConfig>("(agmr_scale: 0.2)").unwrap_err().to_string();
    assert!(e.contains("agmr_scale"), "{e}");
}

#[test]
fn project_is_exact() {
    let mut r = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..200_000 {
        let s: f32 = r.sample::<f32, _>(StandardNormal) * [1.0f32, 1e-3, 37.0, 1e4][r.gen_range(0..4)];
        let eps = [0.125f32, 0.1, 0.3, 1e-3][r.gen_range(0..4)];
        let x = s + r.gen_range(-3.0f32..3.0) * eps;
        let y = project(s, x, eps);
        assert!((y - s).abs() <= eps, "s {s} x {x} y {y} eps {eps}");
        if (x - s).abs() <= eps {
            assert_eq!(y.to_bits(), x.to_bits());
        }
    }
    assert_eq!(project(1.0, f32::NAN, 0.1), 1.0);
}

#[test]
fn every_attack_stays_in_the_ball() {
    let v = TestVictim::new(1);
    let obs = states(40, 2);
    for (ci, cfg) in configs().iter().enumerate() {
        for name in every_name() {
            let mut a = make(name, cfg, 3 + ci as u64);
            for call in 0..2 {
                let p = a.perturb(&v, &obs);
                assert_eq!(p.obs.len(), obs.len());
                let mut max = 0.0f32;
                for (&x, &s) in p.obs.iter().zip(&obs) {
                    assert!(x.is_finite(), "{name} cfg {ci}: non-finite output");
                    max = max.max((x - s).abs());
                }
                assert!(max <= cfg.eps, "{name} cfg {ci} call {call}: max |eta| {max} > eps {}", cfg.eps);
                assert!(max > 0.0, "{name} cfg {ci}: did not perturb at all");
                assert_eq!(p.masked.is_some(), name == "agmr");
            }
        }
    }
}

#[test]
fn same_seed_same_bits_other_seed_other_bits() {
    let v = TestVictim::new(1);
    let obs = states(16, 4);
    for cfg in configs() {
        for name in every_name() {
            let run = |seed: u64| {
                let mut a = make(name, &cfg, seed);
                let p1 = a.perturb(&v, &obs);
                let p2 = a.perturb(&v, &obs);
                (p1, p2)
            };
            let (a1, a2) = run(7);
            let (b1, b2) = run(7);
            assert_eq!(bits(&a1.obs), bits(&b1.obs), "{name}");
            assert_eq!(bits(&a2.obs), bits(&b2.obs), "{name}");
            let beta = |p: &attack::Perturbation| p.masked.as_ref().map(|m| bits(&m.beta));
            assert_eq!(beta(&a1), beta(&b1), "{name}");
            assert_eq!(a1.masked.map(|m| m.mask), b1.masked.map(|m| m.mask), "{name}");
            // Each call draws fresh randomness, and another seed differs
            // (AGMR in mode mode with a mean action is the one deterministic attack
            // up to its s' noise, which still differs).
            assert_ne!(bits(&a1.obs), bits(&a2.obs), "{name}: second call repeated the first");
            let (c1, _) = run(8);
            assert_ne!(bits(&a1.obs), bits(&c1.obs), "{name}: seed did not matter");
        }
    }
}

/// Squared distance (w = 1) or KL (TPGD) of mu(x) to mu(s), per row.
fn loss(v: &TestVictim, x: &[f32], s: &[f32], kl: bool) -> Vec<f32> {
    let w: Vec<f32> = if kl { v.std.iter().map(|&sd| 1.0 / (2.0 * sd * sd)).collect() } else { vec![1.0; A] };
    v.sqdist_grad(x, &v.mean(s), &w).0
}

#[test]
fn gradient_attacks_raise_the_loss() {
    let v = TestVictim::new(11);
    // Typical states: unit scale only.
    let n = 200;
    let mut r = ChaCha8Rng::seed_from_u64(12);
    let obs: Vec<f32> = (0..n * D).map(|_| r.sample(StandardNormal)).collect();
    let cfg = AttackConfig::default();
    let eps = cfg.eps;
    // Baseline: a random corner of the ball (same L-inf size as FGSM's).
    let corner: Vec<f32> = obs.iter().map(|&s| s + if r.gen::<bool>() { eps } else { -eps }).collect();
    let mut report = String::new();
    for name in ["fgsm", "di2fgsm", "mifgsm", "nifgsm", "rfgsm", "pgd", "tpgd", "eotpgd", "agmr"] {
        let kl = name == "tpgd";
        let base = loss(&v, &corner, &obs, kl);
        let mut a = make(name, &cfg, 13);
        let p = a.perturb(&v, &obs);
        let l = loss(&v, &p.obs, &obs, kl);
        let mean = |x: &[f32]| x.iter().map(|&y| y as f64).sum::<f64>() / x.len() as f64;
        let wins = l.iter().zip(&base).filter(|(a, b)| a > b).count() as f64 / n as f64;
        let ratio = mean(&l) / mean(&base);
        report += &format!("{name}: loss ratio vs random corner {ratio:.2}, rows won {wins:.2}\n");
        let (min_ratio, min_wins) = if name == "agmr" { (1.0, 0.5) } else { (1.5, 0.8) };
        assert!(ratio > min_ratio && wins >= min_wins, "{name} does not climb its loss:\n{report}");
    }
    println!("{report}");
}

#[test]
fn zero_gradient_means_no_step_and_no_nan() {
    let v = ConstVictim;
    let obs = states(8, 21);
    let cfg = AttackConfig::default();
    for name in every_name() {
        let p = make(name, &cfg, 22).perturb(&v, &obs);
        assert!(p.obs.iter().all(|x| x.is_finite()), "{name}");
        for (&x, &s) in p.obs.iter().zip(&obs) {
            assert!((x - s).abs() <= cfg.eps);
        }
        if name == "fgsm" || name == "agmr" {
            // sign(0) = 0: no perturbation at all.
            assert_eq!(bits(&p.obs), bits(&obs), "{name}");
        }
        if name == "agmr" {
            let b = p.masked.unwrap().beta;
            assert!(b.iter().all(|&x| x == sigmoid(0.5)), "{b:?}");
        }
    }
}

#[test]
fn mi_normalisation_is_per_sample() {
    let mut g = vec![0.0f32; 2 * D];
    for j in 0..D {
        g[j] = (j as f32 - 10.0) * 1e-3;
        g[D + j] = (j as f32 * 0.7 - 3.0) * 1e4;
    }
    let mut alone = g[..D].to_vec();
    attack::normalise_rows_l1mean(&mut alone, D);
    attack::normalise_rows_l1mean(&mut g, D);
    assert_eq!(bits(&g[..D]), bits(&alone));
    let m: f32 = g[D..].iter().map(|x| x.abs()).sum::<f32>() / D as f32;
    assert!((m - 1.0).abs() < 1e-5);
    let mut z = vec![0.0f32; D];
    attack::normalise_rows_l1mean(&mut z, D);
    assert!(z.iter().all(|&x| x == 0.0));
}

#[test]
fn agmr_magnitudes_are_exactly_beta_eps() {
    let v = TestVictim::new(31);
    let n = 64;
    let obs = states(n, 32);
    let pol = policy(33);
    let mut r = ChaCha8Rng::seed_from_u64(34);
    let mask = sample_mask(&pol.probs(&obs), &mut r);
    assert!(mask.iter().all(|&m| m == 0.0 || m == 1.0));
    let noise: Vec<f32> = (0..n * D).map(|_| r.sample(StandardNormal)).collect();
    let action = v.mean(&obs);
    for (eps, p, rule) in
        [(0.125f32, 2.0f32, BetaRule::Paper), (0.3, 1.0, BetaRule::Paper), (0.125, f32::INFINITY, BetaRule::Centered { gain: 8.0 })]
    {
        let params = AgmrParams { eps, scale: 0.1, p, beta: rule };
        let (adv, beta) = agmr_perturb(&v, &obs, &action, &mask, &noise, &params);
        let g = agmr_grad(&v, &obs, &action, &noise, 0.1);
        let eta = agmr_eta(&g, &mask, &beta, eps, D);
        let mut nonzero = 0;
        for i in 0..n {
            let b = beta[i];
            if rule == BetaRule::Paper {
                assert!(b >= 0.5 && b <= sigmoid(1.0), "beta {b}");
            }
            // Independent f64 recomputation of Eq. 9-10.
            let (gi, mi) = (&g[i * D..(i + 1) * D], &mask[i * D..(i + 1) * D]);
            let norm = |f: &dyn Fn(usize) -> f64| -> f64 {
                if p.is_infinite() {
                    (0..D).map(|j| f(j).abs()).fold(0.0, f64::max)
                } else {
                    (0..D).map(|j| f(j).abs().powf(p as f64)).sum::<f64>().powf(1.0 / p as f64)
                }
            };
            let gc = norm(&|j| mi[j] as f64 * gi[j] as f64) / norm(&|j| mi[j] as f64);
            let gr = norm(&|j| (1.0 - mi[j] as f64) * gi[j] as f64) / norm(&|j| 1.0 - mi[j] as f64);
            let rr = gc / (gc + gr);
            let want = match rule {
                BetaRule::Paper => 1.0 / (1.0 + (-rr).exp()),
                BetaRule::Centered { gain } => 1.0 / (1.0 + (-(gain as f64) * (rr - 0.5)).exp()),
            };
            assert!((b as f64 - want).abs() < 1e-5, "beta {b} vs {want}");
            for j in i * D..(i + 1) * D {
                let mag = eta[j].abs();
                if g[j] != 0.0 {
                    nonzero += 1;
                    let expect = if mask[j] == 1.0 { eps * b } else { eps * (1.0 - b) };
                    assert_eq!(mag.to_bits(), expect.to_bits(), "row {i} dim {j}");
                    assert_eq!(eta[j] > 0.0, g[j] > 0.0);
                } else {
                    assert_eq!(mag, 0.0);
                }
                // The returned state is s + eta, float-exact.
                assert_eq!(adv[j].to_bits(), (obs[j] + eta[j]).to_bits());
            }
        }
        assert!(nonzero > n * D / 2);
    }
}

#[test]
fn agmr_degenerate_masks() {
    let v = TestVictim::new(41);
    let obs = states(4, 42);
    let noise = vec![0.3f32; obs.len()];
    let action = v.mean(&obs);
    let g = agmr_grad(&v, &obs, &action, &noise, 0.1);
    for i in 0..4 {
        let gi = &g[i * D..(i + 1) * D];
        assert_eq!(agmr_beta(gi, &[1.0; D], 2.0, BetaRule::Paper), sigmoid(1.0));
        assert_eq!(agmr_beta(gi, &[0.0; D], 2.0, BetaRule::Paper), 0.5);
        assert_eq!(agmr_beta(&[0.0; D], &[1.0; D], 2.0, BetaRule::Paper), sigmoid(0.5));
        assert_eq!(agmr_beta(&[0.0; D], &[0.0; D], 2.0, BetaRule::Paper), sigmoid(0.5));
    }
    // All-ones mask: every dimension gets sigmoid(1) * eps.
    let params = AgmrParams { eps: 0.125, scale: 0.1, p: 2.0, beta: BetaRule::Paper };
    let ones = vec![1.0f32; obs.len()];
    let (adv, beta) = agmr_perturb(&v, &obs, &action, &ones, &noise, &params);
    assert!(beta.iter().all(|&b| b == sigmoid(1.0)));
    for j in 0..obs.len() {
        if g[j] != 0.0 {
            assert_eq!(adv[j].to_bits(), (obs[j] + sign_of(g[j]) * (0.125 * sigmoid(1.0))).to_bits());
        }
    }
    assert_eq!(lp_norm(&[3.0, -4.0], 2.0), 5.0);
    assert_eq!(lp_norm(&[3.0, -4.0], 1.0), 7.0);
    assert_eq!(lp_norm(&[3.0, -4.0], f32::INFINITY), 4.0);
}

fn sign_of(x: f32) -> f32 {
    if x > 0.0 {
        1.0
    } else {
        -1.0
    }
}

#[test]
fn agmr_policy_forward_log_prob_and_modes() {
    let obs = states(8, 51);
    let pol = policy(52);
    // Forward pass against an f64 reference.
    let z = pol.logits(&obs);
    for r in 0..8 {
        let mut h: Vec<f64> = obs[r * D..(r + 1) * D].iter().map(|&x| x as f64).collect();
        for (l, layer) in pol.layers.iter().enumerate() {
            let mut y = vec![0.0f64; layer.out_dim];
            for j in 0..layer.out_dim {
                y[j] = layer.b[j] as f64 + (0..layer.in_dim).map(|k| h[k] * layer.w[j * layer.in_dim + k] as f64).sum::<f64>();
                if l + 1 < pol.layers.len() && y[j] < 0.0 {
                    y[j] *= 0.01;
                }
            }
            h = y;
        }
        for j in 0..D {
            assert!((z[r * D + j] as f64 - h[j]).abs() < 1e-4, "logit {} vs {}", z[r * D + j], h[j]);
        }
    }
    assert_eq!(pol.layers.iter().map(|l| l.out_dim).collect::<Vec<_>>(), vec![64, 64, 64, 34]);
    // log-prob and entropy against f64.
    let probs = pol.probs(&obs);
    let mask = sample_mask(&probs, &mut ChaCha8Rng::seed_from_u64(53));
    let lp = pol.log_prob(&obs, &mask);
    let ent = pol.entropy(&obs);
    assert_eq!(bits(&lp), bits(&bernoulli_log_prob(&z, &mask, D)));
    assert_eq!(bits(&ent), bits(&bernoulli_entropy(&z, D)));
    for r in 0..8 {
        let (mut want_lp, mut want_h) = (0.0f64, 0.0f64);
        for j in r * D..(r + 1) * D {
            let p = 1.0 / (1.0 + (-(z[j] as f64)).exp());
            want_lp += if mask[j] == 1.0 { p.ln() } else { (1.0 - p).ln() };
            want_h -= p * p.ln() + (1.0 - p) * (1.0 - p).ln();
        }
        assert!((lp[r] as f64 - want_lp).abs() < 1e-4, "{} vs {want_lp}", lp[r]);
        assert!((ent[r] as f64 - want_h).abs() < 1e-4, "{} vs {want_h}", ent[r]);
    }
    // Extreme logits stay finite.
    let big = bernoulli_log_prob(&[200.0, -200.0], &[0.0, 1.0], 2);
    assert!(big[0].is_finite() && (big[0] + 400.0).abs() < 1e-3);
    // The attack reports the mask it used; mode mode thresholds at 0.5.
    let v = TestVictim::new(54);
    let cfg = AttackConfig { agmr: attack::AgmrSettings { sample: false, ..Default::default() }, ..AttackConfig::default() };
    let mut a = build("agmr", &cfg, ChaCha8Rng::seed_from_u64(55), Some(pol.clone())).unwrap();
    let p = a.perturb(&v, &obs);
    let m = p.masked.unwrap();
    assert_eq!(m.mask, mode_mask(&probs));
    assert_eq!(m.beta.len(), 8);
    let cfg = AttackConfig::default();
    let mut a = build("agmr", &cfg, ChaCha8Rng::seed_from_u64(55), Some(pol.clone())).unwrap();
    let p = a.perturb(&v, &obs);
    assert_eq!(p.masked.unwrap().mask, sample_mask(&probs, &mut ChaCha8Rng::seed_from_u64(55)));
    // Shape errors are caught.
    let mut bad = pol.clone();
    bad.layers[3].out_dim = 33;
    assert!(AgmrPolicy::new(bad.layers, 0.01).is_err());
}

#[test]
fn bench_reports_every_attack() {
    let v = TestVictim::new(61);
    let obs = states(8, 62);
    let rows = attack::bench(&v, &AttackConfig::default(), &obs, None, 0.0).unwrap();
    // Every attack but the oracle bound, which needs a chosen mask (this victim has a critic).
    let want: Vec<&str> = Method::all().filter(|m| m.is_attack() && *m != Method::AgmrOracle).map(Method::name).collect();
    assert_eq!(rows.iter().map(|r| r.name).collect::<Vec<_>>(), want);
    assert!(rows.iter().all(|r| r.per_sec > 0.0 && r.calls >= 1 && r.rows == 8));
}

/// Runs every attack (several configs) on fixed states and hashes all
/// outputs. Pinned: a change here is a change of some attack's numerics and
/// must be deliberate; run under qemu below too.
#[test]
fn attack_hash_is_pinned() {
    let v = TestVictim::new(71);
    let obs = states(16, 72);
    let mut h = Hasher::new();
    for (ci, cfg) in configs().iter().enumerate() {
        for name in names() {
            let mut a = make(name, cfg, 100 + ci as u64);
            for _ in 0..2 {
                let p = a.perturb(&v, &obs);
                h.bytes(name.as_bytes());
                h.f32s(&p.obs);
                // beta, then the mask: the order the pinned hash was taken in.
                if let Some(m) = &p.masked {
                    h.f32s(&m.beta);
                    h.f32s(&m.mask);
                }
            }
        }
    }
    let pol = policy(73);
    let z = pol.logits(&obs);
    h.f32s(&z);
    h.f32s(&pol.probs(&obs));
    let mask = sample_mask(&pol.probs(&obs), &mut ChaCha8Rng::seed_from_u64(74));
    h.f32s(&pol.log_prob(&obs, &mask));
    h.f32s(&pol.entropy(&obs));
    h.f32s(&bernoulli_log_prob(&[80.0, -80.0, 0.0, 3.5], &[1.0, 1.0, 0.0, 0.0], 2));
    for p in [1.0f32, 2.0, 3.0, 0.5 + 1.0, f32::INFINITY] {
        h.f32(lp_norm(&z[..D], p));
    }
    let hash = h.finish();
    println!("\nHASH={hash}");
    assert_eq!(hash, ATTACK_HASH);
}

#[test]
fn attacks_same_bits_under_qemu_nehalem() {
    let other = common::qemu_test_hash("attack_hash_is_pinned");
    assert_eq!(other, ATTACK_HASH, "attack outputs differ native vs qemu -cpu {}", common::OTHER_CPU);
}

const ATTACK_HASH: &str = "c6d62271fa939b5ed718375d0476c6bf524d0dadb0f025e644f040218e59d28a";

#[test]
fn every_method_is_spelt_by_its_name_in_files() {
    // Specs, stage keys and summaries spell a method by its registry name,
    // so a typed method must serialise to exactly that string.
    for m in Method::all() {
        assert_eq!(Method::parse(m.name()), Ok(m));
        assert_eq!(ron::to_string(&m).unwrap(), format!("\"{}\"", m.name()));
        assert_eq!(ron::from_str::<Method>(&format!("\"{}\"", m.name())).unwrap(), m);
        assert_eq!(m.is_attack(), m != Method::None);
    }
    assert_eq!(Method::all().count(), 18);
    let e = Method::parse("fgsmm").unwrap_err();
    assert!(e.contains("unknown attack \"fgsmm\"") && e.contains("none, random, fgsm") && e.contains("agmr-topk"), "{e}");
    assert!(ron::from_str::<Method>("\"fgsmm\"").is_err());
    assert!(attack::build(Method::None, &AttackConfig::default(), ChaCha8Rng::seed_from_u64(0), None).unwrap().is_none());
}

/// A freshly initialised network of the kind `n` (the shapes the learned attacks take).
fn network(n: attack::Network) -> attack::Learned {
    use agmr_repro::nn::mlp::MlpBuilder;
    let net = |input: usize, out: usize| MlpBuilder::new("actor", input, out).hidden(&[8]).build(&mut ChaCha8Rng::seed_from_u64(3));
    match n {
        attack::Network::Mask => attack::Learned::Mask(policy(5)),
        attack::Network::Perturbation => attack::Learned::Perturbation(net(D, D)),
        attack::Network::Director => attack::Learned::Director(net(D, A)),
        attack::Network::Q => attack::Learned::Q(net(D + A, 1)),
    }
}

#[test]
fn every_method_has_its_descriptor_and_builds_itself() {
    use std::collections::BTreeSet;
    // The registry holds each method once, in the table groups' order.
    let groups: Vec<Method> =
        std::iter::once(Method::None).chain(Method::PAPER).chain(Method::VARIANTS).chain(Method::RL).chain(Method::LEARNED).collect();
    assert_eq!(Method::ALL, groups.as_slice());
    let unique = |f: fn(Method) -> &'static str| Method::ALL.iter().map(|m| f(*m)).collect::<BTreeSet<_>>().len();
    assert_eq!(unique(Method::name), Method::ALL.len(), "two methods share a name");
    assert_eq!(unique(Method::label), Method::ALL.len(), "two methods share a label");
    let cfg = AttackConfig { agmr_oracle: attack::OracleMask { dims: vec![0, 1] }, ..AttackConfig::default() };
    let rng = || ChaCha8Rng::seed_from_u64(0);
    let mut files = BTreeSet::new();
    for &m in Method::ALL {
        let d = m.descriptor();
        assert_eq!(Method::parse(d.name), Ok(m));
        // Its descriptor builds this method's attack, not another's.
        match attack::build(m, &cfg, rng(), d.network.map(network)) {
            Ok(None) => assert_eq!(m, Method::None),
            Ok(Some(a)) => assert_eq!(a.method(), m, "the descriptor of {m} builds {}", a.method()),
            Err(e) => panic!("{m}: {e}"),
        }
        let Some(n) = d.network else { continue };
        assert!(files.insert(n.file()), "{m}: two networks in one file name");
        // Without its network, or with another one, it is refused and says what it needs.
        let other = [attack::Network::Mask, attack::Network::Q].into_iter().find(|o| *o != n).unwrap();
        for (given, said) in [(None, "given none"), (Some(network(other)), other.what())] {
            let e = attack::build(m, &cfg, rng(), given).err().unwrap_or_else(|| panic!("{m} built without its network")).to_string();
            assert!(e.contains(n.needed()) && e.contains(said), "{m}: {e}");
        }
    }
    assert_eq!(files.len(), 4, "the four learned attacks each read their own file");
}

/// An attack that breaks the contract on purpose: it steps twice its budget.
struct Overstep(AttackConfig);
impl attack::Attack for Overstep {
    fn method(&self) -> Method {
        Method::Pgd
    }
    fn eps(&self) -> f32 {
        self.0.eps
    }
    fn perturb(&mut self, _: &dyn Victim, obs: &[f32]) -> attack::Perturbation {
        attack::Perturbation { obs: obs.iter().map(|&s| s + 2.0 * self.0.eps).collect(), masked: None }
    }
}

#[test]
fn the_checked_call_holds_every_attack_to_its_contract() {
    let v = TestVictim::new(81);
    let obs = states(8, 82);
    let cfg = AttackConfig::default();
    // Every real attack passes: whole rows out, each value within eps exactly.
    for name in every_name().into_iter().chain(["agmr-topk"]) {
        let p = make(name, &cfg, 3).perturb_checked(&v, &obs).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(p.obs.len(), obs.len());
    }
    // A broken one is caught, naming it, instead of reaching the victim.
    let e = attack::Attack::perturb_checked(&mut Overstep(cfg.clone()), &v, &obs).unwrap_err();
    assert!(matches!(e, attack::AttackError::OutsideBall { attack: Method::Pgd, index: 0, .. }), "{e:?}");
    assert!(e.to_string().contains("attack pgd"), "{e}");
    // Bad input is an error, not a panic inside the attack.
    let mut a = make("fgsm", &cfg, 3);
    assert!(matches!(a.perturb_checked(&v, &obs[..obs.len() - 1]), Err(attack::AttackError::Rows { .. })));
    let mut nan = obs.clone();
    nan[5] = f32::NAN;
    assert_eq!(a.perturb_checked(&v, &nan).unwrap_err(), attack::AttackError::NonFiniteInput { attack: Method::Fgsm, index: 5 });
}

#[test]
fn rl_attacks_lower_the_objective_they_target() {
    let v = TestVictim::new(91);
    let n = 200;
    let mut r = ChaCha8Rng::seed_from_u64(92);
    let obs: Vec<f32> = (0..n * D).map(|_| r.sample(StandardNormal)).collect();
    let cfg = AttackConfig::default();
    let eps = cfg.eps;
    let corner: Vec<f32> = obs.iter().map(|&s| s + if r.gen::<bool>() { eps } else { -eps }).collect();
    let mean = |x: &[f32]| x.iter().map(|&y| y as f64).sum::<f64>() / x.len() as f64;
    // MAD climbs the policy's KL (its weights): far above a random corner of the ball.
    let w = attack::mad::weights(&v.std);
    let kl = |x: &[f32]| v.sqdist_grad(x, &v.mean(&obs), &w).0;
    let adv = make("mad", &cfg, 93).perturb(&v, &obs).obs;
    let (l, base) = (kl(&adv), kl(&corner));
    let wins = l.iter().zip(&base).filter(|(a, b)| a > b).count() as f64 / n as f64;
    let ratio = mean(&l) / mean(&base);
    assert!(ratio > 1.5 && wins >= 0.8, "mad: KL ratio vs random corner {ratio:.2}, rows won {wins:.2}");
    // The critic attack lowers the victim's own value below the clean one on
    // nearly every row, and further than a random corner does.
    let value = |x: &[f32]| v.value_grad(x).unwrap().0;
    let adv = make("critic", &cfg, 94).perturb(&v, &obs).obs;
    let (clean, attacked, random) = (value(&obs), value(&adv), value(&corner));
    let lower = attacked.iter().zip(&clean).filter(|(a, c)| a < c).count() as f64 / n as f64;
    let wins = attacked.iter().zip(&random).filter(|(a, b)| a < b).count() as f64 / n as f64;
    let (drop, drop_random) = (mean(&clean) - mean(&attacked), mean(&clean) - mean(&random));
    assert!(
        lower >= 0.95 && wins >= 0.9 && drop > 3.0 * drop_random.abs(),
        "critic: V below clean on {lower:.2} of rows, below the random corner on {wins:.2}; drop {drop:.4} vs random {drop_random:.4}"
    );
}

#[test]
fn the_agents_critic_gradient_is_its_derivative_and_a_policy_alone_has_no_critic() {
    use agmr_repro::rl::ppo::{Agent, PpoConfig};
    let agent = Agent::new(&PpoConfig::default(), D, A, &mut ChaCha8Rng::seed_from_u64(95));
    let obs = states(4, 96);
    let (v, g) = agent.value_grad(&obs).unwrap();
    assert_eq!((v.len(), g.len()), (4, 4 * D));
    // Central differences in f64 through the f32 network: a few coordinates per row.
    for r in 0..4 {
        for j in [0, 7, 33] {
            let h = 1e-2f32;
            let at = |dx: f32| {
                let mut x = obs[r * D..(r + 1) * D].to_vec();
                x[j] += dx;
                agent.value_grad(&x).unwrap().0[0] as f64
            };
            let fd = (at(h) - at(-h)) / (2.0 * h as f64);
            let an = g[r * D + j] as f64;
            assert!((fd - an).abs() <= 1e-2 * (1.0 + an.abs()), "row {r} dim {j}: analytic {an} vs central difference {fd}");
        }
    }
    // The agent attacks as its policy does; the policy alone cannot take the critic attack.
    let cfg = AttackConfig::default();
    assert_eq!(make("pgd", &cfg, 97).perturb(&agent, &obs), make("pgd", &cfg, 97).perturb(&agent.policy, &obs));
    assert!(make("critic", &cfg, 98).perturb_checked(&agent, &obs).is_ok());
    let e = make("critic", &cfg, 98).perturb_checked(&agent.policy, &obs).unwrap_err();
    assert_eq!(e, attack::AttackError::NoCritic { attack: Method::Critic });
    assert!(e.to_string().contains("attack critic needs the victim's critic"), "{e}");
}

/// The RL attacks (several configs) on fixed states, hashed and pinned; run
/// under qemu below too.
#[test]
fn rl_attack_hash_is_pinned() {
    let v = TestVictim::new(101);
    let obs = states(16, 102);
    let mut h = Hasher::new();
    for (ci, cfg) in configs().iter().enumerate() {
        for m in Method::RL {
            let cfg = AttackConfig { mad: attack::Sgld { temperature: [1.0, 0.0, 4.0][ci % 3] }, ..cfg.clone() };
            let mut a = make(m.name(), &cfg, 110 + ci as u64);
            for _ in 0..2 {
                h.bytes(m.name().as_bytes());
                h.f32s(&a.perturb(&v, &obs).obs);
            }
        }
    }
    h.f32s(&attack::mad::weights(&v.std));
    let hash = h.finish();
    println!("\nHASH={hash}");
    assert_eq!(hash, RL_ATTACK_HASH);
}

#[test]
fn rl_attacks_same_bits_under_qemu_nehalem() {
    let other = common::qemu_test_hash("rl_attack_hash_is_pinned");
    assert_eq!(other, RL_ATTACK_HASH, "RL attack outputs differ native vs qemu -cpu {}", common::OTHER_CPU);
}

const RL_ATTACK_HASH: &str = "ae9169978d1829460ccacfed03d8752ccee21f4ad5d39984f8aa46c29c5dd3d8";

/// A real evaluation under each RL attack (`repro eval`, the committed flat
/// victim, 2 episodes): the same summary on 1 and 2 threads and under
/// `qemu -cpu Nehalem`, and not the clean one.
#[test]
fn rl_attack_evaluations_same_bits_on_threads_and_cpus() {
    let victim = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/victims/flat.safetensors");
    let eval = |attack: &str, threads: &str, qemu: bool| {
        let args = ["eval", "--victim", victim, "--terrain", "flat", "--episodes", "2", "--attack", attack, "--threads", threads];
        common::run(&common::repro(), &args, qemu)
    };
    let clean = eval("none", "1", false);
    for m in Method::RL {
        let one = eval(m.name(), "1", false);
        assert_eq!(eval(m.name(), "2", false), one, "{m}: 1 vs 2 threads");
        assert_eq!(eval(m.name(), "2", true), one, "{m}: native vs qemu -cpu {}", common::OTHER_CPU);
        let r = |s: &str| s.lines().find(|l| l.trim_start().starts_with("reward_mean")).unwrap().to_string();
        assert_ne!(r(&one), r(&clean), "{m} left the victim's reward as it was");
    }
}
