//! The Python module `agmr_env`: agmr-repro's environment and attacks,
//! calling the library code the CLI calls (nothing is re-implemented), so a
//! Python rollout has the bits of `repro sim` and `repro eval`. The
//! Gymnasium-style wrapper is python/agmr/env.py; values cross as lists of
//! floats (an f32 widened to a Python float and narrowed back is exact).

use agmr_repro::env::{EnvBuilder, ACT_DIM, OBS_DIM};
use agmr_repro::rl::ppo::Agent;
use agmr_repro::seed::SeedKey;
use agmr_repro::terrain::TerrainKind;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::path::PathBuf;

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

#[pymodule]
fn agmr_env(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Env>()?;
    m.add_class::<Attack>()?;
    m.add_function(wrap_pyfunction!(obs_names, m)?)?;
    m.add_function(wrap_pyfunction!(derive_seed, m)?)?;
    Ok(())
}
