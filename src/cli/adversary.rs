//! `repro train-adversary`, `repro train-sarl`, `repro train-paad`, `repro train-sarsa` and `repro defend`.

use agmr_repro::train::adversary::{train_adversary, AdversaryConfig, AdversaryTrain};
use agmr_repro::train::defense::{defend, DefenseConfig, DefenseTrain};
use agmr_repro::train::sarl::{train_sarl, Actor, SarlConfig, SarlTrain};
use agmr_repro::train::sarsa::{train_sarsa, SarsaConfig, SarsaTrain};
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

/// What SA-RL and PA-AD training share: the victim, the budget, the run.
#[derive(Args)]
#[command(
    mut_arg("iterations", |a| a.help(format!("PPO iterations (default {}, as the AGMR adversary's)", SarlTrain::default().iterations))),
    mut_arg("envs", |a| a.help(format!("Parallel environments (default {})", SarlTrain::default().ppo.num_envs))),
    mut_arg("steps", |a| a.help(format!("Steps per env per iteration (default {})", SarlTrain::default().ppo.steps))),
)]
pub struct LearnedArgs {
    /// Victim weights (policy.safetensors of `repro train`, or one of its checkpoints).
    #[arg(long, value_parser = super::bounds::weights_file())]
    victim: PathBuf,
    /// L-inf budget in normalised-observation units.
    #[arg(long, default_value_t = 0.125, value_parser = super::bounds::budget)]
    eps: f32,
    #[command(flatten)]
    run: super::TrainingArgs,
}

#[derive(Args)]
#[command(mut_arg("out", |a| a.required(false).default_value("runs/sarl")))]
pub struct TrainSarlArgs {
    #[command(flatten)]
    learned: LearnedArgs,
}

pub fn train_sarl_cmd(a: TrainSarlArgs) -> anyhow::Result<()> {
    train_learned(&a.learned, None)
}

#[derive(Args)]
#[command(mut_arg("out", |a| a.required(false).default_value("runs/paad")))]
pub struct TrainPaadArgs {
    #[command(flatten)]
    learned: LearnedArgs,
    /// The actor's sign-gradient steps per env step.
    #[arg(long, default_value_t = 10, value_parser = super::bounds::attack_steps())]
    actor_steps: usize,
    /// The actor's step as a fraction of eps.
    #[arg(long, default_value_t = 0.25, value_parser = super::bounds::budget)]
    alpha_frac: f32,
}

pub fn train_paad_cmd(a: TrainPaadArgs) -> anyhow::Result<()> {
    train_learned(&a.learned, Some(Actor { steps: a.actor_steps, alpha_frac: a.alpha_frac }))
}

/// SA-RL (no actor) or PA-AD's director against the victim of `a`.
fn train_learned(a: &LearnedArgs, actor: Option<Actor>) -> anyhow::Result<()> {
    let r = &a.run;
    let mut cfg = SarlConfig { seed: r.seed, terrain: r.terrain, eps: a.eps, actor, ..SarlConfig::default() };
    let t = &mut cfg.train;
    r.set(&mut t.iterations, &mut t.ppo.num_envs, &mut t.ppo.steps, &mut t.checkpoint_every)?;
    let victim = super::train::load_victim(&a.victim)?;
    let m = cfg.method();
    let s = train_sarl(&cfg, victim, &r.out, r.resume()?, super::threads(r.threads), &r.opts())
        .with_context(|| format!("{} training stage", m.label()))?;
    super::print_run_summary(s.iterations, s.resumed_from, &s.weights_hash, m.name(), &s.result_path, &s.result_sha256)?;
    Ok(())
}

#[derive(Args)]
#[command(
    mut_arg("iterations", |a| a.help(format!("TD iterations (default {}, as the AGMR adversary's)", SarsaTrain::default().iterations))),
    mut_arg("envs", |a| a.help(format!("Parallel environments (default {})", SarsaTrain::default().num_envs))),
    mut_arg("steps", |a| a.help(format!("Steps per env per iteration (default {})", SarsaTrain::default().steps))),
    mut_arg("out", |a| a.required(false).default_value("runs/sarsa")),
)]
pub struct TrainSarsaArgs {
    /// Victim weights (policy.safetensors of `repro train`, or one of its checkpoints).
    #[arg(long, value_parser = super::bounds::weights_file())]
    victim: PathBuf,
    /// Weight of the robustness term (SA-PPO's sarsa_reg).
    #[arg(long, default_value_t = 1.0, value_parser = super::bounds::non_negative)]
    reg: f32,
    /// Half-width of the robustness term's action box, in units of the victim's action std.
    #[arg(long, default_value_t = 0.1, value_parser = super::bounds::non_negative)]
    reg_eps: f32,
    #[command(flatten)]
    run: super::TrainingArgs,
}

/// Robust Sarsa's Q of the victim of `a`.
pub fn train_sarsa_cmd(a: TrainSarsaArgs) -> anyhow::Result<()> {
    let r = &a.run;
    let mut cfg = SarsaConfig { seed: r.seed, terrain: r.terrain, ..SarsaConfig::default() };
    (cfg.train.reg, cfg.train.reg_eps) = (a.reg, a.reg_eps);
    let t = &mut cfg.train;
    r.set(&mut t.iterations, &mut t.num_envs, &mut t.steps, &mut t.checkpoint_every)?;
    let victim = super::train::load_victim(&a.victim)?;
    let s = train_sarsa(&cfg, victim, &r.out, r.resume()?, super::threads(r.threads), &r.opts()).context("robust Sarsa training stage")?;
    super::print_run_summary(s.iterations, s.resumed_from, &s.weights_hash, "sarsa", &s.result_path, &s.result_sha256)?;
    Ok(())
}

#[derive(Args)]
#[command(
    mut_arg("iterations", |a| a.help(format!("PPO iterations (default {}: the paper's \"2x10^3 steps\")", AdversaryTrain::default().iterations))),
    mut_arg("envs", |a| a.help(format!("Parallel environments (default {})", AdversaryTrain::default().ppo.num_envs))),
    mut_arg("steps", |a| a.help(format!("Steps per env per iteration (default {})", AdversaryTrain::default().ppo.steps))),
    mut_arg("out", |a| a.required(false).default_value("runs/adversary")),
)]
pub struct TrainAdversaryArgs {
    /// Victim weights (policy.safetensors of `repro train`, or one of its checkpoints).
    #[arg(long, value_parser = super::bounds::weights_file())]
    victim: PathBuf,
    /// Not the paper: beta = sigmoid(G (r - 1/2)) instead of Eq. 10's
    /// sigmoid(r) (which keeps beta in [0.5, 0.731]); default: Eq. 10 as written.
    #[arg(long, value_name = "G", value_parser = super::bounds::finite)]
    agmr_beta_gain: Option<f32>,
    /// The units of the budget eps = 0.125 the mask is trained against:
    /// the victim's normalised observation (the paper's), or the
    /// observation's own units; `repro eval` attacks with the mask in the
    /// units it was trained in.
    #[arg(long, value_enum, default_value_t = Units::Normalised)]
    eps_units: Units,
    #[command(flatten)]
    run: super::TrainingArgs,
}

/// `--eps-units`: the budget units a mask can be trained in.
#[derive(Clone, Copy, clap::ValueEnum)]
enum Units {
    /// The victim's normalised observation.
    Normalised,
    /// The observation's own units (m, rad, m/s, ...).
    Raw,
}

pub fn train_adversary_cmd(a: TrainAdversaryArgs) -> anyhow::Result<()> {
    let r = &a.run;
    let mut cfg = AdversaryConfig { seed: r.seed, terrain: r.terrain, ..AdversaryConfig::default() };
    let t = &mut cfg.train;
    r.set(&mut t.iterations, &mut t.ppo.num_envs, &mut t.ppo.steps, &mut t.checkpoint_every)?;
    if let Some(gain) = a.agmr_beta_gain {
        cfg.attack.agmr.beta = agmr_repro::attack::agmr::BetaRule::Centered { gain };
    }
    if let Units::Raw = a.eps_units {
        cfg.attack.eps_units = agmr_repro::attack::EpsUnits::Raw;
    }
    let victim = super::train::load_victim(&a.victim)?;
    let opts = r.opts();
    let s = train_adversary(&cfg, victim, &r.out, r.resume()?, super::threads(r.threads), &opts).context("adversary training stage")?;
    super::print_run_summary(s.iterations, s.resumed_from, &s.weights_hash, "adversary", &s.result_path, &s.result_sha256)?;
    Ok(())
}

#[derive(Args)]
#[command(
    mut_arg("iterations", |a| a.help(format!("PPO iterations (default {}: the paper's \"2x10^2 steps\")", DefenseTrain::default().iterations))),
    mut_arg("envs", |a| a.help("Parallel environments (default: the victim's)")),
    mut_arg("steps", |a| a.help("Steps per env per iteration (default: the victim's)")),
    mut_arg("out", |a| a.required(false).default_value("runs/defend")),
)]
pub struct DefendArgs {
    /// Victim weights (policy.safetensors of `repro train`).
    #[arg(long, value_parser = super::bounds::weights_file())]
    victim: PathBuf,
    /// Trained adversary (adversary.safetensors of `repro train-adversary`).
    #[arg(long, value_parser = super::bounds::weights_file())]
    adversary: PathBuf,
    #[command(flatten)]
    run: super::TrainingArgs,
}

pub fn defend_cmd(a: DefendArgs) -> anyhow::Result<()> {
    let r = &a.run;
    r.check(r.envs.unwrap_or(1), r.steps.unwrap_or(1))?;
    let mut cfg = DefenseConfig { seed: r.seed, terrain: r.terrain, ..DefenseConfig::default() };
    let t = &mut cfg.train;
    (t.num_envs, t.steps) = (r.envs, r.steps);
    if let Some(n) = r.iterations {
        t.iterations = n;
    }
    if let Some(n) = r.checkpoint_every {
        t.checkpoint_every = n;
    }
    let opts = r.opts();
    let s = defend(&cfg, &a.victim, Some(&a.adversary), &r.out, r.resume()?, super::threads(r.threads), &opts).context("defence stage")?;
    super::print_run_summary(s.iterations, s.resumed_from, &s.weights_hash, "policy", &s.result_path, &s.result_sha256)?;
    Ok(())
}
