//! Robust Sarsa attack: PGD descent on a learned Q function of the victim.
//!
//! Paper: Zhang et al., "Robust Deep Reinforcement Learning against
//! Adversarial Perturbations on State Observations", NeurIPS 2020
//! (arXiv:2003.08938), the "RS" attack of its evaluation suite. Distance
//! measure: L-inf.
//!
//! Q(s, a) is the victim's return after action `a` at `s`, fitted by Sarsa
//! TD on the frozen victim's own rollouts with a term that keeps it smooth
//! in `a` (`src/train/sarsa.rs`, behind `repro train-sarsa` and the TrainSarsa
//! stage). The attack looks for the state in the ball whose action is worth
//! least at the TRUE state: `min_{s'} Q(s, mu(s'))`. Unlike the critic attack
//! it rates the action the victim will take, not the perturbed state.
//!
//! Arguments (from [`AttackConfig`](super::AttackConfig)): `eps` (0.125), `steps` (10). The step
//! is `eps / steps` (SA-PPO's); `alpha_frac` is not used.
//!
//! Update: `adv_0 = Proj(s + U(-step, step))` (SA-PPO's random start); for
//! each step `adv <- Proj(adv - step * sign(d Q(s, mu(adv)) / d adv))`, the
//! gradient `J_mu(adv)^T dQ/da` ([`Victim::mean_vjp`]).
//!
//! Adaptation choices:
//! - Q sees the victim-normalised observation and the victim's action, as
//!   in its training ([`Victim::features`] under `eps_units: Raw`);
//! - sign(0) = 0; no [0, 1] clamp; SA-PPO's "sarsa+action" mix with the
//!   action distance is not taken (its default weight is 0);
//! - draw order: n * obs_dim uniforms ([`super::uniform_sym`]), row-major,
//!   nothing after.

use super::{project, rows, sign_step, uniform_sym, Attack, AttackError, Method, Perturbation, Victim};
use crate::nn::mlp::Mlp;
use rand_chacha::ChaCha8Rng;

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "sarsa", label: "Robust Sarsa", network: Some(super::Network::Q), critic: false, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, learned: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    match learned {
        Some(super::Learned::Q(q)) => Ok(Box::new(Sarsa::new(super::critic::Params::of(cfg), rng, q))),
        other => Err(super::registry::no_network(super::Method::Sarsa, other)),
    }
}

/// The robust Sarsa attack's arguments are the critic attack's: the same
/// descent of eps / steps per step, on Q instead of V.
pub(crate) type Params = super::critic::Params;

/// The robust Sarsa attack around a trained Q network.
pub(crate) struct Sarsa {
    p: Params,
    q: Mlp,
    rng: ChaCha8Rng,
}

impl Sarsa {
    /// `q` maps a victim-normalised observation and an action to one value.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng, q: Mlp) -> Self {
        Sarsa { p, q, rng }
    }
}

/// Q's input rows: each row of `s` (`od` values) followed by its row of `a`
/// (`ad`); training and the attack share it.
pub fn q_input(s: &[f32], a: &[f32], od: usize, ad: usize) -> Vec<f32> {
    let mut x = Vec::with_capacity(s.len() + a.len());
    for (r, q) in s.chunks(od).zip(a.chunks(ad)) {
        x.extend_from_slice(r);
        x.extend_from_slice(q);
    }
    x
}

impl Attack for Sarsa {
    fn method(&self) -> Method {
        Method::Sarsa
    }
    fn eps(&self) -> f32 {
        self.p.eps
    }

    fn fits(&self, victim: &dyn Victim) -> Result<(), AttackError> {
        let (od, ad) = (victim.obs_dim(), victim.act_dim());
        if self.q.input_dim() == od + ad && self.q.output_dim() == 1 {
            return Ok(());
        }
        let what = format!(
            "its Q takes {} values to {}, the victim's state and action are {od} + {ad} values",
            self.q.input_dim(),
            self.q.output_dim()
        );
        Err(AttackError::Network { attack: Method::Sarsa, what })
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        let n = rows(victim, obs);
        let (od, ad) = (victim.obs_dim(), victim.act_dim());
        assert_eq!(self.q.input_dim(), od + ad, "the robust Sarsa Q's width is not the victim's state and action");
        let eps = self.p.eps;
        let step = eps / self.p.steps as f32;
        let s = victim.features(obs);
        let mut adv: Vec<f32> = obs.iter().map(|&x| project(x, x + uniform_sym(&mut self.rng, step), eps)).collect();
        let ones = vec![1.0f32; n];
        for _ in 0..self.p.steps {
            let g = self.q.input_grad(&q_input(&s, &victim.mean(&adv), od, ad), n, &ones);
            let dq_da: Vec<f32> = g.chunks(od + ad).flat_map(|r| r[od..].iter().copied()).collect();
            let grad = victim.mean_vjp(&adv, &dq_da);
            sign_step(obs, &mut adv, &grad, -step, eps);
        }
        Perturbation::plain(adv)
    }
}
