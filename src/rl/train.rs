//! The training loop around [`Ppo`]: seeds, a progress bar, the per-iteration
//! CSV log, checkpoints and resume. Wall-clock time appears only in the log's
//! `samples_per_s` column and the progress bar, never in a result or a hash.
//!
//! Resume: the newest complete checkpoint is loaded (weights, Adam, the
//! normaliser, lr, RNG positions, env state), the log is cut back to the
//! iterations it covers, and the run goes on; the final weights have the
//! same bits as an uninterrupted run's (tests/ppo.rs checks it).

use super::checkpoint;
use super::ppo::{IterStats, Ppo, PpoConfig};
use super::Rollout;
use crate::seed::SeedKey;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The learner's part of a training run (the env's part lives with the env).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Master seed; the learner uses the seed tree's `ppo` child.
    pub seed: u64,
    /// PPO iterations in total.
    pub iterations: u64,
    /// Checkpoint every this many iterations (and always after the last).
    pub checkpoint_every: u64,
    /// PPO settings.
    pub ppo: PpoConfig,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig { seed: 0, iterations: 1000, checkpoint_every: 10, ppo: PpoConfig::default() }
    }
}

/// Non-result options of a run.
#[derive(Clone, Debug, Default)]
pub struct RunOpts {
    /// Draw a progress bar on stderr (hidden anyway when it is not a terminal).
    pub progress: bool,
    /// Tests only: fail at (iteration, step) as a kill there would.
    pub stop_at: Option<(u64, usize)>,
}

/// What a finished run produced.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    /// Iterations completed.
    pub iterations: u64,
    /// [`super::ppo::Agent::hash`] of the final agent.
    pub weights_hash: String,
    /// `<out>/policy.safetensors`.
    pub policy_path: PathBuf,
    /// sha256 of that file.
    pub policy_sha256: String,
    /// The last iteration's statistics (None if nothing ran).
    pub last: Option<IterStats>,
    /// Iteration the run resumed from (0 for a fresh run).
    pub resumed_from: u64,
}

/// The header of `<out>/log.csv`.
pub const LOG_HEADER: &str = "iteration,reward_per_step,vx,falls,episode_len,kl,lr,std,value_loss,surrogate_loss,samples_per_s";

/// The seed-tree node of the learner of run `seed`.
pub fn learner_key(seed: u64) -> SeedKey {
    SeedKey::root(seed).child("ppo")
}

/// Trains on `env` into `out`; with `resume`, continues from the newest
/// checkpoint there (a fresh start if there is none). Without `resume`, a
/// folder that already holds checkpoints is an error, not overwritten.
pub fn run<R: Rollout>(env: &mut R, cfg: &RunConfig, out: &Path, resume: bool, opts: &RunOpts) -> Result<TrainSummary> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    if cfg.checkpoint_every == 0 {
        bail!("checkpoint_every must be positive");
    }
    let mut ppo = Ppo::new(&cfg.ppo, env.obs_dim(), env.act_dim(), &learner_key(cfg.seed))?;
    let mut start = 0u64;
    match checkpoint::latest(out)? {
        Some(p) if resume => {
            let (it, env_state) = checkpoint::load_into(&p, &mut ppo)?;
            env.restore_state(&env_state).with_context(|| format!("restoring the envs from {}", p.display()))?;
            start = it;
        }
        Some(p) => bail!("{} already holds a run (checkpoint {}); resume it or use another folder", out.display(), p.display()),
        None => {}
    }
    let log_path = out.join("log.csv");
    let mut log = open_log(&log_path, start)?;

    let bar = if opts.progress {
        let b = indicatif::ProgressBar::new(cfg.iterations);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} it  {elapsed_precise} (eta {eta})  {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_position(start);
        b
    } else {
        indicatif::ProgressBar::hidden()
    };

    let mut last = None;
    for it in start..cfg.iterations {
        let t0 = Instant::now();
        let stop = opts.stop_at.filter(|s| s.0 == it).map(|s| s.1);
        let stats = ppo.iterate(env, stop).with_context(|| format!("iteration {it}"))?;
        let sps = (cfg.ppo.num_envs * cfg.ppo.steps) as f64 / t0.elapsed().as_secs_f64();
        writeln!(
            log,
            "{it},{:.6},{:.6},{},{:.3},{:.6e},{:.6e},{:.6},{:.6e},{:.6e},{:.1}",
            stats.reward_per_step,
            stats.vx,
            stats.falls,
            stats.episode_len,
            stats.kl,
            stats.lr,
            stats.std,
            stats.value_loss,
            stats.surrogate_loss,
            sps
        )
        .and_then(|_| log.flush())
        .with_context(|| format!("cannot write {}", log_path.display()))?;
        bar.set_message(format!("r/step {:.3}  vx {:.2}  falls {}", stats.reward_per_step, stats.vx, stats.falls));
        bar.inc(1);
        let done = it + 1;
        if done % cfg.checkpoint_every == 0 || done == cfg.iterations {
            checkpoint::commit(out, &ppo, done, env.save_state())?;
        }
        last = Some(stats);
    }
    bar.finish_and_clear();
    let policy_path = out.join("policy.safetensors");
    let policy_sha256 = ppo.agent.save(&policy_path, &cfg.ppo)?;
    Ok(TrainSummary {
        iterations: cfg.iterations.max(start),
        weights_hash: ppo.agent.hash(),
        policy_path,
        policy_sha256,
        last,
        resumed_from: start,
    })
}

/// Opens the log for appending, keeping the header and the rows of
/// iterations before `start` (rows of an interrupted iteration are dropped).
fn open_log(path: &Path, start: u64) -> Result<std::fs::File> {
    let mut keep = String::from(LOG_HEADER);
    keep.push('\n');
    if start > 0 {
        if let Ok(old) = std::fs::read_to_string(path) {
            for line in old.lines().skip(1) {
                let it: Option<u64> = line.split(',').next().and_then(|s| s.parse().ok());
                if matches!(it, Some(i) if i < start) {
                    keep.push_str(line);
                    keep.push('\n');
                }
            }
        }
    }
    crate::nn::io::write_atomic(path, keep.as_bytes())?;
    std::fs::OpenOptions::new().append(true).open(path).with_context(|| format!("cannot open {}", path.display()))
}
