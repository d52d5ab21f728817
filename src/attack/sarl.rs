//! SA-RL: the learned "optimal" attack of the state-adversarial MDP.
//!
//! Paper: Zhang et al., "Robust Reinforcement Learning on State Observations
//! with Learned Optimal Adversary", ICLR 2021 (arXiv:2101.08452), the attack
//! that ATLA trains against and evaluates with. Distance measure: L-inf.
//!
//! The adversary is a policy whose ACTION is the perturbation: a network
//! `f` (observation -> one value per observation dimension) trained by PPO on
//! the negated victim reward with the victim frozen (`src/train/sarl.rs`, behind
//! `repro train-sarl` and the TrainSarl stage). At evaluation it is
//! deterministic, as ATLA's evaluation is: `s' = s + eps * hardtanh(f(s))`,
//! hardtanh(x) = clamp(x, -1, 1).
//!
//! Arguments (from [`AttackConfig`](super::AttackConfig)): `eps` (0.125), the budget of the
//! evaluation (it may differ from the budget the network was trained at, as
//! an eps sweep asks; the trained budget is in the network's file). No other
//! argument is used, and nothing is drawn.
//!
//! Adaptation choices:
//! - the network sees the victim-normalised observation, as the victim does
//!   (and as it did in training); with `eps_units: Raw` it still sees that,
//!   [`Victim::features`], and its direction is applied in the budget's units;
//! - the sum `s + eps * d` is projected ([`project`]), so `adv - s` is in
//!   `[-eps, eps]` exactly in f32;
//! - the network is the Gaussian mean of the trained policy; its learned std
//!   is not used at evaluation.

use super::{project, rows, Attack, AttackError, Method, Perturbation, Victim};
use crate::nn::mlp::Mlp;

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "sarl", label: "SA-RL", network: Some(super::Network::Perturbation), critic: false, build: Some(build) };

fn build(
    cfg: &super::AttackConfig,
    _rng: rand_chacha::ChaCha8Rng,
    learned: Option<super::Learned>,
) -> Result<Box<dyn Attack>, super::AttackError> {
    match learned {
        Some(super::Learned::Perturbation(net)) => Ok(Box::new(Sarl::new(super::Budget::of(cfg), net)?)),
        other => Err(super::registry::no_network(super::Method::Sarl, other)),
    }
}

/// SA-RL takes only its budget: the network's output is scaled to it.
pub(crate) type Params = super::Budget;

/// The SA-RL attack around a trained perturbation network.
pub(crate) struct Sarl {
    p: Params,
    net: Mlp,
}

impl Sarl {
    /// `net` maps a victim-normalised observation to the pre-squash perturbation.
    pub(crate) fn new(p: Params, net: Mlp) -> Result<Self, AttackError> {
        if net.input_dim() != net.output_dim() {
            return Err(AttackError::BadNetwork(format!(
                "{}: an SA-RL perturbation network maps {} observation values to {}, not to as many",
                net.name,
                net.input_dim(),
                net.output_dim()
            )));
        }
        Ok(Sarl { p, net })
    }
}

/// `s + eps * hardtanh(out)`, projected onto the ball: the SA-RL
/// perturbation of training and evaluation alike.
pub(crate) fn apply(s: &[f32], out: &[f32], eps: f32) -> Vec<f32> {
    s.iter().zip(out).map(|(&x, &u)| project(x, x + eps * u.clamp(-1.0, 1.0), eps)).collect()
}

impl Attack for Sarl {
    fn method(&self) -> Method {
        Method::Sarl
    }
    fn eps(&self) -> f32 {
        self.p.eps
    }

    fn fits(&self, victim: &dyn Victim) -> Result<(), AttackError> {
        if self.net.input_dim() == victim.obs_dim() {
            return Ok(());
        }
        let what = format!("its network perturbs {} observation values, the victim has {}", self.net.input_dim(), victim.obs_dim());
        Err(AttackError::Network { attack: Method::Sarl, what })
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        let n = rows(victim, obs);
        assert_eq!(self.net.input_dim(), victim.obs_dim(), "the SA-RL network's width is not the victim's observation width");
        let out = self.net.infer(&victim.features(obs), n);
        Perturbation::plain(apply(obs, &out, self.p.eps))
    }
}
