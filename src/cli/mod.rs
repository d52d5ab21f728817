//! Subcommands. Each parses its arguments with clap and prints RON.

// The doc comments here are clap's help text, written for a terminal
// (`runs/<spec>-<scale>`), not rustdoc's HTML.
#![allow(rustdoc::invalid_html_tags)]

/// `println!` that hands a failed write back as an error instead of
/// panicking: a reader that closes the pipe early (`repro diff A B | head -1`)
/// ends the command quietly with exit code 0 (`main`).
macro_rules! outln {
    () => {
        ::std::io::Write::write_all(&mut ::std::io::stdout().lock(), b"\n")?
    };
    ($($arg:tt)*) => {
        ::std::io::Write::write_fmt(&mut ::std::io::stdout().lock(), format_args!("{}\n", format_args!($($arg)*)))?
    };
}

mod adversary;
mod bench;
mod bounds;
mod docs;
mod golden;
mod physics;
mod report;
mod run;
mod sim;
mod train;

use agmr_repro::terrain::TerrainKind;
use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(name = "repro", version, about = "Bit-exact reproduction of the AGMR paper's experiments")]
pub struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Roll out a fixed policy in the simulator and print trajectory statistics and hash.
    Sim(sim::SimArgs),
    /// Train a PPO victim (checkpoints, CSV log, bit-exact --resume).
    Train(train::TrainArgs),
    /// Evaluate a victim: R, V, F over seeded episodes.
    Eval(train::EvalArgs),
    /// Train the AGMR adversary against a frozen victim (checkpoints, CSV log, bit-exact --resume).
    TrainAdversary(adversary::TrainAdversaryArgs),
    /// Train the SA-RL adversary (a learned perturbation in the eps-ball) against a frozen victim.
    TrainSarl(adversary::TrainSarlArgs),
    /// Train PA-AD's director (a direction in the victim's action space, realised by gradient steps) against a frozen victim.
    TrainPaad(adversary::TrainPaadArgs),
    /// Fit robust Sarsa's Q function of a frozen victim (TD on its rollouts, smooth in the action), for the sarsa attack.
    TrainSarsa(adversary::TrainSarsaArgs),
    /// Fine-tune a victim under a trained AGMR adversary's attack (the paper's defence).
    Defend(adversary::DefendArgs),
    /// Run a spec (specs/*.ron): every stage, content-addressed, into a run folder.
    Run(run::RunArgs),
    /// Compute one stage of a planned run folder (what each Slurm job runs): its inputs must be stored and verify.
    Stage(run::StageArgs),
    /// Compare two run folders: "identical", or the first divergence.
    Diff(run::DiffArgs),
    /// Audit a run folder: every sha256, every stage key, and evaluation and render stages re-executed bit for bit.
    Audit(run::AuditArgs),
    /// Write a run folder's HTML page: claims, tables, figures, each stage's key, hashes and time, platform, plan, audit.
    Report(report::ReportArgs),
    /// Write the policy of a training checkpoint as a victim file.
    Export(train::ExportArgs),
    /// Copy a finished run's trained victims, adversaries, defences and controls out as committed files; print the scale entries that import them.
    Publish(run::PublishArgs),
    /// Write the documentation's tables and hashes from the goldens (REPRODUCE.md, docs/results.md); --check compares.
    Docs(docs::DocsArgs),
    /// Draw training curves (columns of log.csv files, means over windows of iterations) as SVG or PNG.
    Curves(train::CurvesArgs),
    /// Measure throughput.
    #[command(subcommand)]
    Bench(BenchCmd),
}

#[derive(Subcommand)]
enum BenchCmd {
    /// Control steps per second of the simulator under v3 and the candidate solver setting: one env on one thread, and E envs on T threads.
    Sim(sim::BenchSimArgs),
    /// GFLOP/s of our portable matmul vs dfdx's gemm path on the network's shapes (one thread).
    Nn(bench::BenchNnArgs),
    /// Perturbations per second of every attack against a 2x128 victim.
    Attacks(bench::BenchAttacksArgs),
    /// Where a victim PPO iteration's time goes under v3 and the candidate physics: envs, policy, learner; medians of iterations.
    Ppo(bench::BenchPpoArgs),
    /// Where an AGMR adversary iteration's time goes under v3 and the candidate physics: envs, victim and attack, learner.
    Adversary(bench::BenchAdversaryArgs),
    /// Candidate solver settings beside rapier's defaults: speed, joint drift, penetration, gait.
    Physics(physics::BenchPhysicsArgs),
    /// Milliseconds to build one terrain instance, as each episode's reset does on hill and obstacle.
    Terrain(bench::BenchTerrainArgs),
}

/// Threads to use: the flag, or every core (at most `limits::MAX_THREADS`).
pub fn threads(flag: Option<usize>) -> usize {
    let max = agmr_repro::spec::limits::MAX_THREADS;
    flag.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).clamp(1, max)
}

impl TrainingArgs {
    /// `--resume`, which needs a checkpoint in `--out` to resume from: the
    /// library starts afresh without one (a killed stage's folder may have
    /// none yet), but a user who asks to resume a folder that holds none
    /// has named the wrong one.
    fn resume(&self) -> anyhow::Result<bool> {
        if self.resume && agmr_repro::rl::checkpoint::latest(&self.out)?.is_none() {
            anyhow::bail!(
                "--resume: {} holds no checkpoint (no ckpt/latest) to resume from; leave --resume out to start a training",
                self.out.display()
            );
        }
        Ok(self.resume)
    }

    /// The run options of a training command: progress on, `--snapshots`.
    fn opts(&self) -> agmr_repro::rl::train::RunOpts {
        agmr_repro::rl::train::RunOpts { progress: true, snapshots: self.snapshots.clone(), ..Default::default() }
    }

    /// Writes the given `--iterations`, `--envs`, `--steps` and
    /// `--checkpoint-every` over a training's settings, then checks them.
    fn set(&self, iterations: &mut u64, envs: &mut usize, steps: &mut usize, checkpoint_every: &mut u64) -> anyhow::Result<()> {
        *iterations = self.iterations.unwrap_or(*iterations);
        *envs = self.envs.unwrap_or(*envs);
        *steps = self.steps.unwrap_or(*steps);
        *checkpoint_every = self.checkpoint_every.unwrap_or(*checkpoint_every);
        self.check(*envs, *steps)
    }

    /// The samples per iteration of `--envs` x `--steps` (each within its
    /// own bound) must be within `limits::MAX_SAMPLES` too.
    fn check(&self, envs: usize, steps: usize) -> anyhow::Result<()> {
        let max = agmr_repro::spec::limits::MAX_SAMPLES;
        if envs.checked_mul(steps).is_none_or(|n| n > max) {
            anyhow::bail!("--envs {envs} x --steps {steps} is more than the {max} samples an iteration may have");
        }
        Ok(())
    }
}

/// The arguments every training stage takes (`train`, `train-adversary`,
/// `defend`). The help of `--iterations`, `--envs` and `--steps` and the
/// default of `--out` differ per stage: each command sets them with
/// `#[command(mut_arg(..))]`.
#[derive(Args)]
pub struct TrainingArgs {
    #[arg(long, value_enum)]
    terrain: TerrainKind,
    #[arg(long, value_parser = bounds::iterations())]
    iterations: Option<u64>,
    #[arg(long, value_parser = bounds::envs())]
    envs: Option<usize>,
    #[arg(long, value_parser = bounds::steps())]
    steps: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    // Its default comes from the command (`mut_arg`), which also makes it optional.
    #[arg(long)]
    out: PathBuf,
    /// Continue from the newest checkpoint in --out.
    #[arg(long)]
    resume: bool,
    #[arg(long, value_parser = bounds::iterations())]
    checkpoint_every: Option<u64>,
    #[arg(long, value_parser = bounds::threads())]
    threads: Option<usize>,
    /// Also keep the checkpoints after these iterations, in <out>/snapshots/ (e.g. 100,250,500).
    #[arg(long, value_delimiter = ',', value_parser = bounds::iterations())]
    snapshots: Vec<u64>,
}

/// Prints the RON summary of a training stage; `result` is the key of the
/// file it wrote (`policy` or `adversary`).
fn print_run_summary(
    iterations: u64,
    resumed_from: u64,
    weights_hash: &str,
    result: &str,
    path: &Path,
    sha256: &str,
) -> anyhow::Result<()> {
    outln!("(");
    outln!("    iterations: {iterations},");
    outln!("    resumed_from: {resumed_from},");
    outln!("    weights_hash: \"{weights_hash}\",");
    outln!("    {result}: \"{}\",", path.display());
    outln!("    {result}_sha256: \"{sha256}\",");
    outln!(")");
    Ok(())
}

/// Runs the command; Ok holds the exit code (0, or 1 for a negative answer:
/// runs that differ, a failed `--check`); an error exits 2 (`main`).
pub fn run(cli: Cli) -> anyhow::Result<i32> {
    let done = |r: anyhow::Result<()>| r.map(|()| 0);
    match cli.cmd {
        Cmd::Sim(a) => done(sim::sim(a)),
        Cmd::Train(a) => done(train::train_cmd(a)),
        Cmd::Eval(a) => done(train::eval_cmd(a)),
        Cmd::Export(a) => done(train::export_cmd(a)),
        Cmd::Publish(a) => done(run::publish_cmd(a)),
        Cmd::Curves(a) => done(train::curves_cmd(a)),
        Cmd::Docs(a) => docs::docs_cmd(a),
        Cmd::TrainAdversary(a) => done(adversary::train_adversary_cmd(a)),
        Cmd::TrainSarl(a) => done(adversary::train_sarl_cmd(a)),
        Cmd::TrainPaad(a) => done(adversary::train_paad_cmd(a)),
        Cmd::TrainSarsa(a) => done(adversary::train_sarsa_cmd(a)),
        Cmd::Defend(a) => done(adversary::defend_cmd(a)),
        Cmd::Run(a) => run::run_cmd(a),
        Cmd::Stage(a) => done(run::stage_cmd(a)),
        Cmd::Diff(a) => run::diff_cmd(a),
        Cmd::Audit(a) => run::audit_cmd(a),
        Cmd::Report(a) => report::report_cmd(a),
        Cmd::Bench(BenchCmd::Sim(a)) => done(sim::bench(a)),
        Cmd::Bench(BenchCmd::Nn(a)) => done(bench::nn(a)),
        Cmd::Bench(BenchCmd::Attacks(a)) => done(bench::attacks(a)),
        Cmd::Bench(BenchCmd::Ppo(a)) => done(bench::ppo(a)),
        Cmd::Bench(BenchCmd::Adversary(a)) => done(bench::adversary(a)),
        Cmd::Bench(BenchCmd::Physics(a)) => done(physics::bench(a)),
        Cmd::Bench(BenchCmd::Terrain(a)) => done(bench::terrain(a)),
    }
}
