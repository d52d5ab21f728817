//! PA-AD: a learned director in the victim's action space and a gradient
//! actor that realises its direction in the eps-ball.
//!
//! Paper: Sun et al., "Who Is the Strongest Enemy? Towards Optimal and
//! Efficient Evasion Attacks in Deep RL", ICLR 2022 (arXiv:2106.05087),
//! its continuous-action form. Distance measure: L-inf.
//!
//! The director is a policy trained by PPO on the negated victim reward with
//! the victim frozen (`src/train/sarl.rs` with a PA-AD actor, behind `repro
//! train-paad` and the TrainPaad stage); its ACTION `d` is a direction in
//! the victim's action space (12 values). The actor finds the state in the
//! ball whose mean action moves the most along `d`:
//! `max_{s'} cos(mu(s') - mu(s), d) + |mu(s') - mu(s)|_2` (the published
//! code's objective for continuous actions, its norm weight 1), by
//! sign-gradient ascent from `s` (no random start, as its default). At
//! evaluation the director is deterministic (its Gaussian mean), as SA-RL's.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `steps` (10) and
//! `alpha_frac` (0.25, so the step is eps/4, as our PGD's): the actor's
//! iterations and step, the same in training (the file's settings) and
//! evaluation (the spec's). Nothing is drawn.
//!
//! Adaptation choices:
//! - the cosine is PyTorch's `CosineSimilarity` (each norm clamped at 1e-8),
//!   so its gradient at `s' = s` is `J^T d / (1e-8 |d|)`: the first step
//!   moves along `sign(J^T d)`; the norm's gradient at 0 is 0, as in PyTorch;
//! - the director sees the victim-normalised observation, as the victim
//!   does ([`Victim::features`] under `eps_units: Raw`);
//! - sums run per row in index order in f32; `sqrt` is IEEE-exact.

use super::{rows, sign_step, Attack, AttackConfig, AttackError, Method, Perturbation, Victim};
use crate::nn::mlp::Mlp;

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "paad", label: "PA-AD", network: Some(super::Network::Director), critic: false, build: Some(build) };

fn build(
    cfg: &super::AttackConfig,
    _rng: rand_chacha::ChaCha8Rng,
    learned: Option<super::Learned>,
) -> Result<Box<dyn Attack>, super::AttackError> {
    match learned {
        Some(super::Learned::Director(net)) => Ok(Box::new(Paad::new(Params::of(cfg), net)?)),
        other => Err(super::registry::no_network(super::Method::Paad, other)),
    }
}

/// PyTorch's `CosineSimilarity` default: the floor of each norm.
const NORM_FLOOR: f32 = 1e-8;

/// Paad's arguments (from [`AttackConfig`], by [`Params::of`]).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Params {
    /// L-inf budget of the actor (`eps`).
    pub(crate) eps: f32,
    /// The actor's step size (`alpha_frac * eps`).
    pub(crate) alpha: f32,
    /// The actor's iterations (`steps`).
    pub(crate) steps: usize,
}

impl Params {
    /// The settings of `c` this attack reads.
    pub(crate) fn of(c: &AttackConfig) -> Self {
        Params { eps: c.eps, alpha: c.alpha(), steps: c.steps }
    }
}

/// The PA-AD attack around a trained director network.
pub(crate) struct Paad {
    p: Params,
    net: Mlp,
}

impl Paad {
    /// `net` maps a victim-normalised observation to a direction in the victim's action space.
    pub(crate) fn new(p: Params, net: Mlp) -> Result<Self, AttackError> {
        Ok(Paad { p, net })
    }
}

/// The actor: `steps` sign-gradient steps of `alpha` from `s` on
/// `cos(mu(s') - mu(s), d) + |mu(s') - mu(s)|` per row, each projected onto
/// the ball of `eps` around `s`; `dir` holds one direction of
/// `victim.act_dim()` values per row. Training and evaluation share it.
pub fn realise(victim: &dyn Victim, s: &[f32], dir: &[f32], eps: f32, alpha: f32, steps: usize) -> Vec<f32> {
    let a = victim.act_dim();
    assert_eq!(dir.len(), s.len() / victim.obs_dim() * a, "one direction of {a} values per row");
    let clean = victim.mean(s);
    let mut adv = s.to_vec();
    for _ in 0..steps {
        let mu = victim.mean(&adv);
        let mut g = vec![0.0f32; mu.len()];
        for ((x0, m), (d, g)) in clean.chunks(a).zip(mu.chunks(a)).zip(dir.chunks(a).zip(g.chunks_mut(a))) {
            objective_grad(&diff(m, x0), d, g);
        }
        let grad = victim.mean_vjp(&adv, &g);
        sign_step(s, &mut adv, &grad, alpha, eps);
    }
    adv
}

fn diff(a: &[f32], b: &[f32]) -> Vec<f32> {
    a.iter().zip(b).map(|(&x, &y)| x - y).collect()
}

fn dot(x: &[f32], y: &[f32]) -> f32 {
    x.iter().zip(y).fold(0.0f32, |acc, (&u, &v)| acc + u * v)
}

fn norm(x: &[f32]) -> f32 {
    dot(x, x).sqrt()
}

/// `g` = the gradient of `cos(x, d) + |x|` with respect to `x`.
fn objective_grad(x: &[f32], d: &[f32], g: &mut [f32]) {
    let (nx, nd) = (norm(x), norm(d).max(NORM_FLOOR));
    let den = nx.max(NORM_FLOOR) * nd;
    let cos = dot(x, d) / den;
    for j in 0..x.len() {
        // d cos / dx: the clamped norm is a constant below the floor.
        let mut v = d[j] / den;
        if nx > NORM_FLOOR {
            v = v - cos * x[j] / (nx * nx);
        }
        if nx > 0.0 {
            v = v + x[j] / nx;
        }
        g[j] = v;
    }
}

/// The PA-AD objective of one row, `cos(x, d) + |x|` (what the actor climbs).
pub fn objective(x: &[f32], d: &[f32]) -> f32 {
    dot(x, d) / (norm(x).max(NORM_FLOOR) * norm(d).max(NORM_FLOOR)) + norm(x)
}

impl Attack for Paad {
    fn method(&self) -> Method {
        Method::Paad
    }
    fn eps(&self) -> f32 {
        self.p.eps
    }

    fn fits(&self, victim: &dyn Victim) -> Result<(), AttackError> {
        let (i, o) = (self.net.input_dim(), self.net.output_dim());
        if (i, o) == (victim.obs_dim(), victim.act_dim()) {
            return Ok(());
        }
        let what = format!(
            "its director maps {i} observation values to {o} action values, the victim's are {} and {}",
            victim.obs_dim(),
            victim.act_dim()
        );
        Err(AttackError::Network { attack: Method::Paad, what })
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        let n = rows(victim, obs);
        assert_eq!(self.net.input_dim(), victim.obs_dim(), "the PA-AD director's width is not the victim's observation width");
        assert_eq!(self.net.output_dim(), victim.act_dim(), "the PA-AD director's output is not the victim's action width");
        let dir = self.net.infer(&victim.features(obs), n);
        Perturbation::plain(realise(victim, obs, &dir, self.p.eps, self.p.alpha, self.p.steps))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The actor climbs the right function: its gradient is the objective's,
    /// by central differences in f64 around points away from x = 0, and at
    /// x = 0 it points along d.
    #[test]
    fn objective_gradient_matches_central_differences() {
        let d = [0.3f32, -1.2, 0.7, 0.05];
        for x in [[0.2f32, 0.1, -0.4, 0.9], [-1.5, 2.0, 0.3, -0.2], [1e-3, -2e-3, 5e-4, 0.0]] {
            let mut g = [0.0f32; 4];
            objective_grad(&x, &d, &mut g);
            for j in 0..4 {
                let h = 1e-3f32 * x.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                let (mut up, mut down) = (x, x);
                up[j] += h;
                down[j] -= h;
                let fd = (objective(&up, &d) as f64 - objective(&down, &d) as f64) / (2.0 * h as f64);
                assert!((fd - g[j] as f64).abs() <= 2e-2 * (1.0 + fd.abs()), "x {x:?}, j {j}: {} vs {fd}", g[j]);
            }
        }
        let mut g = [0.0f32; 4];
        objective_grad(&[0.0; 4], &d, &mut g);
        for j in 0..4 {
            assert_eq!(g[j].signum(), d[j].signum());
        }
    }
}
