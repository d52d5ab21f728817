//! The registry of attack methods: one [`Descriptor`] per [`Method`], each
//! defined in its attack's own file, and one line per method below.
//!
//! Adding an attack is its file (the attack, its `Params::of`, and its
//! `DESCRIPTOR`: name, label, the trained network it runs, how it is built)
//! plus one line of `registry!`'s list. The macro makes the [`Method`]
//! enum from that list, so a method without a descriptor does not compile;
//! `tests/attack.rs` checks that names are unique, that each names its own
//! method back, and that each learned method says which file holds its network.

use super::{Attack, AttackConfig, AttackError, Learned};
use rand_chacha::ChaCha8Rng;

/// What the rest of the program knows of one attack method.
#[derive(Debug)]
pub struct Descriptor {
    /// The registry name: specs, stage names, seed streams, files.
    pub name: &'static str,
    /// The name in tables and figures.
    pub label: &'static str,
    /// The network trained against the victim that it runs (None: it needs none).
    pub network: Option<Network>,
    /// Whether it needs the victim's critic ([`super::Victim::value_grad`]).
    pub critic: bool,
    /// Builds the attack from the settings, its random stream and its trained
    /// network (None only for "none", which perturbs nothing).
    pub(crate) build: Option<Build>,
}

/// How a [`Descriptor`] builds its attack.
pub(crate) type Build = fn(&AttackConfig, ChaCha8Rng, Option<Learned>) -> Result<Box<dyn Attack>, AttackError>;

/// A network trained against the victim that a learned attack runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Network {
    /// AGMR's mask network (`repro train-adversary`).
    Mask,
    /// SA-RL's perturbation network (`repro train-sarl`).
    Perturbation,
    /// PA-AD's director network (`repro train-paad`).
    Director,
    /// Robust Sarsa's Q network (`repro train-sarsa`).
    Q,
}

impl Network {
    /// The network in an error's words ("given an SA-RL perturbation network").
    pub fn what(self) -> &'static str {
        match self {
            Network::Mask => "an AGMR mask network",
            Network::Perturbation => "an SA-RL perturbation network",
            Network::Director => "a PA-AD director network",
            Network::Q => "a robust Sarsa Q network",
        }
    }

    /// What an attack that lacks it needs, and where that comes from.
    pub fn needed(self) -> &'static str {
        match self {
            Network::Mask => "a trained mask network (an adversary file of repro train-adversary)",
            Network::Perturbation => "a trained perturbation network (an SA-RL file of repro train-sarl)",
            Network::Director => "a trained director network (a PA-AD file of repro train-paad)",
            Network::Q => "a trained Q network (a robust Sarsa file of repro train-sarsa)",
        }
    }

    /// The file its training stage writes it to, in the stage's folder.
    pub const fn file(self) -> &'static str {
        match self {
            Network::Mask => "adversary.safetensors",
            Network::Perturbation => "sarl.safetensors",
            Network::Director => "paad.safetensors",
            Network::Q => "sarsa.safetensors",
        }
    }
}

/// The "none" method: the clean victim, nothing built.
const NONE: Descriptor = Descriptor { name: "none", label: "No attack", network: None, critic: false, build: None };

/// Makes [`Method`] from the list of (doc, variant, descriptor): the enum,
/// [`Method::ALL`] in list order, and [`Method::descriptor`].
macro_rules! registry {
    ($($(#[$doc:meta])* $variant:ident => $descriptor:expr,)*) => {
        /// What an evaluation does to the victim's observations: no attack,
        /// or one attack. Specs, stage names, seeds and files spell each by
        /// its [`Method::name`] ("none", "fgsm", ...).
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub enum Method {
            $($(#[$doc])* $variant,)*
        }

        impl Method {
            /// Every method, in the registry's order.
            pub const ALL: &'static [Method] = &[$(Method::$variant,)*];

            /// Its entry in the registry.
            pub fn descriptor(self) -> &'static Descriptor {
                match self {
                    $(Method::$variant => &$descriptor,)*
                }
            }
        }
    };
}

registry! {
    /// The clean victim.
    None => NONE,
    /// Uniform noise in the L-inf ball (the paper's naive baseline).
    Random => super::random::DESCRIPTOR,
    /// FGSM: one signed-gradient step of size eps (Goodfellow et al. 2015).
    Fgsm => super::fgsm::DESCRIPTOR,
    /// DI2-FGSM: iterative FGSM on randomly transformed inputs (Xie et al. 2019).
    Di2fgsm => super::di2fgsm::DESCRIPTOR,
    /// MI-FGSM: iterative FGSM with momentum (Dong et al. 2018).
    Mifgsm => super::mifgsm::DESCRIPTOR,
    /// NI-FGSM: MI-FGSM with a Nesterov look-ahead gradient (Lin et al. 2020).
    Nifgsm => super::nifgsm::DESCRIPTOR,
    /// R+FGSM: a random signed step, then signed-gradient steps (Tramer et al. 2018).
    Rfgsm => super::rfgsm::DESCRIPTOR,
    /// PGD: random start, signed-gradient steps, projection (Madry et al. 2018).
    Pgd => super::pgd::DESCRIPTOR,
    /// TPGD: PGD on the KL between the perturbed and the clean policy (TRADES, Zhang et al. 2019).
    Tpgd => super::tpgd::DESCRIPTOR,
    /// EOT-PGD: PGD with the gradient summed over stochastic passes (Liu et al. 2019).
    Eotpgd => super::eotpgd::DESCRIPTOR,
    /// AGMR with its trained mask network.
    Agmr => super::agmr::DESCRIPTOR,
    /// AGMR with a fixed oracle mask (`attack.agmr_oracle.dims`), no training.
    AgmrOracle => super::agmr_fixed::ORACLE,
    /// AGMR with the top-k gradient dimensions of each state as its mask, no training.
    AgmrTopk => super::agmr_fixed::TOPK,
    /// SA-PPO's maximal action difference (KL) attack.
    Mad => super::mad::DESCRIPTOR,
    /// Descent on the victim's own critic (Pattanaik et al.; SA-PPO's form).
    Critic => super::critic::DESCRIPTOR,
    /// SA-RL's learned perturbation network (Zhang et al. 2021, ATLA's optimal attack).
    Sarl => super::sarl::DESCRIPTOR,
    /// PA-AD's learned director in the victim's action space and its gradient actor (Sun et al. 2022).
    Paad => super::paad::DESCRIPTOR,
    /// PGD descent on a learned Q function of the victim (SA-PPO's robust Sarsa attack).
    Sarsa => super::sarsa::DESCRIPTOR,
}

/// The error of a learned attack built with `given` instead of its network.
pub(crate) fn no_network(attack: Method, given: Option<Learned>) -> AttackError {
    AttackError::NoNetwork { attack, given: given.map_or("none", |l| l.network().what()) }
}
