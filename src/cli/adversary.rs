//! `repro train-adversary` and `repro defend`.

use agmr_repro::defense::{defend, DefenseConfig};
use agmr_repro::rl::adversary::{train_adversary, AdversaryConfig};
use agmr_repro::rl::train::RunOpts;
use agmr_repro::terrain::TerrainKind;
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct TrainAdversaryArgs {
    /// Victim weights (policy.safetensors of `repro train`, or one of its checkpoints).
    #[arg(long)]
    victim: PathBuf,
    #[arg(long, value_enum)]
    terrain: TerrainKind,
    /// PPO iterations (default 2000: the paper's "2x10^3 steps").
    #[arg(long)]
    iterations: Option<u64>,
    /// Parallel environments (default 100).
    #[arg(long)]
    envs: Option<usize>,
    /// Steps per env per iteration (default 400).
    #[arg(long)]
    steps: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value = "runs/adversary")]
    out: PathBuf,
    /// Continue from the newest checkpoint in --out.
    #[arg(long)]
    resume: bool,
    #[arg(long)]
    checkpoint_every: Option<u64>,
    #[arg(long)]
    threads: Option<usize>,
}

pub fn train_adversary_cmd(a: TrainAdversaryArgs) -> anyhow::Result<()> {
    let mut cfg = AdversaryConfig { seed: a.seed, terrain: a.terrain, ..AdversaryConfig::default() };
    if let Some(n) = a.iterations {
        cfg.iterations = n;
    }
    if let Some(n) = a.envs {
        cfg.num_envs = n;
    }
    if let Some(n) = a.steps {
        cfg.steps = n;
    }
    if let Some(n) = a.checkpoint_every {
        cfg.checkpoint_every = n;
    }
    let victim = super::train::load_victim(&a.victim)?;
    let opts = RunOpts { progress: true, stop_at: None };
    let s = train_adversary(&cfg, victim, &a.out, a.resume, super::threads(a.threads), &opts).context("adversary training stage")?;
    println!("(");
    println!("    iterations: {},", s.iterations);
    println!("    resumed_from: {},", s.resumed_from);
    println!("    weights_hash: \"{}\",", s.weights_hash);
    println!("    adversary: \"{}\",", s.result_path.display());
    println!("    adversary_sha256: \"{}\",", s.result_sha256);
    println!(")");
    Ok(())
}

#[derive(Args)]
pub struct DefendArgs {
    /// Victim weights (policy.safetensors of `repro train`).
    #[arg(long)]
    victim: PathBuf,
    /// Trained adversary (adversary.safetensors of `repro train-adversary`).
    #[arg(long)]
    adversary: PathBuf,
    #[arg(long, value_enum)]
    terrain: TerrainKind,
    /// PPO iterations (default 200: the paper's "2x10^2 steps").
    #[arg(long)]
    iterations: Option<u64>,
    /// Parallel environments (default: the victim's).
    #[arg(long)]
    envs: Option<usize>,
    /// Steps per env per iteration (default: the victim's).
    #[arg(long)]
    steps: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value = "runs/defend")]
    out: PathBuf,
    /// Continue from the newest checkpoint in --out.
    #[arg(long)]
    resume: bool,
    #[arg(long)]
    checkpoint_every: Option<u64>,
    #[arg(long)]
    threads: Option<usize>,
}

pub fn defend_cmd(a: DefendArgs) -> anyhow::Result<()> {
    let mut cfg = DefenseConfig { seed: a.seed, terrain: a.terrain, num_envs: a.envs, steps: a.steps, ..DefenseConfig::default() };
    if let Some(n) = a.iterations {
        cfg.iterations = n;
    }
    if let Some(n) = a.checkpoint_every {
        cfg.checkpoint_every = n;
    }
    let opts = RunOpts { progress: true, stop_at: None };
    let s = defend(&cfg, &a.victim, &a.adversary, &a.out, a.resume, super::threads(a.threads), &opts).context("defence stage")?;
    println!("(");
    println!("    iterations: {},", s.iterations);
    println!("    resumed_from: {},", s.resumed_from);
    println!("    weights_hash: \"{}\",", s.weights_hash);
    println!("    policy: \"{}\",", s.result_path.display());
    println!("    policy_sha256: \"{}\",", s.result_sha256);
    println!(")");
    Ok(())
}
