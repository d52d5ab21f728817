//! Critic attack: PGD descent on the victim's own value function.
//!
//! Paper: Pattanaik et al., "Robust Deep Reinforcement Learning with
//! Adversarial Attacks", AAMAS 2018 (arXiv:1712.03632), in the form SA-PPO's
//! evaluation suite runs it on PPO victims (Zhang et al., NeurIPS 2020,
//! arXiv:2003.08938, attack "critic"). Distance measure: L-inf.
//!
//! Objective: minimise `V(s')`, the victim's critic at the perturbed state:
//! the state the victim itself rates worst nearby. Unlike the action-distance
//! losses of the baselines this loss is not even in the perturbation, so the
//! attack has a direction.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `steps` (10). The step
//! is `eps / steps` (SA-PPO's "auto" step); `alpha_frac` is not used.
//!
//! Update: `adv_0 = Proj(s + U(-step, step))` (SA-PPO's random start); for
//! each step `adv <- Proj(adv - step * sign(grad V(adv)))`.
//!
//! Adaptation choices:
//! - Pattanaik et al. attacked DQN/DDPG through Q and a line search along
//!   one gradient; SA-PPO's iterative form on V is the one published for PPO
//!   victims, and so the one taken here;
//! - the critic sees the victim's normalised observation, as in training;
//!   with `eps_units: Raw` the gradient passes through the normaliser
//!   ([`super::units::RawView`]);
//! - sign(0) = 0; no [0, 1] clamp;
//! - needs a victim with a critic ([`Victim::has_critic`]); the checked call
//!   refuses one without;
//! - draw order: n * obs_dim uniforms ([`super::uniform_sym`]), row-major,
//!   nothing after.

use super::{project, rows, sign_step, uniform_sym, Attack, AttackConfig, Method, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "critic", label: "Critic", network: None, critic: true, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    Ok(Box::new(Critic::new(Params::of(cfg), rng)))
}

/// Critic's arguments (from [`AttackConfig`], by [`Params::of`]).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Params {
    /// L-inf budget (`eps`).
    pub(crate) eps: f32,
    /// Iterations, each a step of eps / steps (`steps`).
    pub(crate) steps: usize,
}

impl Params {
    /// The settings of `c` this attack reads.
    pub(crate) fn of(c: &AttackConfig) -> Self {
        Params { eps: c.eps, steps: c.steps }
    }
}

/// Value-descent attack on the victim's critic.
pub(crate) struct Critic {
    p: Params,
    rng: ChaCha8Rng,
}

impl Critic {
    /// The attack with settings `p` (from a config [`super::build`] validated),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng) -> Self {
        Critic { p, rng }
    }
}

impl Attack for Critic {
    fn method(&self) -> Method {
        Method::Critic
    }
    fn eps(&self) -> f32 {
        self.p.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        rows(victim, obs);
        let eps = self.p.eps;
        let step = eps / self.p.steps as f32;
        let mut adv: Vec<f32> = obs.iter().map(|&s| project(s, s + uniform_sym(&mut self.rng, step), eps)).collect();
        for _ in 0..self.p.steps {
            let (_, g) =
                victim.value_grad(&adv).expect("the critic attack needs a victim with a critic (perturb_checked refuses one without)");
            sign_step(obs, &mut adv, &g, -step, eps);
        }
        Perturbation::plain(adv)
    }
}
