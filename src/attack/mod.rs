//! The attack suite: nine gradient/random baselines named after torchattacks,
//! AGMR and its two bounds, and the robust-RL literature's attacks on
//! continuous control (MAD, critic, the learned SA-RL, PA-AD and robust Sarsa), each a [`Method`], all behind one
//! [`Attack`] trait and one [`AttackConfig`].
//!
//! One file per attack, each opening with a doc comment that names the paper,
//! the distance measure, every argument with its default, and the adaptation
//! choices made for a continuous-control state vector (docs/choices.md, "The
//! attacks").
//!
//! Conventions shared by every attack:
//! - Observations are the victim's NORMALISED observations, `n * obs_dim`
//!   row-major; the budget `eps` is in those units. With `eps_units: Raw` (or
//!   `PerDim`) the evaluation hands the attack a [`units::RawView`] of the
//!   victim instead, whose observations are raw, so the same code attacks in
//!   the observation's own units.
//! - The ball is the L-inf ball of radius `eps` around the TRUE state `s`;
//!   there is no [0, 1] clamp (that is an image-only constraint). The
//!   projection ([`project`]) guarantees that the f32 difference
//!   `adv - s` lies in `[-eps, eps]` exactly, with no tolerance.
//! - The loss climbed is the squared distance between the perturbed and the
//!   clean mean action, `sum_j (mu_j(s') - mu_j(s))^2` (TPGD: the KL between
//!   the two Gaussians, i.e. weights `1 / (2 std_j^2)`); the reference action
//!   is the clean mean, a constant (not differentiated) like torchattacks'
//!   labels. With `reference: Sample` it is a sample of the victim's policy
//!   (`reference()`), whose n * act_dim normals every baseline draws first,
//!   before the draws its file lists.
//! - `sign(0) = 0` and `sign(NaN) = 0` (`sign`).
//! - Randomness comes only from the attack's own ChaCha8 stream, in the draw
//!   order its file documents: uniforms by `uniform01` (24 random bits),
//!   normals by rand_distr's `StandardNormal` as f32 (portable per
//!   docs/determinism.md).
//! - Per-row sums run in index order on one thread; no transcendental goes
//!   through std (only `libm`), so the bits do not depend on the CPU.
//!
//! Sums are written `acc = acc + x * y` on purpose: one rounded multiply, one
//! rounded add, in a visible order (hence the clippy allowances).

#![allow(clippy::assign_op_pattern, clippy::needless_range_loop)]

use crate::error::{ensure, ConfigError};
use rand::{Rng, RngCore};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

pub mod agmr;
pub(crate) mod agmr_fixed;
pub(crate) mod critic;
pub(crate) mod di2fgsm;
pub(crate) mod eotpgd;
pub(crate) mod fgsm;
pub mod mad;
pub(crate) mod mifgsm;
pub(crate) mod nifgsm;
pub mod paad;
pub(crate) mod pgd;
pub(crate) mod random;
pub mod registry;
pub(crate) mod rfgsm;
pub(crate) mod sarl;
pub mod sarsa;
pub(crate) mod tpgd;
pub mod units;
pub(crate) mod victim;
pub mod wire;

pub use agmr::{AgmrParams, AgmrPolicy, AgmrSettings, BetaRule, MaskLayer};
pub use agmr_fixed::{OracleMask, TopkMask};
pub use di2fgsm::Diversity;
pub use eotpgd::Expectation;
pub use mad::Sgld;
pub use mifgsm::Momentum;
pub use registry::{Descriptor, Method, Network};
pub use tpgd::Start;

/// White-box access to the victim policy, on NORMALISED observations (the
/// budget eps is in those units). Batched: obs is n*34 row-major, actions n*12.
pub trait Victim: Sync {
    /// Observation width per row.
    fn obs_dim(&self) -> usize; // 34
    /// Action width per row.
    fn act_dim(&self) -> usize; // 12
    /// Mean action mu(s) per row.
    fn mean(&self, obs: &[f32]) -> Vec<f32>;
    /// Action std (state-independent), act_dim values.
    fn std(&self) -> Vec<f32>;
    /// Per-row losses L_i = sum_j w_j (mu_j(s_i) - target_ij)^2 and the gradient
    /// dL_i/ds_i (n*34). With w = 1 this is the squared distance; with
    /// w_j = 1/(2 std_j^2) it is KL between two Gaussians of equal std.
    fn sqdist_grad(&self, obs: &[f32], target: &[f32], w: &[f32]) -> (Vec<f32>, Vec<f32>);
    /// The gradient of `sum_j g_ij mu_j(s_i)` with respect to each row `s_i`
    /// (n*34): the mean action's vector-Jacobian product, for losses other
    /// than a weighted squared distance (PA-AD's cosine).
    fn mean_vjp(&self, obs: &[f32], g: &[f32]) -> Vec<f32>;
    /// The observations as the victim's own networks take them (normalised);
    /// an attack working in other units ([`units::RawView`]) maps them here.
    fn features(&self, obs: &[f32]) -> Vec<f32> {
        obs.to_vec()
    }
    /// Whether [`Victim::value_grad`] answers (the victim's critic is known).
    fn has_critic(&self) -> bool {
        false
    }
    /// The victim's own critic `V(s_i)` per row and its gradient `dV/ds_i`
    /// (n*34); None without a critic.
    fn value_grad(&self, _obs: &[f32]) -> Option<(Vec<f32>, Vec<f32>)> {
        None
    }
}

/// One attack: a stateful object (it owns its random stream).
pub trait Attack: Send {
    /// Which attack this is.
    fn method(&self) -> Method;
    /// Its L-inf budget, in the units of the observations it perturbs.
    fn eps(&self) -> f32;
    /// s + eta for every row, |eta| <= eps elementwise (L-inf ball around the TRUE state; no `[0, 1]` clamp).
    /// Callers outside an attack's own tests use [`Attack::perturb_checked`].
    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation;

    /// The registry name.
    fn name(&self) -> &'static str {
        self.method().name()
    }

    /// Whether this attack can attack `victim`: a learned attack's network
    /// must take the victim's observation (and, for PA-AD, give its action)
    /// widths. [`Attack::perturb_checked`] asks before perturbing.
    fn fits(&self, _victim: &dyn Victim) -> Result<(), AttackError> {
        Ok(())
    }

    /// [`Attack::perturb`] with what every attack must hold checked around
    /// it, as torchattacks' `Attack.__call__` does for its attacks: whole
    /// rows of finite observations in; one finite value per input out, each
    /// within `eps` of its input exactly (f32 `adv - s` in `[-eps, eps]`),
    /// and a mask and beta, when given, of the right lengths.
    fn perturb_checked(&mut self, victim: &dyn Victim, obs: &[f32]) -> Result<Perturbation, AttackError> {
        let (attack, d, eps) = (self.method(), victim.obs_dim(), self.eps());
        if d == 0 || obs.is_empty() || !obs.len().is_multiple_of(d) {
            return Err(AttackError::Rows { attack, len: obs.len(), obs_dim: d });
        }
        if let Some(i) = obs.iter().position(|x| !x.is_finite()) {
            return Err(AttackError::NonFiniteInput { attack, index: i });
        }
        if attack.needs_critic() && !victim.has_critic() {
            return Err(AttackError::NoCritic { attack });
        }
        self.fits(victim)?;
        let p = self.perturb(victim, obs);
        if p.obs.len() != obs.len() {
            return Err(AttackError::Length { attack, got: p.obs.len(), want: obs.len() });
        }
        for (i, (&a, &s)) in p.obs.iter().zip(obs).enumerate() {
            let delta = a - s;
            // A NaN delta fails this test too.
            if delta.is_nan() || delta.abs() > eps {
                return Err(AttackError::OutsideBall { attack, index: i, delta, eps });
            }
        }
        if let Some(m) = &p.masked {
            if m.mask.len() != obs.len() {
                return Err(AttackError::Length { attack, got: m.mask.len(), want: obs.len() });
            }
            if m.beta.len() != obs.len() / d {
                return Err(AttackError::Length { attack, got: m.beta.len(), want: obs.len() / d });
            }
        }
        Ok(p)
    }
}

/// What an attack did wrong; every case names the attack.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum AttackError {
    /// The observations given are empty or not whole rows of the victim's width.
    #[error("attack {attack}: {len} observation values are not whole rows of {obs_dim}")]
    Rows {
        /// The attack.
        attack: Method,
        /// Observation values given.
        len: usize,
        /// The victim's observation width.
        obs_dim: usize,
    },
    /// An observation given to the attack is NaN or infinite.
    #[error("attack {attack}: observation value {index} is not finite")]
    NonFiniteInput {
        /// The attack.
        attack: Method,
        /// Index of the first non-finite value.
        index: usize,
    },
    /// A critic-based attack against a victim without a critic.
    #[error("attack {attack} needs the victim's critic, and this victim has none")]
    NoCritic {
        /// The attack.
        attack: Method,
    },
    /// A learned attack's network does not fit the victim's widths ([`Attack::fits`]).
    #[error("attack {attack}: {what}")]
    Network {
        /// The attack.
        attack: Method,
        /// The widths that differ, in words.
        what: String,
    },
    /// The attack returned a perturbation, mask or beta of the wrong length.
    #[error("attack {attack} returned {got} values for {want}")]
    Length {
        /// The attack.
        attack: Method,
        /// Values returned.
        got: usize,
        /// Values expected.
        want: usize,
    },
    /// The attack left the eps-ball, or returned a non-finite value.
    #[error("attack {attack} produced a perturbation of {delta} at value {index}, outside the budget {eps} (or not finite)")]
    OutsideBall {
        /// The attack.
        attack: Method,
        /// Index of the first offending value.
        index: usize,
        /// Its perturbation `adv - s`.
        delta: f32,
        /// The budget.
        eps: f32,
    },
    /// A setting out of its range (`AttackConfig::validate`).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A learned attack built without its trained network; `given` says
    /// what was given instead ("none", or another attack's network).
    #[error("attack \"{attack}\" needs {}, given {given}", needed_network(*attack))]
    NoNetwork {
        /// The learned attack.
        attack: Method,
        /// What was given instead.
        given: &'static str,
    },
    /// A trained network whose layers do not make the network an attack needs.
    #[error("{0}")]
    BadNetwork(String),
}

/// The trained network [`AttackError::NoNetwork`] names, and where it comes from.
fn needed_network(attack: Method) -> &'static str {
    attack.descriptor().network.map_or("no trained network", Network::needed)
}

/// The result of one [`Attack::perturb`] call.
#[derive(Clone, Debug, PartialEq)]
pub struct Perturbation {
    /// The perturbed observations `s + eta`, n * obs_dim.
    pub obs: Vec<f32>,
    /// What a masked attack (AGMR and its bounds) adds; None for the others.
    pub masked: Option<Masked>,
}

/// The mask and interpolation factor of a masked attack's perturbation.
#[derive(Clone, Debug, PartialEq)]
pub struct Masked {
    /// The binary mask M(s), n * obs_dim, values 0.0 / 1.0.
    pub mask: Vec<f32>,
    /// The interpolation factor beta of each row.
    pub beta: Vec<f32>,
}

impl Perturbation {
    /// A perturbation without a mask.
    pub(crate) fn plain(obs: Vec<f32>) -> Self {
        Perturbation { obs, masked: None }
    }
}

/// What EOT-PGD takes its expectation over (a deterministic victim would
/// make EOT-PGD equal PGD otherwise).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum EotNoise {
    /// Observation noise: each pass takes the gradient at `adv + sigma * N(0, I)`
    /// with `sigma = eot_std * eps` (expectation over input transformations,
    /// as in Athalye et al.'s EOT).
    Observation,
    /// Policy noise: each pass climbs `|mu(adv) + std * xi - mu(s)|^2`,
    /// `xi ~ N(0, I)`, i.e. the squared distance of a SAMPLED perturbed action
    /// to the clean one (expectation over the Gaussian policy's randomness).
    Policy,
}

/// Every attack's hyper-parameters: the spec's `attack` block. The budget
/// and what the iterative attacks share come first; each method's own
/// settings sit under its name (`mifgsm: (decay: 1.0)`), in that attack's
/// file, and only its `Params::of` reads them. Defaults follow torchattacks
/// (docs/choices.md, "The attacks"); adaptations are documented in each
/// attack's file. Stage keys, `plan.ron` and trained files record these
/// settings in the flat form they always had ([`wire`]), so stored runs
/// and committed files keep their keys.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AttackConfig {
    /// L-inf budget in normalised-observation units (paper: 0.125 for all methods).
    pub eps: f32,
    /// What `eps` is measured in (default: normalised units).
    #[serde(skip_serializing_if = "EpsUnits::is_normalised")]
    pub eps_units: EpsUnits,
    /// Iterations of the iterative attacks (torchattacks: 10).
    pub steps: usize,
    /// Step size alpha as a fraction of eps (torchattacks 2/255 of 8/255 = 0.25).
    pub alpha_frac: f32,
    /// FGSM, MI-, NI-, DI2-FGSM: std of the small Gaussian point their first gradient is taken at (0.001).
    pub grad_start_std: f32,
    /// The reference action `a` of every baseline's loss: the clean mean
    /// (default) or a sample of the victim's policy (AGMR: `agmr.sample_action`, or this).
    #[serde(skip_serializing_if = "Reference::is_mean")]
    pub reference: Reference,
    /// MI-FGSM's momentum.
    pub mifgsm: mifgsm::Momentum,
    /// NI-FGSM's momentum.
    pub nifgsm: mifgsm::Momentum,
    /// DI2-FGSM's input diversity.
    pub di2fgsm: di2fgsm::Diversity,
    /// TPGD's start.
    pub tpgd: tpgd::Start,
    /// EOT-PGD's expectation.
    pub eotpgd: eotpgd::Expectation,
    /// AGMR's noise, norm, mask draw and beta rule (its bounds read them too).
    pub agmr: agmr::AgmrSettings,
    /// `agmr-oracle`'s fixed mask.
    pub agmr_oracle: agmr_fixed::OracleMask,
    /// `agmr-topk`'s mask size.
    pub agmr_topk: agmr_fixed::TopkMask,
    /// MAD's SGLD noise.
    pub mad: mad::Sgld,
}

/// What an attack's budget `eps` is measured in.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum EpsUnits {
    /// The victim's normalised observation (each dimension divided by its
    /// running std): the ball is `|s'_j - s_j| <= eps` after normalisation.
    #[default]
    Normalised,
    /// The observation's own units (m, rad, m/s, ...), before normalisation:
    /// the ball is `|raw'_j - raw_j| <= eps`.
    Raw,
    /// Raw units with a budget of `eps * w_j` on dimension j (34 values >= 0;
    /// 0 leaves a dimension untouched).
    PerDim(Vec<f32>),
}

impl EpsUnits {
    /// Whether this is the default, normalised units.
    pub fn is_normalised(&self) -> bool {
        *self == EpsUnits::Normalised
    }

    /// What the names of the stages evaluated (or trained) in these units
    /// end with: nothing, `-raw` or `-perdim`.
    pub(crate) fn suffix(&self) -> &'static str {
        match self {
            EpsUnits::Normalised => "",
            EpsUnits::Raw => "-raw",
            EpsUnits::PerDim(_) => "-perdim",
        }
    }

    /// The raw-unit budget weights (`None` for normalised units).
    pub fn raw_weights(&self, dim: usize) -> Option<Vec<f32>> {
        match self {
            EpsUnits::Normalised => None,
            EpsUnits::Raw => Some(vec![1.0; dim]),
            EpsUnits::PerDim(w) => Some(w.clone()),
        }
    }
}

/// The reference action of an attack's loss `|mu(s') - a|^2`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum Reference {
    /// `a = mu(s)`, the clean mean action (deterministic, like a classifier's label).
    #[default]
    Mean,
    /// `a ~ N(mu(s), std^2)`, a sample of the victim's policy (Eq. 6's `a ~ mu(.|s)`).
    Sample,
}

impl Reference {
    pub(crate) fn is_mean(&self) -> bool {
        *self == Reference::Mean
    }
}

/// What DI2-FGSM's random transform `T` acts on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum DiTransform {
    /// `T(x) = r x + (1 - r) u`: the state shrinks towards the running mean
    /// (in normalised units) and shifts; `T(x)` may leave the eps-ball.
    #[default]
    State,
    /// `T(x) = s + r (x - s) + (1 - r) eps u`: the same rescale and shift of
    /// the perturbation only, so `T(x)` stays inside the eps-ball.
    Bounded,
}

impl DiTransform {
    pub(crate) fn is_state(&self) -> bool {
        *self == DiTransform::State
    }
}

impl Default for AttackConfig {
    fn default() -> Self {
        AttackConfig {
            eps: 0.125,
            eps_units: EpsUnits::Normalised,
            steps: 10,
            alpha_frac: 0.25,
            grad_start_std: 0.001,
            reference: Reference::Mean,
            mifgsm: mifgsm::Momentum::default(),
            nifgsm: mifgsm::Momentum::default(),
            di2fgsm: di2fgsm::Diversity::default(),
            tpgd: tpgd::Start::default(),
            eotpgd: eotpgd::Expectation::default(),
            agmr: agmr::AgmrSettings::default(),
            agmr_oracle: agmr_fixed::OracleMask::default(),
            agmr_topk: agmr_fixed::TopkMask::default(),
            mad: mad::Sgld::default(),
        }
    }
}

impl AttackConfig {
    /// The step size alpha = alpha_frac * eps.
    pub fn alpha(&self) -> f32 {
        self.alpha_frac * self.eps
    }

    /// Checks every field's range; the error names the field.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let fin = |x: f32| x.is_finite();
        ensure!(fin(self.eps) && self.eps > 0.0, ConfigError, "attack.eps must be finite and > 0, got {}", self.eps);
        ensure!(self.steps >= 1, ConfigError, "attack.steps must be >= 1");
        ensure!(
            fin(self.alpha_frac) && self.alpha_frac > 0.0 && self.alpha_frac <= 1.0,
            ConfigError,
            "attack.alpha_frac must be in (0, 1], got {}",
            self.alpha_frac
        );
        for (name, m) in [("mifgsm", &self.mifgsm), ("nifgsm", &self.nifgsm)] {
            ensure!(fin(m.decay) && m.decay >= 0.0, ConfigError, "attack.{name}.decay must be >= 0, got {}", m.decay);
        }
        let di = &self.di2fgsm;
        ensure!(fin(di.decay) && di.decay >= 0.0, ConfigError, "attack.di2fgsm.decay must be >= 0, got {}", di.decay);
        ensure!((0.0..=1.0).contains(&di.prob), ConfigError, "attack.di2fgsm.prob must be in [0, 1], got {}", di.prob);
        ensure!(di.resize > 0.0 && di.resize <= 1.0, ConfigError, "attack.di2fgsm.resize must be in (0, 1], got {}", di.resize);
        let eot = &self.eotpgd;
        ensure!(eot.iter >= 1, ConfigError, "attack.eotpgd.iter must be >= 1");
        ensure!(fin(eot.std) && eot.std >= 0.0, ConfigError, "attack.eotpgd.std must be >= 0, got {}", eot.std);
        let t = self.tpgd.start_std;
        ensure!(fin(t) && t >= 0.0, ConfigError, "attack.tpgd.start_std must be >= 0, got {t}");
        ensure!(
            fin(self.grad_start_std) && self.grad_start_std >= 0.0,
            ConfigError,
            "attack.grad_start_std must be >= 0, got {}",
            self.grad_start_std
        );
        let g = &self.agmr;
        ensure!(g.scale > 0.0 && g.scale <= 1.0, ConfigError, "attack.agmr.scale must be in (0, 1] (paper, Eq. 6), got {}", g.scale);
        ensure!(g.p >= 1.0, ConfigError, "attack.agmr.p must be >= 1 (or inf), got {}", g.p);
        if let BetaRule::Centered { gain } = g.beta {
            ensure!(fin(gain) && gain > 0.0, ConfigError, "attack.agmr.beta Centered gain must be > 0, got {gain}");
        }
        if let EpsUnits::PerDim(w) = &self.eps_units {
            let d = crate::env::OBS_DIM;
            ensure!(w.len() == d, ConfigError, "attack.eps_units PerDim needs {d} weights, got {}", w.len());
            ensure!(w.iter().all(|&x| fin(x) && x >= 0.0), ConfigError, "attack.eps_units PerDim weights must be finite and >= 0");
        }
        let d = crate::env::OBS_DIM;
        let dims = &self.agmr_oracle.dims;
        ensure!(dims.iter().all(|&j| j < d), ConfigError, "attack.agmr_oracle.dims must be observation indices below {d}, got {dims:?}");
        let k = self.agmr_topk.k;
        ensure!((1..=d).contains(&k), ConfigError, "attack.agmr_topk.k must be in 1..={d}, got {k}");
        let t = self.mad.temperature;
        ensure!(fin(t) && t >= 0.0, ConfigError, "attack.mad.temperature must be finite and >= 0, got {t}");
        Ok(())
    }
}

/// The argument of an attack that takes only its budget from an [`AttackConfig`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Budget {
    /// L-inf budget (`eps`).
    pub(crate) eps: f32,
}

impl Budget {
    /// The budget of `c`.
    pub(crate) fn of(c: &AttackConfig) -> Self {
        Budget { eps: c.eps }
    }
}

/// What every iterative gradient attack takes from an [`AttackConfig`]: the
/// budget, the step size, the iterations and the reference action of its
/// loss. Each attack's own `Params` holds it beside its other arguments.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Iterative {
    /// L-inf budget (`eps`).
    pub(crate) eps: f32,
    /// Step size (`alpha_frac * eps`).
    pub(crate) alpha: f32,
    /// Iterations (`steps`).
    pub(crate) steps: usize,
    /// The loss's reference action (`reference`).
    pub(crate) reference: Reference,
}

impl Iterative {
    /// The settings of `c` every iterative attack reads.
    pub(crate) fn of(c: &AttackConfig) -> Self {
        Iterative { eps: c.eps, alpha: c.alpha(), steps: c.steps, reference: c.reference }
    }
}

impl Method {
    /// The paper's attacks, in its table order.
    pub const PAPER: [Method; 10] = [
        Method::Random,
        Method::Fgsm,
        Method::Di2fgsm,
        Method::Mifgsm,
        Method::Nifgsm,
        Method::Rfgsm,
        Method::Pgd,
        Method::Tpgd,
        Method::Eotpgd,
        Method::Agmr,
    ];
    /// Attacks beyond the paper's table: AGMR with fixed masks, which need no trained network.
    pub const VARIANTS: [Method; 2] = [Method::AgmrOracle, Method::AgmrTopk];
    /// The robust-RL literature's attacks on continuous control, beyond the paper.
    pub const RL: [Method; 2] = [Method::Mad, Method::Critic];
    /// The robust-RL literature's learned attacks (a trained network each).
    pub const LEARNED: [Method; 3] = [Method::Sarl, Method::Paad, Method::Sarsa];

    /// Every method, in the registry's order: none, the paper's attacks, the
    /// variants, the RL attacks, the learned ones.
    pub fn all() -> impl Iterator<Item = Method> {
        Method::ALL.iter().copied()
    }

    /// The registry name (specs, stage names, seed streams, files).
    pub fn name(self) -> &'static str {
        self.descriptor().name
    }

    /// The name in tables and figures.
    pub fn label(self) -> &'static str {
        self.descriptor().label
    }

    /// Whether it perturbs anything (every method but [`Method::None`]).
    pub fn is_attack(self) -> bool {
        self != Method::None
    }

    /// Whether it needs the victim's critic ([`Victim::value_grad`]).
    pub(crate) fn needs_critic(self) -> bool {
        self.descriptor().critic
    }

    /// Whether the attack runs a network trained against the victim (AGMR's
    /// mask, SA-RL's perturbation, PA-AD's director, robust Sarsa's Q).
    pub(crate) fn is_learned(self) -> bool {
        self.descriptor().network.is_some()
    }

    /// The method named `name`, or an error listing every name.
    pub fn parse(name: &str) -> Result<Method, String> {
        Method::all().find(|m| m.name() == name).ok_or_else(|| {
            let known: Vec<&str> = Method::all().map(Method::name).collect();
            format!("unknown attack {name:?}; known: {}", known.join(", "))
        })
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Method::parse(s)
    }
}

impl PartialEq<&str> for Method {
    fn eq(&self, other: &&str) -> bool {
        self.name() == *other
    }
}

impl Serialize for Method {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for Method {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        Method::parse(&name).map_err(serde::de::Error::custom)
    }
}

/// Builds `method`'s attack with its own random stream `rng` (None for
/// [`Method::None`]). `learned` is the trained network of a learned attack:
/// AGMR's mask for [`Method::Agmr`], SA-RL's perturbation network for
/// [`Method::Sarl`], PA-AD's director for [`Method::Paad`], the Q network
/// for [`Method::Sarsa`]; the other
/// attacks ignore it.
///
/// ```
/// use agmr_repro::attack::{self, AttackConfig, Method};
/// use agmr_repro::nn::mlp::{GaussianPolicy, MlpBuilder};
/// use agmr_repro::seed::SeedKey;
///
/// let key = SeedKey::root(0);
/// let victim = GaussianPolicy::new(MlpBuilder::new("actor", 34, 12).hidden(&[16]).build(&mut key.stream("init")), 1.0);
/// let cfg = AttackConfig { eps: 0.125, ..AttackConfig::default() };
/// let mut pgd = attack::build(Method::Pgd, &cfg, key.stream("attack"), None)?.expect("PGD is an attack");
/// let obs = vec![0.5f32; 34];
/// let p = pgd.perturb_checked(&victim, &obs)?;
/// // Every perturbation is checked to lie in the eps-ball, exactly.
/// assert!(p.obs.iter().zip(&obs).all(|(x, s)| (x - s).abs() <= 0.125));
/// # Ok::<(), agmr_repro::attack::AttackError>(())
/// ```
pub fn build(
    method: Method,
    cfg: &AttackConfig,
    rng: ChaCha8Rng,
    learned: Option<Learned>,
) -> Result<Option<Box<dyn Attack>>, AttackError> {
    cfg.validate()?;
    match method.descriptor().build {
        None => Ok(None),
        Some(build) => build(cfg, rng, learned).map(Some),
    }
}

/// The trained network a learned attack runs (None for the others).
#[derive(Clone, Debug)]
pub enum Learned {
    /// AGMR's mask network (`repro train-adversary`).
    Mask(AgmrPolicy),
    /// SA-RL's perturbation network (`repro train-sarl`).
    Perturbation(crate::nn::mlp::Mlp),
    /// PA-AD's director network (`repro train-paad`).
    Director(crate::nn::mlp::Mlp),
    /// Robust Sarsa's Q network (`repro train-sarsa`).
    Q(crate::nn::mlp::Mlp),
}

impl Learned {
    /// Which network it is.
    pub fn network(&self) -> Network {
        match self {
            Learned::Mask(_) => Network::Mask,
            Learned::Perturbation(_) => Network::Perturbation,
            Learned::Director(_) => Network::Director,
            Learned::Q(_) => Network::Q,
        }
    }
}

// ---------------------------------------------------------------------------
// Shared numerics.

/// sign(x): 1 for x > 0, -1 for x < 0, 0 for 0 and NaN.
#[inline]
pub(crate) fn sign(x: f32) -> f32 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// Projects one coordinate `x` onto `[s - eps, s + eps]` so that the f32
/// difference `y - s` is in `[-eps, eps]` EXACTLY: `d = clamp(x - s)`,
/// `y = s + d`, then, because `s + d` rounds, `y` is moved one ulp towards `s`
/// while `y - s` still falls outside (f32 subtraction is monotone, so this
/// ends). Values already inside are returned unchanged.
#[inline]
pub fn project(s: f32, x: f32, eps: f32) -> f32 {
    let d = x - s;
    if d <= eps && d >= -eps {
        return x;
    }
    let d = if d > eps {
        eps
    } else if d < -eps {
        -eps
    } else {
        0.0 // NaN step: stay at the true state
    };
    let mut y = s + d;
    while y - s > eps {
        y = y.next_down();
    }
    while y - s < -eps {
        y = y.next_up();
    }
    y
}

/// `adv <- project(adv + step * sign(dir))`, element-wise.
pub(crate) fn sign_step(s: &[f32], adv: &mut [f32], dir: &[f32], step: f32, eps: f32) {
    assert_eq!(s.len(), adv.len());
    assert_eq!(dir.len(), adv.len());
    for i in 0..adv.len() {
        adv[i] = project(s[i], adv[i] + step * sign(dir[i]), eps);
    }
}

/// A uniform f32 in [0, 1): the top 24 bits of one `next_u32`, times 2^-24
/// (exact; independent of rand's float conversion).
#[inline]
pub(crate) fn uniform01(rng: &mut ChaCha8Rng) -> f32 {
    (rng.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// A uniform f32 in [-a, a): `a * (2u - 1)` with `u = uniform01`.
#[inline]
pub fn uniform_sym(rng: &mut ChaCha8Rng, a: f32) -> f32 {
    a * (2.0 * uniform01(rng) - 1.0)
}

/// One StandardNormal f32 (rand_distr, portable).
#[inline]
pub fn std_normal(rng: &mut ChaCha8Rng) -> f32 {
    rng.sample::<f32, _>(StandardNormal)
}

/// `count` StandardNormal f32s.
pub fn normals(rng: &mut ChaCha8Rng, count: usize) -> Vec<f32> {
    (0..count).map(|_| std_normal(rng)).collect()
}

/// Checks the batch shape and returns the row count.
pub(crate) fn rows(victim: &dyn Victim, obs: &[f32]) -> usize {
    let d = victim.obs_dim();
    assert!(d > 0, "victim obs_dim is 0");
    assert_eq!(obs.len() % d, 0, "obs length {} is not a multiple of obs_dim {d}", obs.len());
    obs.len() / d
}

/// The reference action `a` of an attack's loss for every row of `obs`:
/// `mu(s)`, or with [`Reference::Sample`] `mu(s) + std * xi`, `xi` being
/// n * act_dim normals drawn from `rng` (row-major).
pub(crate) fn reference(victim: &dyn Victim, obs: &[f32], how: Reference, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let mut a = victim.mean(obs);
    if how == Reference::Sample {
        let std = victim.std();
        let na = victim.act_dim();
        assert_eq!(std.len(), na, "victim std has the wrong length");
        let xi = normals(rng, a.len());
        for (k, ak) in a.iter_mut().enumerate() {
            *ak = *ak + std[k % na] * xi[k];
        }
    }
    a
}

/// The gradient of the squared distance `sum_j (mu_j(x) - target_j)^2` at `x`.
pub(crate) fn sqdist_grad_unit(victim: &dyn Victim, x: &[f32], target: &[f32]) -> Vec<f32> {
    let w = vec![1.0f32; victim.act_dim()];
    victim.sqdist_grad(x, target, &w).1
}

/// `s + std * N(0, I)` projected onto the ball (row-major draws); with
/// `std = 0` it is `s` and draws nothing.
pub(crate) fn gaussian_start(rng: &mut ChaCha8Rng, s: &[f32], std: f32, eps: f32) -> Vec<f32> {
    if std == 0.0 {
        return s.to_vec();
    }
    s.iter().map(|&x| project(x, x + std * std_normal(rng), eps)).collect()
}

/// `s + U(-eps, eps)` projected (row-major draws): PGD's random start.
pub(crate) fn uniform_start(rng: &mut ChaCha8Rng, s: &[f32], eps: f32) -> Vec<f32> {
    s.iter().map(|&x| project(x, x + uniform_sym(rng, eps), eps)).collect()
}

/// MI-FGSM's per-sample normalisation: each row of `g` divided by the mean
/// of its absolute values (summed in index order); a row whose mean is 0 (or
/// not finite) becomes all zeros, so it takes no step (sign(0) = 0).
pub fn normalise_rows_l1mean(g: &mut [f32], dim: usize) {
    for row in g.chunks_mut(dim) {
        let mut sum = 0.0f32;
        for &x in row.iter() {
            sum = sum + x.abs();
        }
        let mean = sum / dim as f32;
        if mean > 0.0 && mean.is_finite() {
            for x in row.iter_mut() {
                *x = *x / mean;
            }
        } else {
            for x in row.iter_mut() {
                *x = 0.0;
            }
        }
    }
}

// ---------------------------------------------------------------------------
// Benchmark.

/// One line of [`bench()`]'s result.
#[derive(Clone, Debug, Serialize)]
pub struct AttackRate {
    /// The attack's registry name.
    pub name: &'static str,
    /// Perturbed observations (rows) per second, wall clock.
    pub per_sec: f64,
    /// `perturb` calls timed.
    pub calls: usize,
    /// Rows per call.
    pub rows: usize,
}

/// Times every attack (but AGMR's oracle bound, and the critic attack on a
/// victim without a critic) on `victim` with the batch `obs` (n * obs_dim):
/// each is called repeatedly until `min_secs` have passed (at least once)
/// and its throughput in perturbed observations per second is reported.
/// `agmr` is the mask network for "agmr"; without one a fixed randomly
/// initialised one ([`AgmrPolicy::init`], seed 0) is timed, as are SA-RL's
/// and PA-AD's networks. Timing only: nothing result-bearing depends on the
/// clock.
pub fn bench(
    victim: &dyn Victim,
    cfg: &AttackConfig,
    obs: &[f32],
    agmr: Option<AgmrPolicy>,
    min_secs: f64,
) -> Result<Vec<AttackRate>, AttackError> {
    use rand_chacha::rand_core::SeedableRng;
    let n = rows(victim, obs);
    let policy = match agmr {
        Some(p) => p,
        None => AgmrPolicy::init(victim.obs_dim(), &mut ChaCha8Rng::seed_from_u64(0)),
    };
    // The learned attacks' networks at their trained shapes (3 x 64, as SA-RL's and PA-AD's
    // PPO and robust Sarsa build them), freshly initialised: the cost does not depend on the weights.
    let net = |input: usize, out: usize| {
        crate::nn::mlp::MlpBuilder::new("actor", input, out)
            .hidden(&[64, 64, 64])
            .hidden_act(crate::nn::mlp::Act::LeakyRelu(0.01))
            .build(&mut ChaCha8Rng::seed_from_u64(1))
    };
    // Every attack but the oracle bound (it needs a chosen mask) and, for a
    // victim without a critic, the critic attack.
    let methods = Method::all().filter(|m| m.is_attack() && *m != Method::AgmrOracle && (!m.needs_critic() || victim.has_critic()));
    let mut out = Vec::new();
    for (k, m) in methods.enumerate() {
        let learned = match m {
            Method::Sarl => Learned::Perturbation(net(victim.obs_dim(), victim.obs_dim())),
            Method::Paad => Learned::Director(net(victim.obs_dim(), victim.act_dim())),
            Method::Sarsa => Learned::Q(net(victim.obs_dim() + victim.act_dim(), 1)),
            _ => Learned::Mask(policy.clone()),
        };
        let mut a = build(m, cfg, ChaCha8Rng::seed_from_u64(k as u64), Some(learned))?.expect("every method but none is an attack");
        let t0 = std::time::Instant::now();
        let mut calls = 0usize;
        loop {
            let p = a.perturb(victim, obs);
            std::hint::black_box(&p);
            calls += 1;
            if t0.elapsed().as_secs_f64() >= min_secs {
                break;
            }
        }
        let secs = t0.elapsed().as_secs_f64().max(1e-12);
        out.push(AttackRate { name: m.name(), per_sec: (calls * n) as f64 / secs, calls, rows: n });
    }
    Ok(out)
}
