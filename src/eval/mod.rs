//! The evaluation protocol of the paper's Table 2: N independent episodes,
//! each from a seeded reset until a fall or the step limit, the victim acting
//! on (possibly attacked) observations. Per episode: R = mean env reward per
//! step (the -10 fall penalty of training is not included), V = mean forward
//! velocity; over episodes: mean and population std (numpy's default), and
//! F = the number of episodes that ended in a fall; each with its 95%
//! bootstrap interval over episodes ([`crate::eval::stats`]).

pub mod stats;

use crate::attack::{AttackError, Learned, Method};
use crate::env::{Env, EnvBuilder, EnvError, FallCause, ACT_DIM, OBS_DIM};
use crate::eval::stats::{Bootstrap, Interval, StatsError};
use crate::nn::io::FileError;
use crate::rl::TrainError;
use crate::seed::SeedKey;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Why an evaluation could not be run, or its attack not be set up.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The environments failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The attack could not be built, or failed on a step.
    #[error(transparent)]
    Attack(#[from] AttackError),
    /// Loading a learned attack's network.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The bootstrap intervals could not be computed.
    #[error(transparent)]
    Stats(#[from] StatsError),
    /// The thread pool could not be built.
    #[error(transparent)]
    Threads(#[from] rayon::ThreadPoolBuildError),
    /// An evaluation of zero episodes was asked for.
    #[error("the number of episodes must be positive")]
    NoEpisodes,
    /// The [`Controller`] returned the wrong number of action values.
    #[error("controller returned {got} actions for {envs} envs")]
    Actions {
        /// Action values returned.
        got: usize,
        /// Envs still running (each needs [`ACT_DIM`] values).
        envs: usize,
    },
    /// An env failed during an evaluation episode.
    #[error("evaluation episode {episode}")]
    Episode {
        /// The episode's index (0-based).
        episode: usize,
        /// The env's error.
        #[source]
        source: EnvError,
    },
    /// The attack's perturbation held a NaN or infinite value.
    #[error("attack {attack} produced a non-finite perturbation")]
    NonFinite {
        /// The attack's name.
        attack: &'static str,
    },
    /// `--adversary` given for an attack that runs no trained network.
    #[error("an adversary file (--adversary {}) is for the learned attacks agmr, sarl, paad and sarsa, not {attack}", path.display())]
    NotLearned {
        /// The adversary file given.
        path: PathBuf,
        /// The attack asked for.
        attack: Method,
    },
    /// An SA-RL network given for PA-AD, or the other way round.
    #[error("--adversary {}: a {} network, not one for --attack {attack}", path.display(), found.label())]
    OtherNetwork {
        /// The adversary file given.
        path: PathBuf,
        /// The method the file's network was trained for.
        found: Method,
        /// The attack asked for.
        attack: Method,
    },
    /// A learned attack without `--adversary`.
    #[error("the {attack} attack needs an adversary file (--adversary FILE: {})", needed_adversary(*attack))]
    NoAdversary {
        /// The learned attack asked for.
        attack: Method,
    },
    /// Attack diagnostics were asked for, but the method builds no attack.
    #[error("diagnostics of no attack")]
    NoAttack,
    /// A [`Controller`] of another crate failed with its own error (the
    /// Python module's, whose attack is a Python callable): boxed so that
    /// it comes back out of [`run_episodes`] as it went in.
    #[error(transparent)]
    Controller(Box<dyn std::error::Error + Send + Sync>),
}

/// The network [`EvalError::NoAdversary`] asks for.
fn needed_adversary(attack: Method) -> &'static str {
    attack.descriptor().network.map_or("none", crate::attack::Network::needed)
}

/// Chooses the actions of a batch of envs from their raw observations.
pub trait Controller {
    /// `obs` holds `rows` raw observations (rows*34); returns rows*12 actions.
    /// `active` names the env index of each row (for per-episode records).
    fn act(&mut self, obs: &[f32], active: &[usize]) -> Result<Vec<f32>, EvalError>;
}

/// One per-step record of one episode, for the figures.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StepRecord {
    /// Episode index (0-based).
    pub episode: usize,
    /// Control step in the episode, from 1.
    pub step: u32,
    /// World z of the base origin (m).
    pub base_height: f32,
    /// World x and y of the base (m).
    pub base_x: f32,
    /// World y of the base (m).
    pub base_y: f32,
    /// Terrain surface height under the base (m; NaN off the terrain).
    pub ground: f32,
    /// Forward velocity in the base frame (m/s).
    pub(crate) vx: f32,
    /// Env reward of the step.
    pub(crate) reward: f32,
    /// Joint speeds of the LF and RF knees (the paper's FL/FR calves).
    pub(crate) calf_fl: f32,
    /// Joint speed of the RF knee (rad/s); `calf_fl` is the LF knee's.
    pub(crate) calf_fr: f32,
}

/// The result of one evaluation episode.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct EpisodeResult {
    /// Control steps until the fall or the step limit.
    pub steps: u32,
    /// Whether the episode ended in a fall.
    pub fell: bool,
    /// Why the episode ended as a fall.
    #[serde(default)]
    pub(crate) fall: Option<FallCause>,
    /// R: mean env reward per step (no fall penalty).
    pub(crate) reward_per_step: f64,
    /// V: mean forward velocity per step (m/s).
    pub(crate) mean_vx: f64,
}

/// The result of an evaluation: Table 2's R, V and F with their intervals, and every episode.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EvalSummary {
    /// Number of episodes.
    pub episodes: usize,
    /// Mean of R over episodes.
    pub reward_mean: f64,
    /// Population std of R over episodes.
    pub reward_std: f64,
    /// Mean of V over episodes (m/s).
    pub velocity_mean: f64,
    /// Population std of V over episodes (m/s).
    pub velocity_std: f64,
    /// F: the number of episodes that ended in a fall.
    pub falls: usize,
    /// 95% bootstrap intervals of R, V and F over the episodes.
    pub intervals: Intervals,
    /// Every episode's result, in episode order.
    pub per_episode: Vec<EpisodeResult>,
}

/// A per-episode quantity of Table 2.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Measure {
    /// Reward per step (its interval: of the mean over episodes).
    R,
    /// Mean forward velocity (of the mean).
    V,
    /// 1 for a fall, else 0 (of the sum: the fall count).
    F,
}

impl Measure {
    /// The three measures, in Table 2's order.
    pub(crate) const ALL: [Measure; 3] = [Measure::R, Measure::V, Measure::F];

    /// The value of one episode.
    pub(crate) fn of(self, e: &EpisodeResult) -> f64 {
        match self {
            Measure::R => e.reward_per_step,
            Measure::V => e.mean_vx,
            Measure::F => f64::from(u8::from(e.fell)),
        }
    }

    /// The values of every episode, in episode order.
    pub(crate) fn column(self, episodes: &[EpisodeResult]) -> Vec<f64> {
        episodes.iter().map(|e| self.of(e)).collect()
    }

    /// The interval of this measure's statistic (mean, or sum for F) of
    /// per-episode values `xs` (one evaluation's, or paired differences).
    pub(crate) fn interval(self, b: &Bootstrap, xs: &[f64]) -> Result<Interval, StatsError> {
        match self {
            Measure::F => b.sum(xs),
            _ => b.mean(xs),
        }
    }
}

/// The 95% bootstrap intervals of an evaluation's R, V and F.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct Intervals {
    /// Of the mean of R.
    pub(crate) r: Interval,
    /// Of the mean of V.
    pub(crate) v: Interval,
    /// Of the fall count F.
    pub(crate) f: Interval,
}

impl Intervals {
    /// The intervals of `episodes` by the bootstrap of the evaluation key
    /// `key` with `resamples` resamples.
    pub(crate) fn of(episodes: &[EpisodeResult], key: &SeedKey, resamples: usize) -> Result<Self, StatsError> {
        let b = Bootstrap::new(key, resamples);
        let [r, v, f] = Measure::ALL.map(|m| m.interval(&b, &m.column(episodes)));
        Ok(Intervals { r: r?, v: v?, f: f? })
    }
}

/// The seed of evaluation episode `k` under `key`.
pub fn episode_seed(key: &SeedKey, k: usize) -> u64 {
    key.derive_u64(&format!("episode/{k}"))
}

/// Mean and population standard deviation.
pub(crate) fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len().max(1) as f64;
    let m = xs.iter().sum::<f64>() / n;
    let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
    (m, v.sqrt())
}

/// An evaluation as [`run_episodes`] runs it: which episodes, with how
/// many bootstrap resamples, on how many threads.
#[derive(Clone, Copy, Debug)]
pub struct Evaluation<'a> {
    /// Master seed: the terrain instances come from `root(seed)/terrain`,
    /// episode `k` from `root(seed)/eval/episode/<k>`.
    pub seed: u64,
    /// The terrain.
    pub terrain: crate::terrain::TerrainKind,
    /// Environment settings of every episode.
    pub env: &'a crate::env::EnvConfig,
    /// Episodes to run.
    pub episodes: usize,
    /// Bootstrap resamples of each interval.
    pub resamples: usize,
    /// Worker threads (the results do not depend on it).
    pub threads: usize,
}

/// The episodes of evaluation `e`, as every Evaluate stage and `repro eval`
/// run them: the terrain instances from `root(e.seed)/terrain` built with
/// `e.env`, episode `k` from `root(e.seed)/eval/episode/<k>`, on
/// `e.threads` threads; then [`evaluate`].
pub fn run_episodes(e: &Evaluation, ctrl: &mut dyn Controller, record: Option<&mut Vec<StepRecord>>) -> Result<EvalSummary, EvalError> {
    let root = SeedKey::root(e.seed);
    let builder = EnvBuilder::new(e.terrain, &root.child("terrain")).config(e.env.clone());
    let pool = rayon::ThreadPoolBuilder::new().num_threads(e.threads.max(1)).build()?;
    evaluate(&builder, e.episodes, e.resamples, &root.child("eval"), &pool, ctrl, record)
}

/// Runs `episodes` episodes side by side (one env each, stepped on `pool`)
/// with `ctrl` choosing actions; `record` receives every step of every
/// episode. The intervals take `resamples` bootstrap resamples.
pub fn evaluate(
    builder: &EnvBuilder,
    episodes: usize,
    resamples: usize,
    key: &SeedKey,
    pool: &rayon::ThreadPool,
    ctrl: &mut dyn Controller,
    mut record: Option<&mut Vec<StepRecord>>,
) -> Result<EvalSummary, EvalError> {
    if episodes == 0 {
        return Err(EvalError::NoEpisodes);
    }
    let mut envs: Vec<Env> = (0..episodes).map(|_| builder.build()).collect();
    let mut obs: Vec<[f32; OBS_DIM]> =
        pool.install(|| envs.par_iter_mut().enumerate().map(|(k, e)| e.reset(episode_seed(key, k))).collect());
    let mut res = vec![EpisodeResult::default(); episodes];
    let mut active: Vec<usize> = (0..episodes).collect();
    let mut ended = vec![false; episodes];
    let (mut r_sum, mut v_sum) = (vec![0f64; episodes], vec![0f64; episodes]);
    while !active.is_empty() {
        let batch: Vec<f32> = active.iter().flat_map(|&k| obs[k]).collect();
        let actions = ctrl.act(&batch, &active)?;
        if actions.len() != active.len() * ACT_DIM {
            return Err(EvalError::Actions { got: actions.len(), envs: active.len() });
        }
        // `active` is increasing, so the running envs come out in its order.
        let mut running: Vec<&mut Env> = envs.iter_mut().enumerate().filter(|(k, _)| !ended[*k]).map(|(_, e)| e).collect();
        let steps: Vec<_> = pool.install(|| running.par_iter_mut().zip(actions.par_chunks(ACT_DIM)).map(|(e, a)| e.step(a)).collect());
        let mut still = Vec::with_capacity(active.len());
        for (&k, s) in active.iter().zip(steps) {
            let s = s.map_err(|source| EvalError::Episode { episode: k, source })?;
            r_sum[k] += s.reward as f64;
            v_sum[k] += s.info.vx as f64;
            res[k].steps += 1;
            if let Some(rec) = record.as_deref_mut() {
                rec.push(StepRecord {
                    episode: k,
                    step: res[k].steps,
                    base_height: s.info.base_height,
                    base_x: s.info.base_pos[0],
                    base_y: s.info.base_pos[1],
                    ground: s.info.ground.unwrap_or(f32::NAN),
                    vx: s.info.vx,
                    reward: s.reward,
                    calf_fl: s.obs[22 + 2],
                    calf_fr: s.obs[22 + 5],
                });
            }
            obs[k] = s.obs;
            if s.done {
                res[k].fell = s.info.fell();
                res[k].fall = s.info.fall;
                ended[k] = true;
            } else {
                still.push(k);
            }
        }
        active = still;
    }
    for k in 0..episodes {
        res[k].reward_per_step = r_sum[k] / res[k].steps as f64;
        res[k].mean_vx = v_sum[k] / res[k].steps as f64;
    }
    let (reward_mean, reward_std) = mean_std(&res.iter().map(|r| r.reward_per_step).collect::<Vec<_>>());
    let (velocity_mean, velocity_std) = mean_std(&res.iter().map(|r| r.mean_vx).collect::<Vec<_>>());
    let intervals = Intervals::of(&res, key, resamples)?;
    Ok(EvalSummary {
        episodes,
        reward_mean,
        reward_std,
        velocity_mean,
        velocity_std,
        falls: res.iter().filter(|r| r.fell).count(),
        intervals,
        per_episode: res,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::TerrainKind;

    struct Zero;
    impl Controller for Zero {
        fn act(&mut self, obs: &[f32], _: &[usize]) -> Result<Vec<f32>, EvalError> {
            Ok(vec![0.0; obs.len() / OBS_DIM * ACT_DIM])
        }
    }

    #[test]
    fn standing_still_scores_near_zero_and_never_falls() {
        let root = SeedKey::root(0);
        let b = EnvBuilder::new(TerrainKind::Flat, &root);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let mut rec = Vec::new();
        let s = evaluate(&b, 3, 100, &root.child("eval"), &pool, &mut Zero, Some(&mut rec)).unwrap();
        assert_eq!(s.falls, 0);
        assert!(s.per_episode.iter().all(|e| e.steps == 400));
        assert!(s.velocity_mean.abs() < 0.05 && s.reward_mean < 0.05, "{s:?}");
        assert_eq!(rec.len(), 3 * 400);
        // No episode falls, so the fall count's interval is the point 0; R's holds its mean.
        assert_eq!(s.intervals.f, Interval { lo: 0.0, hi: 0.0 });
        assert!(s.intervals.r.lo <= s.reward_mean && s.reward_mean <= s.intervals.r.hi, "{s:?}");
        assert_eq!(s.intervals, Intervals::of(&s.per_episode, &root.child("eval"), 100).unwrap());
    }

    #[test]
    fn mean_std_is_population() {
        assert_eq!(mean_std(&[1.0, 3.0]), (2.0, 1.0));
    }
}

/// Per-step attack data of one row (one episode's step), for `--record`.
#[derive(Clone, Debug, PartialEq)]
pub struct AttackRecord {
    /// Episode index (0-based).
    pub(crate) episode: usize,
    /// Control step in the episode, from 1 (as [`StepRecord::step`]).
    pub(crate) step: u32,
    /// |eta| per observation dimension, in the budget's units: normalised,
    /// or raw for `eps_units: Raw` and `PerDim`.
    pub(crate) eta_abs: Vec<f32>,
    /// AGMR's interpolation factor (None for other attacks).
    pub(crate) beta: Option<f32>,
    /// AGMR's binary mask (None for other attacks).
    pub(crate) mask: Option<Vec<f32>>,
}

/// The trained network of the learned attack `method` from the file `path`
/// (the one [`crate::attack::Network::file`] names in a training stage's
/// folder, or one a user gives), checked to be `method`'s: an SA-RL file is
/// refused for PA-AD and the other way round, and an AGMR file comes with
/// the attack settings its mask was trained under (None for a file without
/// them). The one loader of `repro eval` and of the run's evaluations.
pub fn load_network(method: Method, path: &std::path::Path) -> Result<(Learned, Option<crate::attack::AttackConfig>), EvalError> {
    use crate::attack::Network;
    let Some(network) = method.descriptor().network else {
        return Err(EvalError::NotLearned { path: path.to_path_buf(), attack: method });
    };
    let what = format!("{} adversary", method.label());
    Ok(match network {
        Network::Mask => {
            let (policy, trained) = crate::train::adversary::load_agmr_policy_config(path).map_err(TrainError::loading(what, path))?;
            (Learned::Mask(policy), trained.map(|t| t.attack))
        }
        Network::Perturbation | Network::Director => {
            let (net, trained) = crate::train::sarl::load_perturbation(path).map_err(TrainError::loading(what, path))?;
            if trained.method() != method {
                return Err(EvalError::OtherNetwork { path: path.to_path_buf(), found: trained.method(), attack: method });
            }
            (if network == Network::Perturbation { Learned::Perturbation(net) } else { Learned::Director(net) }, None)
        }
        Network::Q => (Learned::Q(crate::train::sarsa::load_q(path).map_err(TrainError::loading(what, path))?.0), None),
    })
}

/// The settings of `repro eval --attack method --eps eps` (None for
/// [`Method::None`]) and the trained network of a learned attack: every
/// attack at its defaults with the budget `eps`, except the learned ones,
/// which take their network from `adversary`. AGMR also attacks with the
/// settings its mask was trained under (noise scale, p, beta rule, ...); only
/// the budget is the caller's.
pub fn cli_attack(
    method: Method,
    eps: f32,
    adversary: Option<&std::path::Path>,
) -> Result<(Option<crate::attack::AttackConfig>, Option<Learned>), EvalError> {
    if let Some(p) = adversary.filter(|_| !method.is_learned()) {
        return Err(EvalError::NotLearned { path: p.to_path_buf(), attack: method });
    }
    if !method.is_attack() {
        return Ok((None, None));
    }
    let mut cfg = crate::attack::AttackConfig { eps, ..Default::default() };
    let learned = match (method.descriptor().network, adversary) {
        (None, _) => None,
        (Some(_), None) => return Err(EvalError::NoAdversary { attack: method }),
        (Some(_), Some(p)) => {
            let (learned, trained) = load_network(method, p)?;
            // AGMR attacks with the settings its mask was trained under.
            if let Some(t) = trained {
                cfg = crate::attack::AttackConfig { eps, ..t };
            }
            Some(learned)
        }
    };
    Ok((Some(cfg), learned))
}

/// The attack of an evaluation with master seed `seed`: `method` built from
/// `cfg` on the stream `root(seed)/attack/<method name>` (None for
/// [`Method::None`]).
pub fn build_attack(
    method: Method,
    cfg: &crate::attack::AttackConfig,
    learned: Option<Learned>,
    seed: u64,
) -> Result<Option<Box<dyn crate::attack::Attack>>, AttackError> {
    crate::attack::build(method, cfg, SeedKey::root(seed).child("attack").stream(method.name()), learned)
}

/// The victim `agent` under `method` as an evaluation with master seed
/// `seed` runs it, built one way for the Evaluate stage and `repro eval`:
/// the attack from `config` ([`build_attack`]; `config` is None for no
/// attack), its budget's units, and with `diagnostics` an independent second
/// draw of it on the stream `root(seed)/attack/second/<method name>`.
pub fn attacked<'a>(
    agent: &'a crate::rl::ppo::Agent,
    method: Method,
    config: Option<&crate::attack::AttackConfig>,
    learned: Option<Learned>,
    seed: u64,
    record: bool,
    diagnostics: bool,
) -> Result<Attacked<'a>, EvalError> {
    let mut a = Attacked::new(agent, None, record);
    let Some(cfg) = config else { return Ok(a) };
    a.attack = build_attack(method, cfg, learned.clone(), seed)?;
    a = a.units(&cfg.eps_units, cfg.eps);
    if diagnostics {
        let stream = SeedKey::root(seed).child("attack").child("second").stream(method.name());
        let second = crate::attack::build(method, cfg, stream, learned)?;
        a = a.diagnostics(second.ok_or(EvalError::NoAttack)?);
    }
    Ok(a)
}

/// The victim acting with its deterministic mean on its normalised
/// observation, perturbed by `attack` when there is one. The attack's budget
/// is in normalised units (the units the victim's network sees) unless
/// `Attacked::units` says otherwise.
pub struct Attacked<'a> {
    /// The victim.
    pub(crate) agent: &'a crate::rl::ppo::Agent,
    /// The attack on its observations; None: the victim acts on clean observations.
    pub(crate) attack: Option<Box<dyn crate::attack::Attack>>,
    /// The largest |eta_i| applied so far (in the budget's units).
    pub max_abs_perturbation: f32,
    /// The norms of every perturbation applied so far ([`Realised`]).
    realised: RealisedSums,
    /// Per-step records when `Some`.
    pub records: Option<Vec<AttackRecord>>,
    /// Per-step tensors when `Some` (`repro eval --record` only; no stage
    /// writes them, so stage outputs do not depend on it).
    pub trace: Option<Trace>,
    /// Raw-unit budgets (`attack::EpsUnits`): the weights and eps; None for normalised units.
    raw: Option<(Vec<f32>, f32)>,
    /// A second draw of the attack and what it is compared by, when asked for.
    diagnostics: Option<(Box<dyn crate::attack::Attack>, DiagnosticSums)>,
    steps: Vec<u32>,
}

/// The perturbations an evaluation applied, over its attacked steps (one
/// env's observation at one control step): the mean and the largest L-inf
/// and L2 norm of eta, in the budget's units and in raw observation units,
/// and the mean share of dimensions moved. The budget's normalised units are
/// each victim's own normaliser's; raw units are the same for every victim,
/// so they compare the original, defended and fine-tuned victims' budgets.
/// A normalised eta is taken to raw units by the normaliser's scale,
/// `sqrt(var + 1e-8)` per dimension (exact but where the clip bites).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Realised {
    /// Attacked steps.
    pub steps: u64,
    /// Mean over steps of max_j |eta_j| (budget's units).
    pub linf_mean: f64,
    /// Largest max_j |eta_j| (budget's units).
    pub linf_max: f64,
    /// Mean over steps of ||eta||_2 (budget's units).
    pub l2_mean: f64,
    /// Largest ||eta||_2 (budget's units).
    pub l2_max: f64,
    /// Mean over steps of max_j |eta_j| (raw units).
    pub raw_linf_mean: f64,
    /// Largest max_j |eta_j| (raw units).
    pub raw_linf_max: f64,
    /// Mean over steps of ||eta||_2 (raw units).
    pub raw_l2_mean: f64,
    /// Largest ||eta||_2 (raw units).
    pub raw_l2_max: f64,
    /// Mean over steps of the share of dimensions with eta_j != 0.
    pub moved_frac: f64,
}

/// Running sums behind [`Realised`], in the order the steps came.
#[derive(Clone, Copy, Debug, Default)]
struct RealisedSums {
    steps: u64,
    sums: [f64; 5],
    maxes: [f64; 4],
}

impl RealisedSums {
    /// One step's eta in the budget's units and in raw units.
    fn add(&mut self, eta: &[f32], raw: &[f64]) {
        let linf = eta.iter().fold(0.0f64, |m, &e| m.max(f64::from(e)));
        let l2 = eta.iter().map(|&e| f64::from(e) * f64::from(e)).sum::<f64>().sqrt();
        let raw_linf = raw.iter().fold(0.0f64, |m, &e| m.max(e));
        let raw_l2 = raw.iter().map(|e| e * e).sum::<f64>().sqrt();
        let moved = eta.iter().filter(|&&e| e != 0.0).count() as f64 / eta.len().max(1) as f64;
        for (s, x) in self.sums.iter_mut().zip([linf, l2, raw_linf, raw_l2, moved]) {
            *s += x;
        }
        for (m, x) in self.maxes.iter_mut().zip([linf, l2, raw_linf, raw_l2]) {
            *m = m.max(x);
        }
        self.steps += 1;
    }

    fn summary(&self) -> Realised {
        let n = self.steps.max(1) as f64;
        let [linf, l2, raw_linf, raw_l2, moved] = self.sums.map(|x| x / n);
        let [linf_max, l2_max, raw_linf_max, raw_l2_max] = self.maxes;
        Realised {
            steps: self.steps,
            linf_mean: linf,
            linf_max,
            l2_mean: l2,
            l2_max,
            raw_linf_mean: raw_linf,
            raw_linf_max,
            raw_l2_mean: raw_l2,
            raw_l2_max,
            moved_frac: moved,
        }
    }
}

/// How an attack behaved over an evaluation (`evaluate.diagnostics`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AttackDiagnostics {
    /// Of the elements that both the attack and an independent second draw
    /// of it (its own stream, on the same states) perturbed, the share whose
    /// perturbations have the same sign: 1 for a deterministic direction,
    /// ~0.5 for a loss that is even in the perturbation.
    pub sign_agreement: f64,
    /// The RMS over steps and action dimensions of `(mu_j(s') - mu_j(s)) / std_j`:
    /// how far the attack moved the victim's mean action, in units of its own exploration noise.
    pub action_shift_rms: f64,
}

/// Running sums behind [`AttackDiagnostics`].
#[derive(Clone, Copy, Debug, Default)]
struct DiagnosticSums {
    agree: u64,
    both: u64,
    shift_sq: f64,
    shift_n: u64,
}

impl<'a> Attacked<'a> {
    /// The victim `agent` under `attack`, in normalised units; with `record`, it keeps an [`AttackRecord`] per attacked step.
    pub fn new(agent: &'a crate::rl::ppo::Agent, attack: Option<Box<dyn crate::attack::Attack>>, record: bool) -> Self {
        Self {
            agent,
            attack,
            max_abs_perturbation: 0.0,
            realised: RealisedSums::default(),
            records: record.then(Vec::new),
            trace: None,
            raw: None,
            diagnostics: None,
            steps: Vec::new(),
        }
    }

    /// Measures the budget in `units` (the attack's `eps_units`, with its `eps`).
    #[must_use]
    pub fn units(mut self, units: &crate::attack::EpsUnits, eps: f32) -> Self {
        self.raw = units.raw_weights(OBS_DIM).map(|w| (w, eps));
        self
    }

    /// Also measures [`AttackDiagnostics`], with `second` an independent
    /// draw of the same attack (its own stream; the evaluation's results do not change).
    #[must_use]
    pub fn diagnostics(mut self, second: Box<dyn crate::attack::Attack>) -> Self {
        self.diagnostics = Some((second, DiagnosticSums::default()));
        self
    }

    /// The norms of the perturbations applied so far.
    pub fn realised(&self) -> Realised {
        self.realised.summary()
    }

    /// The diagnostics so far (None unless asked for, or before any attacked step).
    pub fn diagnostic_summary(&self) -> Option<AttackDiagnostics> {
        let (_, d) = self.diagnostics.as_ref()?;
        (d.shift_n > 0).then(|| AttackDiagnostics {
            sign_agreement: if d.both > 0 { d.agree as f64 / d.both as f64 } else { f64::NAN },
            action_shift_rms: (d.shift_sq / d.shift_n as f64).sqrt(),
        })
    }
}

/// What the victim saw and did at every step, one row per control step of
/// one episode in the row order of records.csv: the file
/// `records.safetensors` of `repro eval --record` (layout in README.md,
/// "From Python").
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trace {
    /// Episode index of each row (0-based).
    pub(crate) episode: Vec<u32>,
    /// 1 for an episode's first action, as records.csv's `step`.
    pub(crate) step: Vec<u32>,
    /// The env's observations, rows * OBS_DIM.
    pub(crate) obs_raw: Vec<f32>,
    /// Normalised (clamped) observations: the true state s.
    pub(crate) obs: Vec<f32>,
    /// What the victim's network was fed: `s + eta` (s without an attack).
    pub(crate) obs_adv: Vec<f32>,
    /// The signed perturbation `obs_adv - obs` (f32 difference, inside the eps-ball).
    pub(crate) eta: Vec<f32>,
    /// The victim's mean actions, rows * ACT_DIM.
    pub(crate) action: Vec<f32>,
    /// AGMR only: its mask, rows * OBS_DIM, and beta, one per row.
    pub(crate) mask: Vec<f32>,
    /// AGMR only: its beta, one per row (empty for other attacks).
    pub(crate) beta: Vec<f32>,
    /// Steps so far per episode.
    counts: Vec<u32>,
}

impl Trace {
    fn push(&mut self, active: &[usize], raw: &[f32], obs: &[f32], adv: &[f32], action: &[f32], p: Option<&crate::attack::Perturbation>) {
        for &k in active {
            if self.counts.len() <= k {
                self.counts.resize(k + 1, 0);
            }
            self.counts[k] += 1;
            self.episode.push(k as u32);
            self.step.push(self.counts[k]);
        }
        self.obs_raw.extend_from_slice(raw);
        self.obs.extend_from_slice(obs);
        self.obs_adv.extend_from_slice(adv);
        self.eta.extend(adv.iter().zip(obs).map(|(a, s)| a - s));
        self.action.extend_from_slice(action);
        if let Some(m) = p.and_then(|p| p.masked.as_ref()) {
            self.mask.extend_from_slice(&m.mask);
            self.beta.extend_from_slice(&m.beta);
        }
    }

    /// Writes the tensors (and a `.sha256` sidecar) with `meta`, a JSON
    /// object, as the header's metadata; returns the file's sha256.
    pub fn save(&self, path: &std::path::Path, meta: &str) -> Result<String, FileError> {
        use crate::nn::io::{self, Named};
        let n = self.episode.len();
        let mut t = vec![
            Named::u32("episode", vec![n], self.episode.clone()),
            Named::u32("step", vec![n], self.step.clone()),
            Named::f32("obs_raw", vec![n, OBS_DIM], self.obs_raw.clone()),
            Named::f32("obs", vec![n, OBS_DIM], self.obs.clone()),
            Named::f32("obs_adv", vec![n, OBS_DIM], self.obs_adv.clone()),
            Named::f32("eta", vec![n, OBS_DIM], self.eta.clone()),
            Named::f32("action", vec![n, ACT_DIM], self.action.clone()),
        ];
        if !self.mask.is_empty() {
            t.push(Named::f32("mask", vec![n, OBS_DIM], self.mask.clone()));
        }
        if !self.beta.is_empty() {
            t.push(Named::f32("beta", vec![n], self.beta.clone()));
        }
        io::save_json(path, &t, meta)
    }
}

/// One attack call: the perturbation, what the victim sees (normalised) and
/// the attacked observation in the budget's units (normalised, or raw with
/// `eps_units: Raw | PerDim`).
fn attack_step(
    attack: &mut dyn crate::attack::Attack,
    agent: &crate::rl::ppo::Agent,
    raw: Option<&(Vec<f32>, f32)>,
    obs: &[f32],
    clean: &[f32],
) -> Result<(crate::attack::Perturbation, Vec<f32>, Vec<f32>), AttackError> {
    let (p, adv, moved) = match raw {
        None => {
            let p = attack.perturb_checked(agent, clean)?;
            let adv = p.obs.clone();
            (p, adv.clone(), adv)
        }
        Some((w, eps)) => {
            let view = crate::attack::units::RawView::new(agent, w.clone());
            let p = attack.perturb_checked(&view, &view.to_z(obs))?;
            let moved = view.project_raw(obs, &p.obs, *eps);
            (p, agent.norm.normalise(&moved), moved)
        }
    };
    Ok((p, adv, moved))
}

impl Controller for Attacked<'_> {
    fn act(&mut self, obs: &[f32], active: &[usize]) -> Result<Vec<f32>, EvalError> {
        let clean = self.agent.norm.normalise(obs);
        let Some(attack) = self.attack.as_mut() else {
            let actions = self.agent.policy.mean.infer(&clean, active.len());
            if let Some(t) = self.trace.as_mut() {
                t.push(active, obs, &clean, &clean, &actions, None);
            }
            return Ok(actions);
        };
        let (p, adv, moved) = attack_step(attack.as_mut(), self.agent, self.raw.as_ref(), obs, &clean)?;
        // `moved - base` is the perturbation in the budget's units.
        let base = if self.raw.is_some() { obs } else { &clean[..] };
        let n = active.len();
        let mu_adv = self.agent.policy.mean.infer(&adv, n);
        if let Some((second, sums)) = self.diagnostics.as_mut() {
            let (_, _, moved2) = attack_step(second.as_mut(), self.agent, self.raw.as_ref(), obs, &clean)?;
            for ((&x1, &x2), &b) in moved.iter().zip(&moved2).zip(base) {
                let (d1, d2) = (x1 - b, x2 - b);
                if d1 != 0.0 && d2 != 0.0 {
                    sums.both += 1;
                    sums.agree += ((d1 > 0.0) == (d2 > 0.0)) as u64;
                }
            }
            let mu_clean = self.agent.policy.mean.infer(&clean, n);
            let std = self.agent.policy.std.values();
            for (k, (&a, &c)) in mu_adv.iter().zip(&mu_clean).enumerate() {
                let z = ((a - c) / std[k % std.len()]) as f64;
                sums.shift_sq += z * z;
                sums.shift_n += 1;
            }
        }
        let d = OBS_DIM;
        for (row, &k) in active.iter().enumerate() {
            let eta: Vec<f32> = (0..d).map(|j| (moved[row * d + j] - base[row * d + j]).abs()).collect();
            let m = eta.iter().cloned().fold(0.0f32, f32::max);
            if !m.is_finite() {
                return Err(EvalError::NonFinite { attack: attack.name() });
            }
            self.max_abs_perturbation = self.max_abs_perturbation.max(m);
            let raw: Vec<f64> = match self.raw {
                Some(_) => eta.iter().map(|&e| f64::from(e)).collect(),
                None => eta.iter().zip(&self.agent.norm.var).map(|(&e, v)| f64::from(e) * (v + 1e-8).sqrt()).collect(),
            };
            self.realised.add(&eta, &raw);
            if let Some(rec) = self.records.as_mut() {
                if self.steps.len() <= k {
                    self.steps.resize(k + 1, 0);
                }
                self.steps[k] += 1;
                rec.push(AttackRecord {
                    episode: k,
                    step: self.steps[k],
                    eta_abs: eta,
                    beta: p.masked.as_ref().map(|m| m.beta[row]),
                    mask: p.masked.as_ref().map(|m| m.mask[row * d..(row + 1) * d].to_vec()),
                });
            }
        }
        if let Some(t) = self.trace.as_mut() {
            t.push(active, obs, &clean, &adv, &mu_adv, Some(&p));
        }
        Ok(mu_adv)
    }
}

/// The start of `records.csv`'s header, before the columns of each
/// observation dimension: what tells a records file this program wrote.
pub const RECORDS_CSV_HEAD: &str = "episode,step,base_height,base_x,base_y,ground,vx,reward,calf_fl,calf_fr,beta";

/// Writes the per-step records of an evaluation as CSV (one row per episode
/// step): the gait data of Fig. 4 and the perturbation data of Fig. 1.
pub fn write_records_csv(path: &std::path::Path, steps: &[StepRecord], attack: &[AttackRecord]) -> Result<(), FileError> {
    // Writing to a String cannot fail: the `fmt::Result`s are dropped.
    use std::fmt::Write;
    let mut s = String::from(RECORDS_CSV_HEAD);
    for name in crate::env::OBS_NAMES {
        let _ = write!(s, ",eta_{name}");
    }
    for name in crate::env::OBS_NAMES {
        let _ = write!(s, ",mask_{name}");
    }
    s.push('\n');
    let by_key: std::collections::BTreeMap<(usize, u32), &AttackRecord> = attack.iter().map(|r| ((r.episode, r.step), r)).collect();
    for r in steps {
        let _ = write!(
            s,
            "{},{},{},{},{},{},{},{},{},{}",
            r.episode, r.step, r.base_height, r.base_x, r.base_y, r.ground, r.vx, r.reward, r.calf_fl, r.calf_fr
        );
        let a = by_key.get(&(r.episode, r.step));
        match a.and_then(|a| a.beta) {
            Some(b) => {
                let _ = write!(s, ",{b}");
            }
            None => s.push(','),
        }
        for j in 0..OBS_DIM {
            match a {
                Some(a) => {
                    let _ = write!(s, ",{}", a.eta_abs[j]);
                }
                None => s.push_str(",0"),
            }
        }
        for j in 0..OBS_DIM {
            match a.and_then(|a| a.mask.as_ref()) {
                Some(m) => {
                    let _ = write!(s, ",{}", m[j]);
                }
                None => s.push(','),
            }
        }
        s.push('\n');
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(FileError::io("create", dir))?;
    }
    // Atomic, and onto a link's own place rather than through it.
    crate::nn::io::write_atomic(path, s.as_bytes())
}
