//! The Python module `agmr_env`: agmr-repro's environment and attacks,
//! calling the library code the CLI calls (nothing is re-implemented), so a
//! Python rollout has the bits of `repro sim` and `repro eval`. The
//! Gymnasium-style wrapper is python/agmr/env.py; values cross as lists of
//! floats (an f32 widened to a Python float and narrowed back is exact).
//! `evaluate` runs `repro eval`'s protocol with a Python attack (and a
//! Python policy acting in the victim's place, for a learned defence)
//! (python/agmr/evaluation.py); `clopper_pearson`, `mcnemar` and `holm` are
//! the report's exact inference (python/tests/test_stats.py checks them
//! against SciPy).

use agmr_repro::env::{EnvBuilder, EnvConfig, ACT_DIM, OBS_DIM, OBS_NAMES};
use agmr_repro::eval::{Controller, EvalError, Evaluation};
use agmr_repro::rl::ppo::Agent;
use agmr_repro::seed::SeedKey;
use agmr_repro::terrain::TerrainKind;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::path::PathBuf;

pyo3::create_exception!(
    agmr_env,
    PolicyError,
    PyValueError,
    "A Python policy's actions that the evaluation refuses: the wrong number, or not finite."
);

pyo3::create_exception!(
    agmr_env,
    PerturbationError,
    PyValueError,
    "A Python attack's perturbation that the evaluation protocol refuses: outside the eps-ball, not finite, or of the wrong size."
);

/// A library error as a Python ValueError, with its whole chain of causes.
fn value_error(e: impl Into<anyhow::Error>) -> PyErr {
    PyValueError::new_err(format!("{:#}", e.into()))
}

/// One environment: the robot on `terrain`, whose instance is built from
/// `seed` as `repro sim --seed` and `repro eval --seed` build theirs.
#[pyclass(unsendable)]
struct Env {
    inner: agmr_repro::env::Env,
}

/// What one control step returns: observation, reward, done, fell,
/// truncated (the step limit), forward velocity, base height.
type StepOut = (Vec<f32>, f32, bool, bool, bool, f32, f32);

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (terrain, seed = 0))]
    fn new(terrain: &str, seed: u64) -> PyResult<Self> {
        let kind: TerrainKind = terrain.parse().map_err(|e: String| PyValueError::new_err(e))?;
        Ok(Env { inner: EnvBuilder::new(kind, &SeedKey::root(seed).child("terrain")).build() })
    }

    /// Starts an episode from the reset seed `seed`; returns the observation.
    fn reset(&mut self, seed: u64) -> Vec<f32> {
        self.inner.reset(seed).to_vec()
    }

    /// One control step with 12 action values (it does not reset on done).
    fn step(&mut self, action: Vec<f32>) -> PyResult<StepOut> {
        let s = self.inner.step(&action).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok((s.obs.to_vec(), s.reward, s.done, s.info.fell(), s.info.truncated, s.info.vx, s.info.base_height))
    }

    /// Control steps since the last reset.
    fn steps_taken(&self) -> u32 {
        self.inner.steps_taken()
    }

    #[classattr]
    const OBS_DIM: usize = OBS_DIM;
    #[classattr]
    const ACT_DIM: usize = ACT_DIM;
}

/// The names of the 34 observation dimensions, in order.
#[pyfunction]
fn obs_names() -> Vec<&'static str> {
    agmr_repro::env::OBS_NAMES.to_vec()
}

/// A seed of the seed tree: `root(seed).child(path[0]).child(path[1])...`
/// derived for `label`. `repro sim`'s env i resets episode k with
/// `derive_seed(seed, ["sim", f"env/{i}"], f"episode/{k}")`, `repro eval`'s
/// episode k with `derive_seed(seed, ["eval"], f"episode/{k}")`.
#[pyfunction]
fn derive_seed(seed: u64, path: Vec<String>, label: &str) -> u64 {
    path.iter().fold(SeedKey::root(seed), |k, c| k.child(c)).derive_u64(label)
}

/// An attack of `repro eval --attack NAME --seed SEED` on the victim file
/// `victim`: the same configuration and the same random stream, so calling
/// `perturb` with the batches `repro eval` forms gives its bits.
#[pyclass(unsendable)]
struct Attack {
    victim: Agent,
    attack: Box<dyn agmr_repro::attack::Attack>,
}

/// What `perturb` returns: the perturbed observations, AGMR's mask and beta.
type PerturbOut = (Vec<f32>, Option<Vec<f32>>, Option<Vec<f32>>);

#[pymethods]
impl Attack {
    #[new]
    #[pyo3(signature = (name, victim, eps = 0.125, seed = 0, adversary = None))]
    fn new(name: &str, victim: PathBuf, eps: f32, seed: u64, adversary: Option<PathBuf>) -> PyResult<Self> {
        let victim = Agent::load(&victim).map_err(value_error)?.0;
        let method = agmr_repro::attack::Method::parse(name).map_err(PyValueError::new_err)?;
        let (config, learned) = agmr_repro::eval::cli_attack(method, eps, adversary.as_deref()).map_err(value_error)?;
        let config = config.ok_or_else(|| PyValueError::new_err("attack \"none\" has nothing to perturb"))?;
        let attack = agmr_repro::eval::build_attack(method, &config, learned, seed).map_err(value_error)?.expect("an attack has an attack");
        Ok(Attack { victim, attack })
    }

    /// `s + eta` for normalised observations `obs` (rows * 34, row-major),
    /// with AGMR's mask (rows * 34) and beta (rows) or None.
    fn perturb(&mut self, obs: Vec<f32>) -> PyResult<PerturbOut> {
        if obs.is_empty() || !obs.len().is_multiple_of(OBS_DIM) {
            return Err(PyValueError::new_err(format!("{} values are not whole rows of {OBS_DIM}", obs.len())));
        }
        let p = self.attack.perturb_checked(&self.victim, &obs).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let (mask, beta) = p.masked.map(|m| (m.mask, m.beta)).unzip();
        Ok((p.obs, mask, beta))
    }
}

/// Why [`Callback`] stopped an evaluation.
#[derive(Debug, thiserror::Error)]
enum Refused {
    /// The callable raised: its exception goes back to Python as it is.
    #[error(transparent)]
    Python(PyErr),
    /// It returned the wrong number of values.
    #[error("step {step}: the attack returned {got} values for {rows} observations of {OBS_DIM}")]
    Length {
        /// Control step of every running episode (they step together).
        step: u32,
        /// Values returned.
        got: usize,
        /// Observations given.
        rows: usize,
    },
    /// The policy returned the wrong number of actions.
    #[error("step {step}: the policy returned {got} values for {rows} observations (it gives {ACT_DIM} actions per observation)")]
    PolicyLength {
        /// Control step of every running episode.
        step: u32,
        /// Values returned.
        got: usize,
        /// Observations given.
        rows: usize,
    },
    /// The policy returned an action that is not finite.
    #[error("episode {episode}, step {step}: the policy's action {index} is {value}, not a finite number")]
    PolicyNonFinite {
        /// The episode of the row (0-based).
        episode: usize,
        /// Its control step (from 1).
        step: u32,
        /// The action dimension (0-based).
        index: usize,
        /// The value.
        value: f32,
    },
    /// A value outside the eps-ball around the true state, or not finite.
    #[error(
        "episode {episode}, step {step}: the attack moved {name} from {clean} to {adv} (by {delta}), outside the eps-ball of radius {eps}"
    )]
    OutsideBall {
        /// The episode of the row (0-based).
        episode: usize,
        /// Its control step (from 1).
        step: u32,
        /// The observation dimension.
        name: &'static str,
        /// The true (normalised) value.
        clean: f32,
        /// The attack's value.
        adv: f32,
        /// `adv - clean` in f32 (NaN or infinite when `adv` is not finite).
        delta: f32,
        /// The budget.
        eps: f32,
    },
}

/// The victim acting on what a Python callable makes of its normalised
/// observations, as `repro eval`'s `Attacked` acts on a Rust attack's:
/// normalise, perturb the whole batch, check every value against the
/// eps-ball exactly as `Attack::perturb_checked` does, act with the mean —
/// or, for a learned defence, let a Python policy act on the same values.
struct Callback<'a, 'py> {
    victim: &'a Agent,
    /// `perturb(obs, step) -> list`, None for the clean victim.
    perturb: Option<Bound<'py, PyAny>>,
    /// `act(obs, step) -> list` of rows * 12 actions, None: the victim's mean acts.
    policy: Option<Bound<'py, PyAny>>,
    eps: f32,
    /// Control steps so far: every running episode is at the same step.
    step: u32,
    /// The largest |adv - s| applied (`repro eval`'s `max_abs_perturbation`).
    max_abs: f32,
}

impl Callback<'_, '_> {
    /// The actions on what the victim sees, `seen` (rows of 34).
    fn actions(&self, seen: &[f32], active: &[usize]) -> Result<Vec<f32>, EvalError> {
        let n = active.len();
        let Some(p) = &self.policy else {
            return Ok(self.victim.policy.mean.infer(seen, n));
        };
        let refuse = |r: Refused| EvalError::Controller(Box::new(r));
        let a: Vec<f32> = p.call1((seen.to_vec(), self.step)).and_then(|r| r.extract()).map_err(|e| refuse(Refused::Python(e)))?;
        if a.len() != n * ACT_DIM {
            return Err(refuse(Refused::PolicyLength { step: self.step, got: a.len(), rows: n }));
        }
        if let Some(i) = a.iter().position(|x| !x.is_finite()) {
            let (episode, index) = (active[i / ACT_DIM], i % ACT_DIM);
            return Err(refuse(Refused::PolicyNonFinite { episode, step: self.step, index, value: a[i] }));
        }
        Ok(a)
    }
}

impl Controller for Callback<'_, '_> {
    fn act(&mut self, obs: &[f32], active: &[usize]) -> Result<Vec<f32>, EvalError> {
        self.step += 1;
        let clean = self.victim.norm.normalise(obs);
        let n = active.len();
        let Some(f) = &self.perturb else {
            return self.actions(&clean, active);
        };
        let refuse = |r: Refused| EvalError::Controller(Box::new(r));
        let adv: Vec<f32> = f.call1((clean.clone(), self.step)).and_then(|r| r.extract()).map_err(|e| refuse(Refused::Python(e)))?;
        if adv.len() != clean.len() {
            return Err(refuse(Refused::Length { step: self.step, got: adv.len(), rows: n }));
        }
        for (i, (&a, &s)) in adv.iter().zip(&clean).enumerate() {
            let delta = a - s;
            // A NaN delta fails this test too.
            if delta.is_nan() || delta.abs() > self.eps {
                let (episode, name) = (active[i / OBS_DIM], OBS_NAMES[i % OBS_DIM]);
                return Err(refuse(Refused::OutsideBall { episode, step: self.step, name, clean: s, adv: a, delta, eps: self.eps }));
            }
            self.max_abs = self.max_abs.max(delta.abs());
        }
        self.actions(&adv, active)
    }
}

/// `repro eval --victim VICTIM --terrain TERRAIN --episodes EPISODES --seed
/// SEED --resamples RESAMPLES` with the attack `perturb(obs, step)`, a
/// Python callable given the normalised observations of the running
/// episodes (rows * 34, in episode order) at control step `step` and
/// returning what the victim sees (None: the clean victim), and the policy
/// `act(obs, step)` acting on it instead of the victim's mean (None: the
/// victim acts). Returns the summary and `max_abs_perturbation` as JSON.
#[pyfunction]
#[pyo3(signature = (victim, perturb, terrain, episodes, seed, eps, resamples, threads = None, act = None))]
// One argument per keyword argument of the Python function (the signature above).
#[allow(clippy::too_many_arguments)]
fn evaluate(
    victim: PathBuf,
    perturb: Option<Bound<'_, PyAny>>,
    terrain: &str,
    episodes: usize,
    seed: u64,
    eps: f32,
    resamples: usize,
    threads: Option<usize>,
    act: Option<Bound<'_, PyAny>>,
) -> PyResult<String> {
    let kind: TerrainKind = terrain.parse().map_err(|e: String| PyValueError::new_err(e))?;
    if perturb.is_some() && !(eps.is_finite() && eps > 0.0) {
        return Err(PyValueError::new_err(format!("eps must be finite and > 0, got {eps}")));
    }
    let agent = Agent::load(&victim).map_err(value_error)?.0;
    let (d, a) = (agent.norm.mean.len(), agent.policy.mean.output_dim());
    if (d, a) != (OBS_DIM, ACT_DIM) {
        return Err(PyValueError::new_err(format!(
            "{}: the victim takes {d} observations and gives {a} actions; the env has {OBS_DIM} and {ACT_DIM}",
            victim.display()
        )));
    }
    // As `repro eval --threads`: the results do not depend on it.
    let max = agmr_repro::spec::limits::MAX_THREADS;
    let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).clamp(1, max);
    let mut cb = Callback { victim: &agent, perturb, policy: act, eps, step: 0, max_abs: 0.0 };
    // `repro eval`'s environment: the default settings, every spec's.
    let env = EnvConfig::default();
    let run = Evaluation { seed, terrain: kind, env: &env, episodes, resamples, threads };
    let s = agmr_repro::eval::run_episodes(&run, &mut cb, None).map_err(|e| match e {
        EvalError::Controller(b) => match b.downcast::<Refused>().map(|r| *r) {
            Ok(Refused::Python(e)) => e,
            Ok(r @ (Refused::PolicyLength { .. } | Refused::PolicyNonFinite { .. })) => PolicyError::new_err(r.to_string()),
            Ok(r) => PerturbationError::new_err(r.to_string()),
            Err(b) => PyValueError::new_err(b.to_string()),
        },
        e => value_error(e),
    })?;
    // f32 -> f64 is exact, so the JSON number is the f32's value.
    // F's exact interval from the function the tables and `repro eval` use.
    let falls_exact = agmr_repro::report::falls_exact(s.falls, s.episodes).map_err(value_error)?;
    let out = serde_json::json!({ "summary": s, "max_abs_perturbation": f64::from(cb.max_abs), "falls_exact": falls_exact });
    Ok(out.to_string())
}

/// The exact (Clopper-Pearson) interval of the proportion of `k` events in
/// `n` trials, as the report's tables give falls.
#[pyfunction]
#[pyo3(signature = (k, n, confidence = 0.95))]
fn clopper_pearson(k: u64, n: u64, confidence: f64) -> PyResult<(f64, f64)> {
    agmr_repro::report::exact::clopper_pearson(k, n, confidence).map_err(value_error)
}

/// The two-sided exact McNemar p-value of `b` episodes where only the first
/// evaluation fell against `c` where only the second did.
#[pyfunction]
fn mcnemar(b: u64, c: u64) -> f64 {
    agmr_repro::report::exact::mcnemar(b, c)
}

/// Holm's step-down adjusted p-values of one family, in the order given.
#[pyfunction]
fn holm(ps: Vec<f64>) -> PyResult<Vec<f64>> {
    agmr_repro::report::exact::holm(&ps).map_err(value_error)
}

#[pymodule]
fn agmr_env(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Env>()?;
    m.add_class::<Attack>()?;
    m.add_function(wrap_pyfunction!(obs_names, m)?)?;
    m.add_function(wrap_pyfunction!(derive_seed, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(clopper_pearson, m)?)?;
    m.add_function(wrap_pyfunction!(mcnemar, m)?)?;
    m.add_function(wrap_pyfunction!(holm, m)?)?;
    m.add("PerturbationError", m.py().get_type::<PerturbationError>())?;
    m.add("PolicyError", m.py().get_type::<PolicyError>())?;
    m.add("RESAMPLES", agmr_repro::eval::stats::RESAMPLES)?;
    Ok(())
}
