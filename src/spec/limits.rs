//! The limits on every size a spec or a command line gives, and the checks
//! of every environment and learning setting a spec holds.
//!
//! Sizes are checked before anything is allocated from them: a spec's right
//! after parsing (errors located at the spec's or the scale's field), a
//! flag's by the argument parser (errors name the flag). The limits are far
//! above the paper's sizes (100 envs x 400 steps, 3000 iterations, 10
//! episodes of 400 steps, 2 x 128 and 3 x 64 networks) and low enough that
//! no value within them exhausts memory on one machine by itself.
//!
//! | size                                        | limit |
//! |---------------------------------------------|-------|
//! | parallel envs (`num_envs`, `--envs`)        | [`MAX_ENVS`] |
//! | rollout steps per env and iteration         | [`MAX_STEPS`] |
//! | samples per iteration (envs x steps)        | [`MAX_SAMPLES`] |
//! | PPO iterations, checkpoint periods          | [`MAX_ITERATIONS`] |
//! | PPO epochs and minibatches                  | `MAX_EPOCHS`, `MAX_MINIBATCHES` |
//! | hidden layers and their widths              | `MAX_LAYERS`, `MAX_WIDTH` |
//! | episode length (`max_steps`) | `MAX_EPISODE_STEPS` |
//! | evaluation episodes (`episodes`, `--episodes`) | [`MAX_EPISODES`] |
//! | stored rollout steps (rollout_episodes x max_steps) | `MAX_ROLLOUT_STEPS` |
//! | attack iterations (`steps`, `eotpgd.iter`)     | [`MAX_ATTACK_STEPS`] |
//! | eps grid values                             | `MAX_GRID` |
//! | training chains (seeds) per terrain         | [`MAX_CHAINS`] |
//! | bootstrap resamples (`evaluate.resamples`)  | `MAX_RESAMPLES` |
//! | physics substeps, solver iterations         | `MAX_SUBSTEPS`, `MAX_SOLVER_ITERATIONS` |
//! | threads (`--threads`)                       | [`MAX_THREADS`] |
//!
//! The files the program reads back, each through [`crate::fsio`] (a
//! regular file, read no further than its bound):
//!
//! | file                                        | limit |
//! |---------------------------------------------|-------|
//! | a spec, asset or other data file (RON)      | [`crate::ronfile::MAX_DATA_BYTES`] |
//! | a weights file (victim, adversary, checkpoint) given or imported | [`MAX_WEIGHTS_BYTES`] |
//! | any file of tensors (checkpoints included)  | [`crate::fsio::MAX_TENSORS_BYTES`] |
//! | a `.sha256` sidecar                         | [`crate::fsio::MAX_SIDECAR_BYTES`] |
//! | a CSV file (training log, records)          | [`crate::fsio::MAX_CSV_BYTES`] |
//! | a record of a run folder (stage.ron, plan.ron, manifest.ron, tables), a golden file | [`crate::fsio::MAX_RECORD_BYTES`] |
//! | an evaluation's summary.ron                 | [`crate::fsio::MAX_SUMMARY_BYTES`] |
//! | one name or id (`ckpt/latest`, a Slurm `<stage>.job`) | [`crate::fsio::MAX_NAME_BYTES`] |
//! | the end of a Slurm job's log (shown when it fails) | [`crate::fsio::MAX_LOG_TAIL_BYTES`] |
//! | `/proc/cpuinfo`, `/etc/os-release` (a run's platform.ron) | [`crate::fsio::MAX_SYSTEM_BYTES`] |

use super::{Plan, Spec};
use crate::env::EnvConfig;
use crate::rl::ppo::PpoConfig;

/// The most parallel environments of a training stage (`num_envs`, `--envs`).
pub const MAX_ENVS: usize = 4096;
/// The most rollout steps per env and iteration (`steps`, `--steps`).
pub const MAX_STEPS: usize = 100_000;
/// The most samples per iteration (envs x steps); also the rows of a benchmark batch.
pub const MAX_SAMPLES: usize = 1 << 22;
/// The most training chains (seeds) of a terrain (`seeds`).
pub const MAX_CHAINS: u32 = 64;
/// The most PPO iterations; also bounds convergence iterations and checkpoint periods.
pub const MAX_ITERATIONS: u64 = 1_000_000;
/// The most PPO epochs (passes over the rollout per iteration).
pub(crate) const MAX_EPOCHS: usize = 1000;
/// The most PPO minibatches per epoch.
pub(crate) const MAX_MINIBATCHES: usize = 1 << 16;
/// The most hidden layers of a network (`hidden`); at least one is needed.
pub(crate) const MAX_LAYERS: usize = 16;
/// The widest hidden layer.
pub(crate) const MAX_WIDTH: usize = 4096;
/// The longest episode in control steps (`env.max_steps`, a scale's `max_steps`).
pub(crate) const MAX_EPISODE_STEPS: u32 = 100_000;
/// The most evaluation episodes (`evaluate.episodes`, `--episodes`).
pub const MAX_EPISODES: usize = 100_000;
/// The most stored observation steps per evaluation (`rollout_episodes` x `max_steps`).
pub(crate) const MAX_ROLLOUT_STEPS: usize = 1 << 20;
/// The most iterations of an attack (`attack.steps`, `attack.eotpgd.iter`).
pub const MAX_ATTACK_STEPS: usize = 10_000;
/// The most values in the eps grid (`evaluate.eps`).
pub(crate) const MAX_GRID: usize = 64;
/// Bootstrap resamples of an interval (`evaluate.resamples`; default 2000).
pub(crate) const MAX_RESAMPLES: usize = 1_000_000;
/// The most physics substeps per control step (`env.substeps`).
pub(crate) const MAX_SUBSTEPS: u32 = 1000;
/// The most physics solver iterations per physics step (`env.solver_iterations`).
pub(crate) const MAX_SOLVER_ITERATIONS: usize = 1000;
/// The most worker threads (`--threads`).
pub const MAX_THREADS: usize = 1024;
/// The largest weights file read (a 2 x 128 victim is about 100 KB).
pub const MAX_WEIGHTS_BYTES: u64 = 64 << 20;

/// A value out of bounds: the field (a path of spec keys, for locating it)
/// and what is wrong.
#[derive(Debug)]
pub(crate) struct Bad {
    /// The spec keys from the top down to the field, e.g. `["victim", "ppo", "steps"]`.
    pub(crate) field: Vec<&'static str>,
    /// What is wrong, with the value and its bounds.
    pub(crate) msg: String,
}

type Check = Result<(), Bad>;

fn bad(field: &[&'static str], msg: String) -> Bad {
    Bad { field: field.to_vec(), msg }
}

/// The sizes of a learner's section `f` (the adversary's, robust Sarsa's):
/// (iterations, checkpoint_every), (num_envs, steps, epochs, minibatches)
/// and the hidden widths.
fn learner(f: &'static str, (iterations, every): (u64, u64), sizes: (usize, usize, usize, usize), h: &[usize]) -> Check {
    let (envs, steps, epochs, minibatches) = sizes;
    count(&[f, "iterations"], iterations, MAX_ITERATIONS)?;
    count(&[f, "checkpoint_every"], every, MAX_ITERATIONS)?;
    count(&[f, "num_envs"], envs, MAX_ENVS)?;
    count(&[f, "steps"], steps, MAX_STEPS)?;
    samples(&[f, "steps"], envs, steps)?;
    count(&[f, "epochs"], epochs, MAX_EPOCHS)?;
    count(&[f, "minibatches"], minibatches, MAX_MINIBATCHES)?;
    hidden(&[f, "hidden"], h)
}

/// `v` in `1..=max`.
fn count<T: PartialOrd + Copy + std::fmt::Display + From<u8>>(field: &[&'static str], v: T, max: T) -> Check {
    if v < T::from(1) || v > max {
        return Err(bad(field, format!("{} = {v} is out of bounds (1 to {max})", field.join("."))));
    }
    Ok(())
}

/// A size from 0 to `max`.
fn at_most(field: &[&'static str], v: usize, max: usize) -> Check {
    if v > max {
        return Err(bad(field, format!("{} = {v} is out of bounds (0 to {max})", field.join("."))));
    }
    Ok(())
}

/// A finite float with `ok`, described by `want`.
fn real<T: Into<f64> + Copy>(field: &[&'static str], v: T, ok: impl Fn(f64) -> bool, want: &str) -> Check {
    let x: f64 = v.into();
    if !(x.is_finite() && ok(x)) {
        return Err(bad(field, format!("{} = {x} must be finite and {want}", field.join("."))));
    }
    Ok(())
}

/// `envs x steps` samples per iteration within [`MAX_SAMPLES`].
fn samples(field: &[&'static str], envs: usize, steps: usize) -> Check {
    match envs.checked_mul(steps) {
        Some(n) if n <= MAX_SAMPLES => Ok(()),
        _ => Err(bad(field, format!("{envs} envs x {steps} steps is more than the {MAX_SAMPLES} samples an iteration may have"))),
    }
}

fn hidden(field: &[&'static str], h: &[usize]) -> Check {
    if h.is_empty() || h.len() > MAX_LAYERS {
        return Err(bad(field, format!("{} has {} layers (1 to {MAX_LAYERS})", field.join("."), h.len())));
    }
    for &w in h {
        count(field, w, MAX_WIDTH)?;
    }
    Ok(())
}

/// Every environment setting: sizes within bounds, every float finite, the
/// physics step positive.
pub(crate) fn check_env(at: &[&'static str], e: &EnvConfig) -> Check {
    let f = |name: &'static str| -> Vec<&'static str> { at.iter().copied().chain([name]).collect() };
    real(&f("dt"), e.dt, |x| x > 0.0 && x <= 0.1, "in (0, 0.1] s")?;
    count(&f("substeps"), e.substeps, MAX_SUBSTEPS)?;
    count(&f("max_steps"), e.max_steps, MAX_EPISODE_STEPS)?;
    count(&f("solver_iterations"), e.solver_iterations, MAX_SOLVER_ITERATIONS)?;
    let g = |name: &'static str| -> Vec<&'static str> { at.iter().copied().chain(["passes", name]).collect() };
    count(&g("pgs_iterations"), e.passes.pgs_iterations, MAX_SOLVER_ITERATIONS)?;
    // Zero is rapier's "none" for these two: no stabilisation pass, no CCD.
    at_most(&g("stabilization_iterations"), e.passes.stabilization_iterations, MAX_SOLVER_ITERATIONS)?;
    at_most(&g("ccd_substeps"), e.passes.ccd_substeps, MAX_SOLVER_ITERATIONS)?;
    real(&f("torque_coef"), e.torque_coef, |_| true, "a number")?;
    real(&f("velocity_coef"), e.velocity_coef, |_| true, "a number")?;
    real(&f("velocity_cap"), e.velocity_cap, |x| x > 0.0, "> 0")?;
    real(&f("reset_joint_noise"), e.reset_joint_noise, |x| x >= 0.0, ">= 0")?;
    real(&f("reset_velocity_noise"), e.reset_velocity_noise, |x| x >= 0.0, ">= 0")?;
    real(&f("contact_tolerance"), e.contact_tolerance, |x| x >= 0.0, ">= 0")?;
    real(&f("base_clearance"), e.base_clearance, |x| x >= 0.0, ">= 0")?;
    Ok(())
}

/// Every PPO setting of a learner (sizes and floats; the learning-rate
/// order is [`PpoConfig::validate`]'s).
pub(crate) fn check_ppo(at: &[&'static str], p: &PpoConfig) -> Check {
    let f = |name: &'static str| -> Vec<&'static str> { at.iter().copied().chain([name]).collect() };
    count(&f("num_envs"), p.num_envs, MAX_ENVS)?;
    count(&f("steps"), p.steps, MAX_STEPS)?;
    samples(&f("steps"), p.num_envs, p.steps)?;
    count(&f("epochs"), p.epochs, MAX_EPOCHS)?;
    count(&f("minibatches"), p.minibatches, MAX_MINIBATCHES)?;
    hidden(&f("hidden"), &p.hidden)?;
    real(&f("clip"), p.clip, |x| x > 0.0, "> 0")?;
    real(&f("gamma"), p.gamma, |x| (0.0..=1.0).contains(&x), "in [0, 1]")?;
    real(&f("lambda"), p.lambda, |x| (0.0..=1.0).contains(&x), "in [0, 1]")?;
    for (n, v) in [("lr", p.lr), ("lr_min", p.lr_min), ("lr_max", p.lr_max)] {
        real(&f(n), v, |x| x > 0.0, "> 0")?;
    }
    real(&f("lr_factor"), p.lr_factor, |x| x >= 1.0, ">= 1")?;
    if let Some(k) = p.target_kl {
        real(&f("target_kl"), k, |x| x > 0.0, "> 0")?;
    }
    real(&f("value_coef"), p.value_coef, |x| x >= 0.0, ">= 0")?;
    real(&f("entropy_coef"), p.entropy_coef, |_| true, "a number")?;
    real(&f("max_grad_norm"), p.max_grad_norm, |x| x > 0.0, "> 0")?;
    real(&f("fall_reward"), p.fall_reward, |_| true, "a number")?;
    real(&f("init_std"), p.init_std, |x| x > 0.0, "> 0")?;
    real(&f("min_std"), p.min_std, |x| x > 0.0, "> 0")?;
    real(&f("leaky_slope"), p.leaky_slope, |_| true, "a number")?;
    if let Some(c) = p.obs_clip {
        real(&f("obs_clip"), c, |x| x > 0.0, "> 0")?;
    }
    Ok(())
}

/// Every size and float of a plan (a spec at one scale, or the spec as
/// written). The field paths are the spec's.
pub(crate) fn check_plan(p: &Plan) -> Check {
    let v = &p.victim;
    count(&["victim", "iterations"], v.iterations, MAX_ITERATIONS)?;
    for c in &v.converged {
        count(&["victim", "converged"], c.iterations, MAX_ITERATIONS)?;
    }
    count(&["victim", "checkpoint_every"], v.checkpoint_every, MAX_ITERATIONS)?;
    check_env(&["victim", "env"], &v.env)?;
    check_ppo(&["victim", "ppo"], &v.ppo)?;
    let a = &p.adversary;
    count(&["adversary", "iterations"], a.iterations, MAX_ITERATIONS)?;
    count(&["adversary", "checkpoint_every"], a.checkpoint_every, MAX_ITERATIONS)?;
    check_ppo(&["adversary", "ppo"], &a.ppo)?;
    for (n, x) in [("mask_out_gain", a.mask_out_gain), ("value_out_gain", a.value_out_gain)] {
        real(&["adversary", n], x, |x| x > 0.0, "> 0")?;
    }
    for (f, spec) in [("sarl", &p.sarl), ("paad", &p.paad)] {
        if let Some(a) = spec {
            count(&[f, "iterations"], a.iterations, MAX_ITERATIONS)?;
            count(&[f, "checkpoint_every"], a.checkpoint_every, MAX_ITERATIONS)?;
            check_ppo(&[f, "ppo"], &a.ppo)?;
        }
    }
    if let Some(t) = &p.sarsa {
        learner("sarsa", (t.iterations, t.checkpoint_every), (t.num_envs, t.steps, t.epochs, t.minibatches), &t.hidden)?;
    }
    let d = &p.defense;
    count(&["defense", "iterations"], d.iterations, MAX_ITERATIONS)?;
    count(&["defense", "checkpoint_every"], d.checkpoint_every, MAX_ITERATIONS)?;
    let envs = d.num_envs.unwrap_or(v.ppo.num_envs);
    let steps = d.steps.unwrap_or(v.ppo.steps);
    count(&["defense", "num_envs"], envs, MAX_ENVS)?;
    count(&["defense", "steps"], steps, MAX_STEPS)?;
    samples(&["defense", "steps"], envs, steps)?;
    let t = &p.attack;
    count(&["attack", "steps"], t.steps, MAX_ATTACK_STEPS)?;
    count(&["attack", "eotpgd", "iter"], t.eotpgd.iter, MAX_ATTACK_STEPS)?;
    for (n, x) in [("scale", t.agmr.scale), ("p", t.agmr.p)] {
        real(&["attack", "agmr", n], x, |x| x > 0.0, "> 0")?;
    }
    let e = &p.evaluate;
    count(&["evaluate", "episodes"], e.episodes, MAX_EPISODES)?;
    count(&["evaluate", "resamples"], e.resamples, MAX_RESAMPLES)?;
    if e.rollout_episodes > e.episodes {
        return Err(bad(
            &["evaluate", "rollout_episodes"],
            format!("rollout_episodes = {} is more than the {} episodes", e.rollout_episodes, e.episodes),
        ));
    }
    if e.rollout_episodes.saturating_mul(v.env.max_steps as usize) > MAX_ROLLOUT_STEPS {
        return Err(bad(
            &["evaluate", "rollout_episodes"],
            format!("{} stored episodes of {} steps is more than {MAX_ROLLOUT_STEPS} stored steps", e.rollout_episodes, v.env.max_steps),
        ));
    }
    if e.eps.len() > MAX_GRID {
        return Err(bad(&["evaluate", "eps"], format!("{} eps values (at most {MAX_GRID})", e.eps.len())));
    }
    Ok(())
}

/// Where a scale's override of a plan field is written: the scale's field
/// name for a spec path it can override.
pub(crate) fn scale_field(field: &[&str]) -> Option<&'static str> {
    Some(match field {
        ["victim", "iterations"] => "victim_iterations",
        ["victim", "converged"] => "converged",
        ["adversary", "iterations"] => "adversary_iterations",
        ["sarl", "iterations"] => "sarl_iterations",
        ["paad", "iterations"] => "paad_iterations",
        ["sarsa", "iterations"] => "sarsa_iterations",
        ["defense", "iterations"] => "defense_iterations",
        [_, "checkpoint_every"] => "checkpoint_every",
        [_, "ppo", "num_envs"] | ["defense" | "sarsa", "num_envs"] => "num_envs",
        [_, "ppo", "steps"] | ["defense" | "sarsa", "steps"] => "steps",
        [_, "ppo", "minibatches"] | ["sarsa", "minibatches"] => "minibatches",
        ["victim", "env", "max_steps"] => "max_steps",
        ["evaluate", "episodes"] => "episodes",
        ["evaluate", "rollout_episodes"] => "rollout_episodes",
        ["evaluate", "eps"] => "eps",
        _ => return None,
    })
}

/// Whether scale `sc` sets the field a scale writes as `name`.
pub(crate) fn scale_sets(sc: &super::Scale, name: &str) -> bool {
    match name {
        "victim_iterations" => sc.victim_iterations.is_some(),
        "converged" => sc.converged.is_some(),
        "adversary_iterations" => sc.adversary_iterations.is_some(),
        "sarl_iterations" => sc.sarl_iterations.is_some(),
        "paad_iterations" => sc.paad_iterations.is_some(),
        "sarsa_iterations" => sc.sarsa_iterations.is_some(),
        "defense_iterations" => sc.defense_iterations.is_some(),
        "checkpoint_every" => sc.checkpoint_every.is_some(),
        "num_envs" => sc.num_envs.is_some(),
        "steps" => sc.steps.is_some(),
        "minibatches" => sc.minibatches.is_some(),
        "max_steps" => sc.max_steps.is_some(),
        "episodes" => sc.episodes.is_some(),
        "rollout_episodes" => sc.rollout_episodes.is_some(),
        "eps" => sc.eps.is_some(),
        _ => false,
    }
}

/// The spec as written (no scale) and at every scale.
pub(crate) fn plans(s: &Spec, name: &str) -> Vec<(Option<String>, Plan)> {
    std::iter::once((None, s.resolve_unchecked(name, "\u{0}no scale")))
        .chain(s.scales.keys().map(|k| (Some(k.clone()), s.resolve_unchecked(name, k))))
        .collect()
}
