//! `repro bench nn`, `attacks`, `ppo`, `adversary` and `terrain` (timing
//! only; nothing result-bearing depends on the clock).

use agmr_repro::attack::{self, AttackConfig};
use agmr_repro::env::{EnvError, ACT_DIM, OBS_DIM};
use agmr_repro::nn::mlp::{Act, GaussianPolicy, MlpBuilder};
use agmr_repro::rl::{Rollout, TrainError, Transition};
use agmr_repro::seed::SeedKey;
use agmr_repro::terrain::TerrainKind;
use clap::Args;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct BenchNnArgs {
    /// Batch rows of the benchmarked products.
    #[arg(long, default_value_t = 4096, value_parser = super::bounds::rows())]
    batch: usize,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 0.5, value_parser = super::bounds::seconds)]
    secs: f64,
}

pub fn nn(a: BenchNnArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.batch > 0, "--batch must be positive");
    // One thread: the figures compare kernels, not thread pools.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let r = pool.install(|| agmr_repro::nn::bench::bench_matmul(a.batch, a.secs));
    outln!("{r}");
    Ok(())
}

#[derive(Args)]
pub struct BenchAttacksArgs {
    /// Victim weights; default: a freshly initialised 2x128 policy (same cost).
    #[arg(long, value_parser = super::bounds::weights_file())]
    victim: Option<PathBuf>,
    /// Rows per perturb call (the paper's evaluation batch is 10 episodes).
    #[arg(long, default_value_t = 100, value_parser = super::bounds::rows())]
    rows: usize,
    #[arg(long, default_value_t = 0.5, value_parser = super::bounds::seconds)]
    secs: f64,
    #[arg(long, value_parser = super::bounds::threads())]
    threads: Option<usize>,
}

pub fn attacks(a: BenchAttacksArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.rows > 0, "--rows must be positive");
    let key = SeedKey::root(0).child("bench/attacks");
    let policy = match &a.victim {
        Some(p) => super::train::load_victim(p)?.policy,
        None => {
            let mean =
                MlpBuilder::new("actor", OBS_DIM, 12).hidden(&[128, 128]).hidden_act(Act::LeakyRelu(0.01)).build(&mut key.stream("init"));
            GaussianPolicy::new(mean, 1.0)
        }
    };
    let mut rng = key.stream("obs");
    let obs: Vec<f32> = (0..a.rows * OBS_DIM).map(|_| StandardNormal.sample(&mut rng)).collect();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(super::threads(a.threads)).build()?;
    let rows = pool.install(|| attack::bench(&policy, &AttackConfig::default(), &obs, None, a.secs))?;
    outln!("(");
    outln!("    rows_per_call: {},", a.rows);
    outln!("    perturbations_per_s: {{");
    for r in rows {
        outln!("        \"{}\": {:.0},", r.name, r.per_sec);
    }
    outln!("    }},");
    outln!(")");
    Ok(())
}

/// The sizes of a training benchmark (`repro bench ppo`, `repro bench adversary`).
#[derive(Args)]
pub struct LearnerBenchArgs {
    #[arg(long, value_enum, default_value_t = TerrainKind::Flat)]
    terrain: TerrainKind,
    #[arg(long, default_value_t = 100, value_parser = super::bounds::envs())]
    envs: usize,
    #[arg(long, default_value_t = 400, value_parser = super::bounds::steps())]
    steps: usize,
    /// Iterations measured (the figures are their medians).
    #[arg(long, default_value_t = 3, value_parser = super::bounds::iterations())]
    iterations: u64,
    #[arg(long, value_parser = super::bounds::threads())]
    threads: Option<usize>,
}

#[derive(Args)]
pub struct BenchPpoArgs {
    #[command(flatten)]
    size: LearnerBenchArgs,
    /// A victim training checkpoint to start from, so that the envs step a
    /// trained gait (e.g. the newest in assets/victims/training/paper/flat/);
    /// default: a fresh policy (early training: flailing and many falls). Its
    /// PPO settings must be the benchmark's (--envs, --steps).
    #[arg(long, value_parser = super::bounds::weights_file())]
    from: Option<PathBuf>,
}

/// A [`Rollout`] that times its `step` calls: physics, rewards, falls and
/// resets, i.e. everything of an iteration's collection but the policy.
struct Timed<'a, R: Rollout> {
    inner: &'a mut R,
    step_s: f64,
}

impl<R: Rollout> Rollout for Timed<'_, R> {
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }
    fn act_dim(&self) -> usize {
        self.inner.act_dim()
    }
    fn reset_all(&mut self) -> Result<Vec<f32>, EnvError> {
        let t = Instant::now();
        let r = self.inner.reset_all();
        self.step_s += t.elapsed().as_secs_f64();
        r
    }
    fn step(&mut self, actions: &[f32]) -> Result<Transition, EnvError> {
        let t = Instant::now();
        let r = self.inner.step(actions);
        self.step_s += t.elapsed().as_secs_f64();
        r
    }
    fn save_state(&self) -> Vec<u64> {
        self.inner.save_state()
    }
    fn restore_state(&mut self, s: &[u64]) -> Result<(), EnvError> {
        self.inner.restore_state(s)
    }
}

/// The seconds of one PPO iteration by phase.
#[derive(Serialize)]
struct Phases {
    /// Stepping the envs (rapier and our per-step work, resets included).
    envs_s: f64,
    /// The policy and critic forward passes and the buffer during collection.
    policy_s: f64,
    /// The update: GAE, epochs of minibatch gradients, Adam.
    learner_s: f64,
    total_s: f64,
    samples_per_s: f64,
}

/// The iterations measured under one physics setting.
#[derive(Serialize)]
struct Measured {
    /// Each measured iteration, in order.
    iterations: Vec<Phases>,
    /// The per-phase medians over them.
    median: Phases,
}

#[derive(Serialize)]
struct Bench {
    terrain: TerrainKind,
    from: Option<String>,
    samples_per_iteration: usize,
    threads: usize,
    /// rapier's defaults, the physics of every committed artifact.
    v3: Measured,
    /// The candidate solver setting (`EnvConfig::with_candidate_solver`).
    candidate: Measured,
    /// The median iteration's time under v3 over the candidate's.
    versus_v3: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// Times `iterations` iterations of a learner: `collect` through a [`Timed`]
/// env, then `update`; each iteration's phases, printed as it ends.
fn measure<L: Send, R: Rollout + Send, B>(
    learner: &mut L,
    env: &mut R,
    (iterations, samples, threads): (u64, usize, usize),
    collect: fn(&mut L, &mut Timed<R>) -> Result<B, TrainError>,
    update: fn(&mut L, &B) -> Result<(), TrainError>,
) -> anyhow::Result<Vec<Phases>> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    let mut its = Vec::new();
    for _ in 0..iterations {
        let phases = pool.install(|| -> anyhow::Result<Phases> {
            let mut timed = Timed { inner: &mut *env, step_s: 0.0 };
            let t0 = Instant::now();
            let buffer = collect(&mut *learner, &mut timed)?;
            let collect_s = t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            update(&mut *learner, &buffer)?;
            let learner_s = t1.elapsed().as_secs_f64();
            let total_s = t0.elapsed().as_secs_f64();
            Ok(Phases {
                envs_s: timed.step_s,
                policy_s: collect_s - timed.step_s,
                learner_s,
                total_s,
                samples_per_s: samples as f64 / total_s,
            })
        })?;
        eprintln!("  iteration: envs {:.2} s, policy {:.2} s, learner {:.2} s", phases.envs_s, phases.policy_s, phases.learner_s);
        its.push(phases);
    }
    Ok(its)
}

/// The iterations and their per-phase medians.
fn summarise(its: Vec<Phases>) -> Measured {
    let m = |f: fn(&Phases) -> f64| median(its.iter().map(f).collect());
    let median = Phases {
        envs_s: m(|p| p.envs_s),
        policy_s: m(|p| p.policy_s),
        learner_s: m(|p| p.learner_s),
        total_s: m(|p| p.total_s),
        samples_per_s: m(|p| p.samples_per_s),
    };
    Measured { iterations: its, median }
}

/// Prints the RON of a benchmark's iterations under v3 and the candidate physics, and their ratio.
fn report(
    terrain: TerrainKind,
    from: Option<PathBuf>,
    samples: usize,
    threads: usize,
    (v3, candidate): (Vec<Phases>, Vec<Phases>),
) -> anyhow::Result<()> {
    let (v3, candidate) = (summarise(v3), summarise(candidate));
    let versus_v3 = v3.median.total_s / candidate.median.total_s;
    let out =
        Bench { terrain, from: from.map(|p| p.display().to_string()), samples_per_iteration: samples, threads, v3, candidate, versus_v3 };
    outln!("{}", ron::ser::to_string_pretty(&out, ron::ser::PrettyConfig::default())?);
    Ok(())
}

/// `f` under v3's env settings, then under the candidate solver setting's.
fn both<T>(
    env: &agmr_repro::env::EnvConfig,
    mut f: impl FnMut(&agmr_repro::env::EnvConfig) -> anyhow::Result<T>,
) -> anyhow::Result<(T, T)> {
    eprintln!("v3 physics:");
    let v3 = f(env)?;
    eprintln!("candidate physics:");
    Ok((v3, f(&env.with_candidate_solver())?))
}

/// `repro bench ppo`: where a victim PPO iteration's time goes.
pub fn ppo(args: BenchPpoArgs) -> anyhow::Result<()> {
    let (a, from) = (args.size, args.from);
    use agmr_repro::rl::{checkpoint, ppo::Plain, ppo::Ppo, train::learner_key, vecenv::TrainConfig};
    let threads = super::threads(a.threads);
    let mut base = TrainConfig { terrain: a.terrain, ..TrainConfig::default() };
    base.ppo.num_envs = a.envs;
    base.ppo.steps = a.steps;
    let samples = a.envs * a.steps;
    let its = both(&base.env, |physics| {
        let cfg = TrainConfig { env: physics.clone(), ..base.clone() };
        let mut env = cfg.build_env(threads)?;
        let mut ppo = Ppo::new(&cfg.ppo, OBS_DIM, ACT_DIM, &learner_key(cfg.seed))?;
        if let Some(p) = &from {
            // The checkpoint's own PPO settings are checked: --envs and --steps must be its.
            let (_, state) = checkpoint::load_into(p, &mut ppo)?;
            env.restore_state(&state)?;
        }
        measure(
            &mut ppo,
            &mut env,
            (a.iterations, samples, threads),
            |p, e| p.rollout(e, &mut Plain, None).map(|(b, _)| b),
            |p, b| p.learn(b).map(drop),
        )
    })?;
    report(a.terrain, from, samples, threads, its)
}

#[derive(Args)]
pub struct BenchAdversaryArgs {
    #[command(flatten)]
    size: LearnerBenchArgs,
    /// The victim attacked (a policy file, e.g. assets/victims/flat.safetensors).
    #[arg(long, value_parser = super::bounds::weights_file())]
    victim: PathBuf,
}

/// `repro bench adversary`: where an AGMR adversary iteration's time goes
/// ("policy" is the victim's forward passes, the attack's gradients and the
/// mask network during collection).
pub fn adversary(args: BenchAdversaryArgs) -> anyhow::Result<()> {
    use agmr_repro::train::adversary::{adversary_key, Adversary, AdversaryConfig, AdversaryStats};
    let (a, victim) = (args.size, args.victim);
    let threads = super::threads(a.threads);
    let mut train = agmr_repro::train::adversary::AdversaryTrain::default();
    (train.ppo.num_envs, train.ppo.steps) = (a.envs, a.steps);
    let base = AdversaryConfig { terrain: a.terrain, train, ..AdversaryConfig::default() };
    let agent = agmr_repro::rl::ppo::Agent::load(&victim)?.0;
    let samples = a.envs * a.steps;
    let its = both(&base.env, |physics| {
        let cfg = AdversaryConfig { env: physics.clone(), ..base.clone() };
        let mut env = cfg.build_env(threads)?;
        let mut adv = Adversary::new(&cfg, agent.clone(), &adversary_key(cfg.seed))?;
        measure(
            &mut adv,
            &mut env,
            (a.iterations, samples, threads),
            |p, e| p.collect(e, &mut AdversaryStats::default(), None),
            |p, b| p.update(b, &mut AdversaryStats::default()),
        )
    })?;
    report(a.terrain, Some(victim), samples, threads, its)
}

#[derive(Args)]
pub struct BenchTerrainArgs {
    #[arg(long, value_enum, default_value_t = TerrainKind::Hill)]
    terrain: TerrainKind,
    /// Instances built per repetition, each from its own seed (an episode's reset builds one).
    #[arg(long, default_value_t = 20, value_parser = super::bounds::envs())]
    instances: usize,
    /// Repetitions (the figure is their median).
    #[arg(long, default_value_t = 5, value_parser = super::bounds::iterations())]
    repetitions: u64,
}

/// Milliseconds to build one terrain instance with the embedded parameters.
#[derive(Serialize)]
struct TerrainBench {
    terrain: TerrainKind,
    instances: usize,
    /// Mean milliseconds per instance in each repetition.
    repetitions_ms: Vec<f64>,
    median_ms: f64,
}

/// `repro bench terrain`: what a reset's new terrain instance costs, one
/// thread (the envs build theirs on their own threads).
pub fn terrain(a: BenchTerrainArgs) -> anyhow::Result<()> {
    use agmr_repro::terrain::{Terrain, TerrainParams};
    let params = TerrainParams::default_params();
    let mut seed = 0u64;
    let repetitions_ms: Vec<f64> = (0..a.repetitions)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..a.instances {
                std::hint::black_box(Terrain::build(a.terrain, &params, &SeedKey::root(seed), 0.8));
                seed += 1;
            }
            1e3 * t.elapsed().as_secs_f64() / a.instances as f64
        })
        .collect();
    let r = TerrainBench { terrain: a.terrain, instances: a.instances, median_ms: median(repetitions_ms.clone()), repetitions_ms };
    outln!("{}", ron::ser::to_string_pretty(&r, ron::ser::PrettyConfig::default())?);
    Ok(())
}
