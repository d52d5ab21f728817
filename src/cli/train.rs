//! `repro train` and `repro eval`.

use agmr_repro::eval::{self, Controller};
use agmr_repro::env::EnvBuilder;
use agmr_repro::rl::ppo::Agent;
use agmr_repro::rl::vecenv::{train, TrainConfig};
use agmr_repro::seed::SeedKey;
use agmr_repro::terrain::TerrainKind;
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct TrainArgs {
    #[arg(long, value_enum)]
    terrain: TerrainKind,
    #[arg(long)]
    iterations: Option<u64>,
    /// Parallel environments (default: the PPO config's 100).
    #[arg(long)]
    envs: Option<usize>,
    /// Steps per env per iteration (default 400).
    #[arg(long)]
    steps: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value = "runs/train")]
    out: PathBuf,
    /// Continue from the newest checkpoint in --out.
    #[arg(long)]
    resume: bool,
    #[arg(long)]
    checkpoint_every: Option<u64>,
    #[arg(long)]
    threads: Option<usize>,
}

pub fn train_cmd(a: TrainArgs) -> anyhow::Result<()> {
    let mut cfg = TrainConfig { seed: a.seed, terrain: a.terrain, ..TrainConfig::default() };
    if let Some(n) = a.iterations {
        cfg.iterations = n;
    }
    if let Some(n) = a.envs {
        cfg.ppo.num_envs = n;
    }
    if let Some(n) = a.steps {
        cfg.ppo.steps = n;
    }
    if let Some(n) = a.checkpoint_every {
        cfg.checkpoint_every = n;
    }
    let s = train(&cfg, &a.out, a.resume, super::threads(a.threads)).context("training stage")?;
    println!("(");
    println!("    iterations: {},", s.iterations);
    println!("    resumed_from: {},", s.resumed_from);
    println!("    weights_hash: \"{}\",", s.weights_hash);
    println!("    policy: \"{}\",", s.policy_path.display());
    println!("    policy_sha256: \"{}\",", s.policy_sha256);
    println!(")");
    Ok(())
}

#[derive(Args)]
pub struct EvalArgs {
    /// Victim weights (safetensors written by `repro train`).
    #[arg(long)]
    victim: PathBuf,
    #[arg(long, value_enum)]
    terrain: TerrainKind,
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long)]
    threads: Option<usize>,
}

/// The victim's deterministic (mean) action on clean observations.
struct Clean<'a>(&'a Agent);

impl Controller for Clean<'_> {
    fn act(&mut self, obs: &[f32], _: &[usize]) -> anyhow::Result<Vec<f32>> {
        Ok(self.0.act(obs))
    }
}

pub fn eval_cmd(a: EvalArgs) -> anyhow::Result<()> {
    let (agent, _) = Agent::load(&a.victim).with_context(|| format!("loading the victim {}", a.victim.display()))?;
    let root = SeedKey::root(a.seed);
    let builder = EnvBuilder::new(a.terrain, &root.child("terrain"));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(super::threads(a.threads)).build()?;
    let s = eval::evaluate(&builder, a.episodes, &root.child("eval"), &pool, &mut Clean(&agent), None)
        .context("evaluation stage")?;
    println!("(");
    println!("    terrain: \"{}\",", a.terrain);
    println!("    attack: \"none\",");
    println!("    episodes: {},", s.episodes);
    println!("    reward_mean: {:.6},", s.reward_mean);
    println!("    reward_std: {:.6},", s.reward_std);
    println!("    velocity_mean: {:.6},", s.velocity_mean);
    println!("    velocity_std: {:.6},", s.velocity_std);
    println!("    falls: {},", s.falls);
    println!(")");
    Ok(())
}
