//! `repro bench nn` and `repro bench attacks` (timing only; nothing
//! result-bearing depends on the clock).

use agmr_repro::attack::{self, AttackConfig};
use agmr_repro::env::OBS_DIM;
use agmr_repro::nn::mlp::{Act, GaussianPolicy, MlpBuilder};
use agmr_repro::seed::SeedKey;
use clap::Args;
use rand_distr::{Distribution, StandardNormal};
use std::path::PathBuf;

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
    println!("{r}");
    Ok(())
}

#[derive(Args)]
pub struct BenchAttacksArgs {
    /// Victim weights; default: a freshly initialised 2x128 policy (same cost).
    #[arg(long, value_parser = super::bounds::weights_file)]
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
    println!("(");
    println!("    rows_per_call: {},", a.rows);
    println!("    perturbations_per_s: {{");
    for r in rows {
        println!("        \"{}\": {:.0},", r.name, r.per_sec);
    }
    println!("    }},");
    println!(")");
    Ok(())
}
