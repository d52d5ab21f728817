//! The training loop around [`Ppo`]: seeds, a progress bar, the per-iteration
//! CSV log, checkpoints and resume. Wall-clock time appears only in the log's
//! `samples_per_s` column and the progress bar, never in a result or a hash.
//!
//! Resume: the newest complete checkpoint is loaded (weights, Adam, the
//! normaliser, lr, RNG positions, env state), the log is cut back to the
//! iterations it covers, and the run goes on; the final weights have the
//! same bits as an uninterrupted run's (tests/ppo.rs checks it).

use super::checkpoint;
use super::ppo::{IterStats, Ppo};
use super::vecenv::TrainConfig;
use super::Rollout;
use super::TrainError;
use crate::error::ConfigError;
use crate::nn::io::FileError;
use crate::seed::SeedKey;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Non-result options of a run.
#[derive(Clone, Debug, Default)]
pub struct RunOpts {
    /// Draw a progress bar on stderr (hidden anyway when it is not a terminal).
    pub progress: bool,
    /// Tests only: fail at (iteration, step) as a kill there would.
    pub stop_at: Option<(u64, usize)>,
    /// Iterations whose checkpoints are also kept, as `<out>/snapshots/iter-NNNNNN.safetensors`
    /// (a checkpoint is written there whether or not `checkpoint_every` divides it).
    pub snapshots: Vec<u64>,
    /// Progress as lines that start with this label, even on a terminal (stages running side by side).
    pub label: Option<String>,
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

/// Columns of `<out>/log.csv` that are diagnostics, not part of the training
/// curve a stage pins (`curve.csv` leaves them out): the PPO core's torque
/// RMS and clip fraction (`ppo_diagnostics`), an adversary's mask probability per dimension
/// (`MASK_P_PREFIX`) and the wall-clock throughput. The AGMR adversary's
/// `clip_frac` is the exception, a column of its row and its curve (see
/// `stage::exec::write_curve`).
pub fn is_diagnostic(column: &str) -> bool {
    [TORQUE_RMS, CLIP_FRAC, "samples_per_s"].contains(&column) || column.starts_with(MASK_P_PREFIX)
}

/// The RMS joint torque of an iteration's rollouts, a diagnostic column.
pub(crate) const TORQUE_RMS: &str = "torque_rms";

/// The fraction of PPO samples whose ratio was clipped, a diagnostic column.
pub const CLIP_FRAC: &str = "clip_frac";

/// The prefix of an adversary's mask probability columns, `mask_p_<observation name>`.
pub(crate) const MASK_P_PREFIX: &str = "mask_p_";

/// The seed-tree node of the learner of run `seed`.
pub fn learner_key(seed: u64) -> SeedKey {
    SeedKey::root(seed).child("ppo")
}

/// What the run loop needs from a learner: one iteration at a time, a log
/// row per iteration, checkpoints and the final result file. Victim PPO
/// ([`Ppo`]), the AGMR adversary (`adversary`) and the defence
/// (`defense`) all run through [`run_loop`].
pub(crate) trait Learner {
    /// Per-iteration statistics.
    type Stats;
    /// One iteration's CSV columns between `iteration` and `samples_per_s`,
    /// each name beside its value; every row has the same names.
    fn log_row(&self, stats: &Self::Stats) -> Vec<Column>;
    /// Diagnostic columns written after [`Learner::log_row`]'s (names that
    /// [`is_diagnostic`] accepts) and their values; none by default.
    fn diagnostics(&self, _stats: &Self::Stats) -> Vec<(String, String)> {
        Vec::new()
    }
    /// A short progress-bar message.
    fn progress(&self, stats: &Self::Stats) -> String;
    /// Env steps per iteration (for the samples_per_s column only).
    fn samples_per_iteration(&self) -> usize;
    /// One iteration; `stop_at` (tests only) fails at that step as a kill would.
    fn iterate<R: Rollout>(&mut self, env: &mut R, stop_at: Option<usize>) -> Result<Self::Stats, TrainError>;
    /// Writes a checkpoint after `iteration` iterations (with its sidecar); returns its sha256.
    fn save_checkpoint(&self, path: &Path, iteration: u64, env_state: Vec<u64>) -> Result<String, TrainError>;
    /// Restores a checkpoint into this learner (built fresh from the same
    /// config and seed); returns the iterations completed and the envs' state.
    fn load_checkpoint(&mut self, path: &Path) -> Result<(u64, Vec<u64>), TrainError>;
    /// The name of the trained result's file in the output folder.
    fn result_file(&self) -> &'static str;
    /// Writes the trained result (at `result_file` in the output folder); returns its sha256.
    fn save_result(&self, path: &Path) -> Result<String, TrainError>;
    /// Hash of the learner's result (weights and statistics).
    fn hash(&self) -> String;
}

/// One log column: its name in the header, its value as the row writes it.
pub(crate) type Column = (&'static str, String);

/// The columns of a PPO iteration, as every learner on the PPO core logs them.
pub(crate) fn ppo_columns(s: &IterStats) -> Vec<Column> {
    vec![
        ("reward_per_step", format!("{:.6}", s.reward_per_step)),
        ("vx", format!("{:.6}", s.vx)),
        ("falls", format!("{}", s.falls)),
        ("episode_len", format!("{:.3}", s.episode_len)),
        ("kl", format!("{:.6e}", s.kl)),
        ("lr", format!("{:.6e}", s.lr)),
        ("std", format!("{:.6}", s.std)),
        ("value_loss", format!("{:.6e}", s.value_loss)),
        ("surrogate_loss", format!("{:.6e}", s.surrogate_loss)),
    ]
}

/// The diagnostics of a PPO iteration, as every learner on the PPO core logs
/// them after its row: outside the pinned curve, since the curves of the
/// victim, SA-RL, PA-AD and the defence were pinned before they were logged.
pub(crate) fn ppo_diagnostics(s: &IterStats) -> Vec<(String, String)> {
    vec![(TORQUE_RMS.into(), format!("{:.4}", s.torque_rms)), (CLIP_FRAC.into(), format!("{:.6}", s.clip_frac))]
}

impl Learner for Ppo {
    type Stats = IterStats;
    fn log_row(&self, stats: &IterStats) -> Vec<Column> {
        ppo_columns(stats)
    }
    fn diagnostics(&self, stats: &IterStats) -> Vec<(String, String)> {
        ppo_diagnostics(stats)
    }
    fn progress(&self, stats: &IterStats) -> String {
        format!("r/step {:.3}  vx {:.2}  falls {}", stats.reward_per_step, stats.vx, stats.falls)
    }
    fn samples_per_iteration(&self) -> usize {
        self.cfg.num_envs * self.cfg.steps
    }
    fn iterate<R: Rollout>(&mut self, env: &mut R, stop_at: Option<usize>) -> Result<IterStats, TrainError> {
        self.iterate_with(env, &mut super::ppo::Plain, stop_at)
    }
    fn save_checkpoint(&self, path: &Path, iteration: u64, env_state: Vec<u64>) -> Result<String, TrainError> {
        checkpoint::save(path, self, iteration, env_state)
    }
    fn load_checkpoint(&mut self, path: &Path) -> Result<(u64, Vec<u64>), TrainError> {
        checkpoint::load_into(path, self)
    }
    fn result_file(&self) -> &'static str {
        "policy.safetensors"
    }
    fn save_result(&self, path: &Path) -> Result<String, TrainError> {
        self.agent.save(path, &self.cfg)
    }
    fn hash(&self) -> String {
        self.agent.hash()
    }
}

/// What `run_loop` produced.
#[derive(Clone, Debug)]
pub struct LoopSummary<S> {
    /// Iterations completed.
    pub iterations: u64,
    /// `Learner::hash` at the end.
    pub weights_hash: String,
    /// `<out>/<result name>`.
    pub result_path: PathBuf,
    /// sha256 of that file.
    pub result_sha256: String,
    /// The last iteration's statistics (None if nothing ran).
    pub(crate) last: Option<S>,
    /// Iteration the run resumed from (0 for a fresh run).
    pub resumed_from: u64,
}

/// Trains on `env` into `out` with the seed, iterations, checkpoint period
/// and PPO settings of `cfg` (`cfg.terrain` and `cfg.env` say how
/// [`super::vecenv::train`] builds its envs; here `env` is taken as given);
/// with `resume`, continues from the newest checkpoint there (a fresh start
/// if there is none). Without `resume`, a folder that already holds
/// checkpoints is an error, not overwritten.
pub fn run<R: Rollout>(env: &mut R, cfg: &TrainConfig, out: &Path, resume: bool, opts: &RunOpts) -> Result<TrainSummary, TrainError> {
    run_from(env, cfg, None, out, resume, opts)
}

/// [`run`], starting from the weights and normaliser of `init` instead of a
/// fresh initialisation (a fresh optimiser either way); a resumed run takes
/// everything from its checkpoint.
pub(crate) fn run_from<R: Rollout>(
    env: &mut R,
    cfg: &TrainConfig,
    init: Option<&super::ppo::Agent>,
    out: &Path,
    resume: bool,
    opts: &RunOpts,
) -> Result<TrainSummary, TrainError> {
    let mut ppo = Ppo::new(&cfg.ppo, env.obs_dim(), env.act_dim(), &learner_key(cfg.seed))?;
    if let Some(a) = init {
        let names = |ps: Vec<&crate::nn::mlp::Param>| ps.iter().map(|p| (p.name.clone(), p.shape.clone())).collect::<Vec<_>>();
        if names(a.params()) != names(ppo.agent.params()) {
            return Err(TrainError::Mismatch("the initial weights do not match the PPO config's network shapes".into()));
        }
        ppo.agent = a.clone();
    }
    let s = run_loop(&mut ppo, env, cfg.iterations, cfg.checkpoint_every, out, resume, opts)?;
    Ok(TrainSummary {
        iterations: s.iterations,
        weights_hash: s.weights_hash,
        policy_path: s.result_path,
        policy_sha256: s.result_sha256,
        last: s.last,
        resumed_from: s.resumed_from,
    })
}

/// The loop behind every training stage: resume (the newest checkpoint in
/// `out` when `resume`; an error if `out` holds one and not `resume`), then
/// iterations up to `iterations` with a progress bar, one `log.csv` row each
/// and a checkpoint every `checkpoint_every` and after the last, then the
/// learner's result file in `out`. Wall-clock time appears only in the log's
/// last column and the bar.
pub(crate) fn run_loop<L: Learner, R: Rollout>(
    learner: &mut L,
    env: &mut R,
    iterations: u64,
    checkpoint_every: u64,
    out: &Path,
    resume: bool,
    opts: &RunOpts,
) -> Result<LoopSummary<L::Stats>, TrainError> {
    // A snapshot past the end would never be written, and nothing would say so.
    if let Some(s) = opts.snapshots.iter().find(|&&s| s == 0 || s > iterations) {
        return Err(ConfigError(format!("a snapshot after iteration {s}: the training runs iterations 1 to {iterations}")).into());
    }
    std::fs::create_dir_all(out).map_err(FileError::io("create", out))?;
    if checkpoint_every == 0 {
        return Err(ConfigError("checkpoint_every must be positive".into()).into());
    }

    let mut start = 0u64;
    match checkpoint::latest(out)? {
        Some(p) if resume => {
            let (it, env_state) = learner.load_checkpoint(&p)?;
            env.restore_state(&env_state).map_err(|source| TrainError::RestoringEnvs { checkpoint: p.clone(), source })?;
            start = it;
        }
        Some(p) => return Err(TrainError::AlreadyRun { out: out.to_path_buf(), checkpoint: p }),
        None => {}
    }
    let log_path = out.join("log.csv");
    let mut header = String::from("iteration");
    let mut names: Vec<&'static str> = Vec::new();
    let mut log = None;

    let mut progress = Progress::new(opts.progress, opts.label.clone(), start, iterations);
    let mut last = None;
    for it in start..iterations {
        let t0 = Instant::now();
        let stop = opts.stop_at.filter(|s| s.0 == it).map(|s| s.1);
        let stats = learner.iterate(env, stop).map_err(|e| TrainError::Iteration { iteration: it, source: Box::new(e) })?;
        let sps = learner.samples_per_iteration() as f64 / t0.elapsed().as_secs_f64();
        let diagnostics = learner.diagnostics(&stats);
        let columns = learner.log_row(&stats);
        let log = match &mut log {
            Some(f) => f,
            None => {
                // The header is known once the first row's columns and diagnostics are.
                for (name, _) in &columns {
                    header.push(',');
                    header.push_str(name);
                    names.push(name);
                }
                for (name, _) in &diagnostics {
                    debug_assert!(is_diagnostic(name), "{name} is not a diagnostic column");
                    header.push(',');
                    header.push_str(name);
                }
                header.push_str(",samples_per_s");
                log.insert(open_log(&log_path, &header, start)?)
            }
        };
        debug_assert!(columns.iter().map(|c| c.0).eq(names.iter().copied()), "iteration {it}: not the header's log columns");
        let mut row = it.to_string();
        for (_, value) in &columns {
            row.push(',');
            row.push_str(value);
        }
        let extra: String = diagnostics.iter().map(|(_, v)| format!(",{v}")).collect();
        writeln!(log, "{row}{extra},{sps:.1}").and_then(|_| log.flush()).map_err(FileError::io("write", &log_path))?;
        let done = it + 1;
        progress.update(done, sps, &learner.progress(&stats));
        let snapshot = opts.snapshots.contains(&done);
        if done % checkpoint_every == 0 || done == iterations || snapshot {
            let state = env.save_state();
            let p = checkpoint::commit_with(out, done, |p| learner.save_checkpoint(p, done, state))?;
            if snapshot {
                checkpoint::keep(out, &p)?;
            }
        }
        last = Some(stats);
    }
    progress.finish();
    let result_path = out.join(learner.result_file());
    let result_sha256 = learner.save_result(&result_path)?;
    Ok(LoopSummary {
        iterations: iterations.max(start),
        weights_hash: learner.hash(),
        result_path,
        result_sha256,
        last,
        resumed_from: start,
    })
}

/// Runs `f` on a rayon pool of `threads` threads (at least one), where the
/// envs step and the learner's matmuls split; the bits do not depend on `threads`.
pub(crate) fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> Result<T, TrainError> + Send) -> Result<T, TrainError> {
    rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build()?.install(f)
}

/// How often a training loop whose stderr is not a terminal prints a progress line.
const LINE_EVERY: Duration = Duration::from_secs(30);

/// Progress of a training loop on stderr: indicatif's bar on a terminal;
/// elsewhere (a log file, CI, a batch job) a line after the first iteration,
/// then every [`LINE_EVERY`], and after the last.
enum Progress {
    Hidden,
    Bar(indicatif::ProgressBar),
    Lines { label: String, start: u64, total: u64, t0: Instant, last: Instant },
}

impl Progress {
    fn new(show: bool, label: Option<String>, start: u64, total: u64) -> Self {
        use std::io::IsTerminal;
        if !show {
            return Progress::Hidden;
        }
        if label.is_some() || !std::io::stderr().is_terminal() {
            let now = Instant::now();
            let label = label.map_or(String::new(), |l| format!("{l}: "));
            return Progress::Lines { label, start, total, t0: now, last: now };
        }
        let b = indicatif::ProgressBar::new(total);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} it  {elapsed_precise} (eta {eta})  {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_position(start);
        Progress::Bar(b)
    }

    /// `done` iterations are finished, the last at `sps` samples/s.
    fn update(&mut self, done: u64, sps: f64, msg: &str) {
        match self {
            Progress::Hidden => {}
            Progress::Bar(b) => {
                b.set_message(msg.to_string());
                b.set_position(done);
            }
            Progress::Lines { label, start, total, t0, last } => {
                let first = done == *start + 1;
                if !(first || done == *total || last.elapsed() >= LINE_EVERY) {
                    return;
                }
                *last = Instant::now();
                let elapsed = t0.elapsed().as_secs_f64();
                let left = elapsed / (done - *start) as f64 * (*total - done) as f64;
                eprintln!(
                    "  {label}iteration {done}/{total}  {sps:.0} samples/s  elapsed {}  left ~{}  {msg}",
                    human_duration(elapsed),
                    human_duration(left)
                );
            }
        }
    }

    fn finish(self) {
        if let Progress::Bar(b) = self {
            b.finish_and_clear();
        }
    }
}

/// "42 s", "17 min", "3.2 h", "4.5 days".
pub fn human_duration(s: f64) -> String {
    match s {
        s if s < 90.0 => format!("{s:.0} s"),
        s if s < 5400.0 => format!("{:.0} min", s / 60.0),
        s if s < 48.0 * 3600.0 => format!("{:.1} h", s / 3600.0),
        s => format!("{:.1} days", s / 86400.0),
    }
}

/// Opens the log for appending, keeping the header and the rows of
/// iterations before `start` (rows of an interrupted iteration are dropped).
/// A log begun by an older build may lack diagnostic columns that this one
/// writes: its rows are rewritten under `header`, column by name, with an
/// empty cell where they have no value.
fn open_log(path: &Path, header: &str, start: u64) -> Result<std::fs::File, FileError> {
    let mut keep = String::from(header);
    keep.push('\n');
    if start > 0 {
        if let Ok(old) = crate::fsio::read_own_text(path, crate::fsio::MAX_CSV_BYTES, "training log") {
            let mut lines = old.lines();
            let was: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
            let names: Vec<&str> = header.split(',').collect();
            for line in lines {
                let it: Option<u64> = line.split(',').next().and_then(|s| s.parse().ok());
                if !matches!(it, Some(i) if i < start) {
                    continue;
                }
                if was == names {
                    keep.push_str(line);
                } else {
                    let cells: Vec<&str> = line.split(',').collect();
                    let cell = |n: &&str| was.iter().position(|w| w == n).and_then(|i| cells.get(i)).copied().unwrap_or("");
                    keep.push_str(&names.iter().map(cell).collect::<Vec<_>>().join(","));
                }
                keep.push('\n');
            }
        }
    }
    crate::nn::io::write_atomic(path, keep.as_bytes())?;
    std::fs::OpenOptions::new().append(true).open(path).map_err(FileError::io("open", path))
}
