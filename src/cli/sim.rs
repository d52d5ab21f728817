//! `repro sim` and `repro bench sim`.

use agmr_repro::env::{trot_action, EnvBuilder, EnvConfig, VecEnvBuilder, ACT_DIM};
use agmr_repro::hash::Hasher;
use agmr_repro::robot::RobotAsset;
use agmr_repro::seed::SeedKey;
use agmr_repro::terrain::{Terrain, TerrainKind, TerrainParams};
use anyhow::Context;
use clap::{Args, ValueEnum};
use rand::Rng;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

#[derive(Clone, Copy, ValueEnum)]
pub enum Policy {
    /// All-zero actions: hold the standing pose.
    Zero,
    /// Actions drawn U(-1, 1) per dimension and step from the stream `sim/policy`.
    Random,
    /// The open-loop trot rhythm of `repro bench sim` (walking-like actions).
    Trot,
}

#[derive(Args)]
pub struct SimArgs {
    #[arg(long, value_enum)]
    terrain: TerrainKind,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Control steps of the vector env (episodes end and reset inside).
    #[arg(long, default_value_t = 400, value_parser = super::bounds::sim_steps::<u64>())]
    steps: u64,
    #[arg(long, value_enum, default_value = "zero")]
    policy: Policy,
    #[arg(long, default_value_t = 1, value_parser = super::bounds::envs())]
    envs: usize,
    #[arg(long, value_parser = super::bounds::threads())]
    threads: Option<usize>,
    /// Zero PD gains: a passive robot (it collapses).
    #[arg(long)]
    passive: bool,
    /// Robot asset file (default: the embedded assets/anymal.ron).
    #[arg(long, value_parser = super::bounds::data_file())]
    asset: Option<PathBuf>,
    /// Terrain parameter file (default: the embedded assets/terrains.ron).
    #[arg(long, value_parser = super::bounds::data_file())]
    terrain_params: Option<PathBuf>,
}

#[derive(Serialize)]
struct SimReport {
    terrain: String,
    seed: u64,
    policy: String,
    envs: usize,
    steps: u64,
    /// SHA-256 of every env's observation, reward and done at every step (env order).
    hash: String,
    falls: u64,
    episodes_ended: u64,
    mean_vx: f64,
    mean_reward: f64,
    min_base_height: f32,
    max_base_height: f32,
}

pub fn env_builder(kind: TerrainKind, seed: &SeedKey, asset: Option<&PathBuf>, params: Option<&PathBuf>) -> anyhow::Result<EnvBuilder> {
    let asset = match asset {
        Some(p) => RobotAsset::load(p)?,
        None => RobotAsset::default_asset(),
    };
    let params = match params {
        Some(p) => TerrainParams::load(p)?,
        None => TerrainParams::default_params(),
    };
    let terrain = Terrain::build(kind, &params, &seed.child("terrain"), asset.friction);
    Ok(EnvBuilder { asset: Arc::new(asset), terrain: Arc::new(terrain), params: Arc::new(params), config: EnvConfig::default() })
}

pub fn sim(a: SimArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.envs > 0, "--envs must be positive");
    anyhow::ensure!(a.steps > 0, "--steps must be positive");
    let root = SeedKey::root(a.seed);
    let builder = env_builder(a.terrain, &root, a.asset.as_ref(), a.terrain_params.as_ref())?;
    let mut venv = VecEnvBuilder::new(builder, a.envs, root.child("sim")).threads(super::threads(a.threads)).build()?;
    if a.passive {
        for e in venv.envs_mut() {
            e.set_pd(0.0, 0.0);
        }
    }
    let mut rng = root.stream("sim/policy");
    let mut h = Hasher::new();
    let obs = venv.reset_all()?;
    h.f32s(&obs);
    let (mut falls, mut ended, mut vx_sum, mut r_sum) = (0u64, 0u64, 0f64, 0f64);
    let (mut hmin, mut hmax) = (f32::INFINITY, f32::NEG_INFINITY);
    let mut actions = vec![0.0f32; a.envs * ACT_DIM];
    for t in 0..a.steps {
        match a.policy {
            Policy::Zero => {}
            Policy::Random => actions.iter_mut().for_each(|x| *x = 2.0 * rng.gen::<f32>() - 1.0),
            Policy::Trot => actions.chunks_mut(ACT_DIM).enumerate().for_each(|(i, x)| trot_action(t as usize, i, x)),
        }
        let b = venv.step(&actions).with_context(|| format!("sim stage, control step {t}"))?;
        h.f32s(&b.obs).f32s(&b.reward);
        for i in 0..a.envs {
            h.bool(b.done[i]);
            falls += b.fell[i] as u64;
            ended += b.done[i] as u64;
            vx_sum += b.vx[i] as f64;
            r_sum += b.reward[i] as f64;
            hmin = hmin.min(b.info[i].base_height);
            hmax = hmax.max(b.info[i].base_height);
        }
    }
    let n = (a.steps * a.envs as u64) as f64;
    let report = SimReport {
        terrain: a.terrain.to_string(),
        seed: a.seed,
        policy: match a.policy {
            Policy::Zero => "zero",
            Policy::Random => "random",
            Policy::Trot => "trot",
        }
        .into(),
        envs: a.envs,
        steps: a.steps,
        hash: h.finish(),
        falls,
        episodes_ended: ended,
        mean_vx: vx_sum / n,
        mean_reward: r_sum / n,
        min_base_height: hmin,
        max_base_height: hmax,
    };
    outln!("{}", ron::ser::to_string_pretty(&report, ron::ser::PrettyConfig::default())?);
    Ok(())
}

#[derive(Args)]
pub struct BenchSimArgs {
    #[arg(long, value_enum, default_value = "flat")]
    terrain: TerrainKind,
    /// Threads of the multi-env measurement (default: all cores).
    #[arg(long, value_parser = super::bounds::threads())]
    threads: Option<usize>,
    /// Envs of the multi-env measurement (default: 4 per thread).
    #[arg(long, value_parser = super::bounds::envs())]
    envs: Option<usize>,
    /// Control steps per env and measurement.
    #[arg(long, default_value_t = 2000, value_parser = super::bounds::sim_steps::<usize>())]
    steps: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Control steps per second of `envs` envs on `threads` threads stepping the trot.
pub fn measure(builder: &EnvBuilder, envs: usize, threads: usize, steps: usize, seed: &SeedKey) -> anyhow::Result<f64> {
    let mut venv = VecEnvBuilder::new(builder.clone(), envs, seed.child("bench")).threads(threads).build()?;
    venv.reset_all()?;
    let mut actions = vec![0.0f32; envs * ACT_DIM];
    let start = Instant::now();
    for t in 0..steps {
        for (i, a) in actions.chunks_mut(ACT_DIM).enumerate() {
            trot_action(t, i, a);
        }
        venv.step(&actions)?;
    }
    Ok((envs * steps) as f64 / start.elapsed().as_secs_f64())
}

/// Mean milliseconds of one `Env::reset` over `resets` episode seeds: the
/// world rebuilt, and on hill and obstacle the episode's terrain instance
/// drawn (`terrain_draw: PerEpisode`), as in training.
pub fn measure_reset(builder: &EnvBuilder, resets: u64) -> f64 {
    let mut env = builder.build();
    let start = Instant::now();
    for seed in 0..resets {
        std::hint::black_box(env.reset(seed));
    }
    1e3 * start.elapsed().as_secs_f64() / resets as f64
}

/// What `repro bench sim` measures of one physics setting.
#[derive(Serialize)]
struct SimRates {
    /// One env on one thread.
    control_steps_per_s: f64,
    /// `envs` envs on one thread.
    envs_1_thread: f64,
    /// `envs` envs on `threads` threads.
    envs_threads: f64,
    /// `envs_threads / envs_1_thread`.
    speedup: f64,
}

/// What a reset costs beside the episode it starts.
#[derive(Serialize)]
struct ResetCost {
    /// Milliseconds of one reset (mean of `resets`).
    ms: f64,
    /// Resets timed.
    resets: u64,
    /// One reset over one env's `max_steps` control steps under v3, one thread.
    share_of_episode: f64,
}

#[derive(Serialize)]
struct SimBench {
    terrain: String,
    envs: usize,
    threads: usize,
    /// rapier's defaults, the physics of every committed artifact.
    v3: SimRates,
    /// The candidate solver setting (`EnvConfig::with_candidate_solver`).
    candidate: SimRates,
    /// One env on one thread, the candidate against v3.
    versus_v3: f64,
    /// The same for either setting: a reset steps no physics.
    reset: ResetCost,
}

pub fn bench(a: BenchSimArgs) -> anyhow::Result<()> {
    let threads = super::threads(a.threads);
    let envs = a.envs.unwrap_or(4 * threads);
    let root = SeedKey::root(a.seed);
    let v3_builder = env_builder(a.terrain, &root, None, None)?;
    let candidate = v3_builder.clone().config(v3_builder.config.with_candidate_solver());
    let rates = |b: &EnvBuilder| -> anyhow::Result<SimRates> {
        let one = measure(b, 1, 1, a.steps, &root)?;
        let many_1t = measure(b, envs, 1, a.steps / 2, &root)?;
        let many = measure(b, envs, threads, a.steps / 2, &root)?;
        Ok(SimRates {
            control_steps_per_s: one.round(),
            envs_1_thread: many_1t.round(),
            envs_threads: many.round(),
            speedup: many / many_1t,
        })
    };
    let (v3, candidate) = (rates(&v3_builder)?, rates(&candidate)?);
    let versus_v3 = candidate.control_steps_per_s / v3.control_steps_per_s;
    let resets = 200;
    let ms = measure_reset(&v3_builder, resets);
    let episode_ms = 1e3 * f64::from(v3_builder.config.max_steps) / v3.control_steps_per_s;
    let reset = ResetCost { ms: (ms * 1e3).round() / 1e3, resets, share_of_episode: (ms / episode_ms * 1e4).round() / 1e4 };
    let report = SimBench { terrain: a.terrain.to_string(), envs, threads, v3, candidate, versus_v3, reset };
    outln!("{}", ron::ser::to_string_pretty(&report, ron::ser::PrettyConfig::default())?);
    Ok(())
}
