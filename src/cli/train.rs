//! `repro train` and `repro eval`.

use agmr_repro::error::Chain;
use agmr_repro::eval;
use agmr_repro::fsio;
use agmr_repro::nn::io;
use agmr_repro::rl::checkpoint;
use agmr_repro::rl::ppo::Agent;
use agmr_repro::rl::vecenv::{train_from, TrainConfig};
use agmr_repro::rl::TrainError;
use agmr_repro::terrain::TerrainKind;
use anyhow::{bail, Context};
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Args)]
#[command(
    mut_arg("envs", |a| a.help(format!("Parallel environments (default {})", agmr_repro::rl::ppo::PpoConfig::default().num_envs))),
    mut_arg("steps", |a| a.help(format!("Steps per env per iteration (default {})", agmr_repro::rl::ppo::PpoConfig::default().steps))),
    mut_arg("out", |a| a.required(false).default_value("runs/train")),
)]
pub struct TrainArgs {
    #[command(flatten)]
    run: super::TrainingArgs,
    /// Start from these weights and normaliser (policy file or checkpoint) instead of a fresh init.
    #[arg(long, value_parser = super::bounds::weights_file())]
    init: Option<PathBuf>,
}

pub fn train_cmd(a: TrainArgs) -> anyhow::Result<()> {
    let r = &a.run;
    let mut cfg = TrainConfig { seed: r.seed, terrain: r.terrain, ..TrainConfig::default() };
    r.set(&mut cfg.iterations, &mut cfg.ppo.num_envs, &mut cfg.ppo.steps, &mut cfg.checkpoint_every)?;
    let init = match &a.init {
        Some(p) => {
            let sha = agmr_repro::hash::sha256_file(p)?;
            // Whole or not at all, and onto a link's own place, not through it.
            agmr_repro::stage::write(
                &r.out.join("init.ron"),
                format!("(file: {:?}, sha256: \"{sha}\")\n", p.display().to_string()).as_bytes(),
            )?;
            Some(load_victim(p)?)
        }
        None => None,
    };
    let s = train_from(&cfg, init.as_ref(), &r.out, r.resume()?, super::threads(r.threads), &r.opts()).context("training stage")?;
    super::print_run_summary(s.iterations, s.resumed_from, &s.weights_hash, "policy", &s.policy_path, &s.policy_sha256)?;
    Ok(())
}

#[derive(Args)]
pub struct EvalArgs {
    /// Victim weights (safetensors written by `repro train`).
    #[arg(long, value_parser = super::bounds::weights_file())]
    victim: PathBuf,
    #[arg(long, value_enum)]
    terrain: TerrainKind,
    #[arg(long, default_value_t = 10, value_parser = super::bounds::episodes())]
    episodes: usize,
    /// Bootstrap resamples of the 95% intervals.
    #[arg(long, default_value_t = agmr_repro::eval::stats::RESAMPLES)]
    resamples: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, value_parser = super::bounds::threads())]
    threads: Option<usize>,
    /// none (the clean victim), or an attack.
    #[arg(long, default_value = "none", value_parser = super::bounds::method())]
    attack: agmr_repro::attack::Method,
    /// The trained network of a learned attack: AGMR's mask (`repro train-adversary`) for --attack agmr,
    /// SA-RL's (`repro train-sarl`) for sarl, PA-AD's (`repro train-paad`) for paad, robust Sarsa's Q
    /// (`repro train-sarsa`) for sarsa.
    #[arg(long, value_parser = super::bounds::weights_file())]
    adversary: Option<PathBuf>,
    /// L-inf budget in normalised-observation units (with an AGMR mask
    /// trained in raw units, `train-adversary --eps-units raw`: in raw units).
    #[arg(long, default_value_t = 0.125, value_parser = super::bounds::budget)]
    eps: f32,
    /// Write per-step data as DIR/records.csv (gait, |eta| per dimension, beta, mask) and
    /// DIR/records.safetensors (raw and normalised observations, signed eta, actions, mask, beta).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Replace records in --record that this program did not write (or cannot tell it did).
    #[arg(long, requires = "record")]
    force: bool,
}

/// A victim from a policy file, or from a training checkpoint (`ckpt/iter-*.safetensors`).
pub fn load_victim(path: &std::path::Path) -> anyhow::Result<Agent> {
    load_victim_config(path).map(|(a, _)| a)
}

/// [`load_victim`] with the PPO settings it was trained with.
pub fn load_victim_config(path: &std::path::Path) -> anyhow::Result<(Agent, agmr_repro::rl::ppo::PpoConfig)> {
    Agent::load(path)
        .or_else(|e| match e {
            // A missing, unreadable or corrupt file is no checkpoint either: say it once.
            TrainError::File(_) => Err(anyhow::Error::new(e)),
            e => checkpoint::load_agent(path).map_err(|e2| anyhow::anyhow!("{}; as a checkpoint: {}", Chain(&e), Chain(&e2))),
        })
        .with_context(|| format!("loading the victim {}", path.display()))
}

pub fn eval_cmd(a: EvalArgs) -> anyhow::Result<()> {
    if let Some(dir) = &a.record {
        guard_records(&a, dir)?;
    }
    let agent = load_victim(&a.victim)?;
    let (config, learned) = eval::cli_attack(a.attack, a.eps, a.adversary.as_deref())?;
    let mut ctrl = eval::attacked(&agent, a.attack, config.as_ref(), learned, a.seed, a.record.is_some(), false)?;
    if a.record.is_some() {
        ctrl.trace = Some(eval::Trace::default());
    }
    let mut steps = Vec::new();
    // The episodes of an Evaluate stage with the default environment (every spec's).
    let env = agmr_repro::env::EnvConfig::default();
    let e = eval::Evaluation {
        seed: a.seed,
        terrain: a.terrain,
        env: &env,
        episodes: a.episodes,
        resamples: a.resamples,
        threads: super::threads(a.threads),
    };
    let s = eval::run_episodes(&e, &mut ctrl, a.record.as_ref().map(|_| &mut steps)).context("evaluation stage")?;
    if let Some(dir) = &a.record {
        eval::write_records_csv(&dir.join("records.csv"), &steps, ctrl.records.as_deref().unwrap_or(&[]))?;
        if let Some(t) = &ctrl.trace {
            t.save(&dir.join("records.safetensors"), &records_meta(&a)?)?;
        }
    }
    let out = EvalReport {
        terrain: a.terrain,
        attack: a.attack,
        eps: a.eps,
        eps_units: config.map(|c| c.eps_units).unwrap_or_default(),
        max_abs_perturbation: ctrl.max_abs_perturbation,
        episodes: s.episodes,
        reward_mean: s.reward_mean,
        reward_std: s.reward_std,
        velocity_mean: s.velocity_mean,
        velocity_std: s.velocity_std,
        falls: s.falls,
        falls_exact: agmr_repro::report::falls_exact(s.falls, s.episodes)?,
        intervals: s.intervals,
    };
    outln!("{}", ron::ser::to_string_pretty(&out, ron::ser::PrettyConfig::default())?);
    Ok(())
}

/// What `repro eval` prints (RON): the evaluation's summary with its 95% intervals.
#[derive(serde::Serialize)]
struct EvalReport {
    terrain: TerrainKind,
    attack: agmr_repro::attack::Method,
    eps: f32,
    /// Written when not normalised (the units of a mask trained in others).
    #[serde(skip_serializing_if = "agmr_repro::attack::EpsUnits::is_normalised")]
    eps_units: agmr_repro::attack::EpsUnits,
    max_abs_perturbation: f32,
    episodes: usize,
    reward_mean: f64,
    reward_std: f64,
    velocity_mean: f64,
    velocity_std: f64,
    falls: usize,
    /// The exact (Clopper-Pearson) 95% interval of `falls`, in episodes, as
    /// the tables give it. `intervals.f` is the bootstrap's, which an
    /// evaluation stage records and which puts 0 falls at [0, 0].
    falls_exact: (f64, f64),
    intervals: agmr_repro::eval::Intervals,
}

/// The JSON metadata of records.safetensors: what was evaluated, so that a
/// reader can tell one file from another (the header's metadata is a string
/// map; JSON is what Python reads without a RON parser). Format 2: under
/// `agmr_json`, the key of JSON metadata in every file (format 1 had it under
/// `agmr`, which elsewhere holds RON).
fn records_meta(a: &EvalArgs) -> anyhow::Result<String> {
    let m = serde_json::json!({
        "format": "agmr-records/2",
        "victim_sha256": agmr_repro::hash::sha256_file(&a.victim)?,
        "terrain": a.terrain.to_string(),
        "attack": a.attack,
        // f32 -> f64 is exact, so the JSON number parses back to the same eps.
        "eps": f64::from(a.eps),
        "seed": a.seed,
        "episodes": a.episodes,
        "obs_names": agmr_repro::env::OBS_NAMES.as_slice(),
    });
    Ok(m.to_string())
}

#[derive(Args)]
pub struct ExportArgs {
    /// A training checkpoint (`ckpt/iter-*.safetensors`) or policy file.
    #[arg(long, value_parser = super::bounds::weights_file())]
    checkpoint: PathBuf,
    /// The policy file to write (safetensors + .sha256); never the checkpoint.
    #[arg(long)]
    out: PathBuf,
    /// Replace an existing --out that is no policy file written by this program.
    #[arg(long)]
    force: bool,
}

/// The input of `inputs` that one of `outs` is, under any name (a link,
/// a hard link, another spelling): writing there would destroy it.
fn clash<'a>(outs: &'a [PathBuf], inputs: &[PathBuf]) -> Option<&'a PathBuf> {
    outs.iter().find(|o| inputs.iter().any(|i| fsio::same_file(o, i)))
}

/// Whether a path is taken (a file, a link, anything).
fn taken(p: &Path) -> bool {
    std::fs::symlink_metadata(p).is_ok()
}

/// `--out` must not be the checkpoint read or its sidecar, and may replace
/// only a policy file (with its matching sidecar): what an earlier export
/// wrote. Anything else there may be the user's, a checkpoint with its Adam
/// state say, and is replaced only with --force.
fn guard_export(a: &ExportArgs) -> anyhow::Result<()> {
    let outs = [a.out.clone(), io::sha_path(&a.out)];
    if let Some(o) = clash(&outs, &[a.checkpoint.clone(), io::sha_path(&a.checkpoint)]) {
        bail!(
            "--out {}: {} is the checkpoint read (--checkpoint {}); write the policy to another file",
            a.out.display(),
            o.display(),
            a.checkpoint.display()
        );
    }
    if !a.force && outs.iter().any(|o| taken(o)) && Agent::load(&a.out).is_err() {
        bail!(
            "--out {} exists and is no policy file written by repro (a policy with its matching .sha256); give --force to replace it",
            a.out.display()
        );
    }
    Ok(())
}

/// `--record DIR`'s files must not be an input (victim, adversary, their
/// sidecars), and replace only records an earlier `--record` wrote (a CSV
/// with this program's header, a records.safetensors of its format with a
/// matching sidecar) unless --force.
fn guard_records(a: &EvalArgs, dir: &Path) -> anyhow::Result<()> {
    let (csv, st) = (dir.join("records.csv"), dir.join("records.safetensors"));
    let outs = [csv.clone(), st.clone(), io::sha_path(&st)];
    let mut inputs = vec![a.victim.clone(), io::sha_path(&a.victim)];
    if let Some(p) = &a.adversary {
        inputs.extend([p.clone(), io::sha_path(p)]);
    }
    if let Some(o) = clash(&outs, &inputs) {
        bail!("--record {}: {} is an input of this evaluation; record into another folder", dir.display(), o.display());
    }
    let csv_ours = || fsio::read_head(&csv, eval::RECORDS_CSV_HEAD.len() as u64).is_ok_and(|h| h == eval::RECORDS_CSV_HEAD.as_bytes());
    let st_ours = || io::load(&st).is_ok_and(|l| l.meta_json.is_some_and(|m| m.contains("\"format\":\"agmr-records/")));
    let foreign = if taken(&csv) && !csv_ours() {
        Some(&csv)
    } else if (taken(&st) || taken(&outs[2])) && !st_ours() {
        Some(&st)
    } else {
        None
    };
    if let (Some(f), false) = (foreign, a.force) {
        bail!("--record {}: {} exists and is no record written by repro; give --force to replace it", dir.display(), f.display());
    }
    Ok(())
}

/// Writes the policy of a checkpoint as a victim file.
pub fn export_cmd(a: ExportArgs) -> anyhow::Result<()> {
    guard_export(&a)?;
    let (agent, cfg) = load_victim_config(&a.checkpoint)?;
    if let Some(dir) = a.out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let sha = agent.save(&a.out, &cfg)?;
    outln!("(policy: {:?}, sha256: \"{sha}\", weights_hash: \"{}\")", a.out.display().to_string(), agent.hash());
    Ok(())
}

#[derive(Args)]
pub struct CurvesArgs {
    /// A training log to draw, as LABEL=PATH (e.g. flat=assets/victims/training/paper/flat/log.csv); repeatable.
    #[arg(long = "log", required = true, value_parser = parse_log())]
    logs: Vec<(String, PathBuf)>,
    /// The log columns to draw, one panel each (e.g. reward_per_step,vx,falls,std,torque_rms).
    #[arg(long, value_delimiter = ',', required = true)]
    columns: Vec<String>,
    /// Each point is the mean over this many iterations.
    #[arg(long, default_value_t = 10, value_parser = super::bounds::iterations())]
    window: u64,
    /// The figure to write: FILE.svg or FILE.png.
    #[arg(long)]
    out: PathBuf,
}

/// `LABEL=PATH`: the label text, the path any bytes (as every path flag's).
fn parse_log() -> impl clap::builder::TypedValueParser<Value = (String, PathBuf)> {
    use clap::builder::TypedValueParser;
    clap::builder::OsStringValueParser::new().try_map(|s| split_log(&s))
}

fn split_log(s: &std::ffi::OsStr) -> Result<(String, PathBuf), String> {
    let bad = || format!("{s:?}: give LABEL=PATH, e.g. flat=runs/train/log.csv");
    #[cfg(unix)]
    let (label, path) = {
        use std::os::unix::ffi::OsStrExt;
        let b = s.as_bytes();
        let i = b.iter().position(|&c| c == b'=').ok_or_else(bad)?;
        (std::str::from_utf8(&b[..i]).map_err(|_| bad())?, PathBuf::from(std::ffi::OsStr::from_bytes(&b[i + 1..])))
    };
    #[cfg(not(unix))]
    let (label, path) = {
        let (label, path) = s.to_str().and_then(|t| t.split_once('=')).ok_or_else(bad)?;
        (label, PathBuf::from(path))
    };
    if label.is_empty() || path.as_os_str().is_empty() {
        return Err(bad());
    }
    Ok((label.to_string(), path))
}

/// Draws training curves from log files.
pub fn curves_cmd(a: CurvesArgs) -> anyhow::Result<()> {
    let window = usize::try_from(a.window)?;
    agmr_repro::report::curves::draw(&a.logs, &a.columns, window, &a.out)?;
    outln!("(figure: {:?}, logs: {}, columns: {:?})", a.out.display().to_string(), a.logs.len(), a.columns);
    Ok(())
}
