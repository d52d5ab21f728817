//! `repro bench physics`: each candidate solver setting beside rapier's
//! defaults (the v3 physics), by speed and by the physics check of
//! `env::check_episode`, and the committed victim walking under it.

use agmr_repro::env::{check_episode, trot_action, EnvBuilder, EnvConfig, EpisodeCheck, SolverPasses, ACT_DIM, OBS_DIM};
use agmr_repro::eval;
use agmr_repro::seed::SeedKey;
use agmr_repro::terrain::TerrainKind;
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct BenchPhysicsArgs {
    #[arg(long, value_enum, default_value = "flat")]
    terrain: TerrainKind,
    /// Control steps of each check episode (the paper's episode is 400).
    #[arg(long, default_value_t = 400, value_parser = super::bounds::sim_steps::<u64>())]
    steps: u64,
    /// Control steps of each speed measurement.
    #[arg(long, default_value_t = 2000, value_parser = super::bounds::sim_steps::<usize>())]
    speed_steps: usize,
    /// Speed measurements per candidate (the figure is their median).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=100))]
    reps: u32,
    /// A victim to evaluate under each setting (no attack, the evaluation protocol).
    #[arg(long, value_parser = super::bounds::weights_file())]
    victim: Option<PathBuf>,
    /// Evaluation episodes of the victim.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=1000))]
    episodes: u64,
}

/// One candidate: its name and its env settings (every other setting the default's).
struct Candidate {
    name: &'static str,
    config: EnvConfig,
}

/// The settings compared, rapier's defaults first.
fn candidates() -> Vec<Candidate> {
    let v3 = EnvConfig::default();
    let passes = |pgs_iterations: usize, warmstart_joints: bool| SolverPasses { pgs_iterations, warmstart_joints, ..SolverPasses::V3 };
    let c = |name, solver_iterations, passes| Candidate { name, config: EnvConfig { solver_iterations, passes, ..v3.clone() } };
    vec![
        c("v3: 4 iterations", 4, SolverPasses::V3),
        c("2 iterations", 2, SolverPasses::V3),
        c("2 iterations, joints warm-started", 2, passes(1, true)),
        c("1 iteration", 1, SolverPasses::V3),
        // The candidate of `EnvConfig::with_candidate_solver`, which the benchmarks compare with v3.
        Candidate { name: "1 iteration, 2 PGS", config: v3.with_candidate_solver() },
        c("1 iteration, joints warm-started", 1, passes(1, true)),
        c("1 iteration, 2 PGS, joints warm-started", 1, passes(2, true)),
        c("1 iteration, 3 PGS", 1, passes(3, false)),
        c("2 iterations, 2 PGS", 2, passes(2, false)),
        // A longer physics step changes the PD loop's rate too (raisim's and the paper's is 2.5 ms).
        Candidate { name: "dt 5 ms x 2, 2 iterations", config: EnvConfig { dt: 0.005, substeps: 2, solver_iterations: 2, ..v3.clone() } },
        Candidate {
            name: "dt 5 ms x 2, 1 iteration, 2 PGS",
            config: EnvConfig { dt: 0.005, substeps: 2, solver_iterations: 1, passes: passes(2, false), ..v3.clone() },
        },
    ]
}

/// The screen a candidate must pass against rapier's defaults before a
/// victim is trained under it (docs/performance.md, "Choosing the solver setting").
/// Standing: the height within the fall rule's 2 mm contact tolerance of
/// v3's, the feet at most 1 mm deeper. The victim's gait: joints at most
/// 10 mm apart at any step, feet at most 2 mm deeper than under v3. The
/// victim's evaluation: no fall, V within 0.2 m/s of v3's. And the paper's
/// 2.5 ms physics step, which also sets the PD loop's rate.
fn screen(r: &Row, v3: &Row, dt: f32) -> Vec<&'static str> {
    let mut failed = Vec::new();
    if (r.stand.final_height - v3.stand.final_height).abs() > 0.002 {
        failed.push("standing height");
    }
    if r.stand.max_penetration_mm > v3.stand.max_penetration_mm + 1.0 {
        failed.push("standing penetration");
    }
    if let (Some((g, (_, vx, falls))), Some((g3, (_, vx3, _)))) = (&r.victim, &v3.victim) {
        if g.max_anchor_drift_mm > 10.0 {
            failed.push("gait drift");
        }
        if g.max_penetration_mm > g3.max_penetration_mm + 2.0 {
            failed.push("gait penetration");
        }
        if *falls > 0 || (vx - vx3).abs() > 0.2 {
            failed.push("victim");
        }
    }
    if dt != EnvConfig::default().dt {
        failed.push("physics step");
    }
    failed
}

/// What was measured of one candidate.
struct Row {
    speed: f64,
    stand: EpisodeCheck,
    trot: EpisodeCheck,
    /// The victim's deterministic gait from the standing pose, and its evaluation (R, V, falls).
    victim: Option<(EpisodeCheck, (f64, f64, usize))>,
}

pub fn bench(a: BenchPhysicsArgs) -> anyhow::Result<()> {
    let root = SeedKey::root(0);
    let victim = a.victim.as_deref().map(super::train::load_victim).transpose()?;
    if let (Some(agent), Some(path)) = (&victim, &a.victim) {
        let dims = (agent.norm.mean.len(), agent.policy.mean.output_dim());
        anyhow::ensure!(
            dims == (OBS_DIM, ACT_DIM),
            "--victim {}: a network of {dims:?} (observation, action) dimensions, not the env's ({OBS_DIM}, {ACT_DIM})",
            path.display()
        );
    }
    let steps = a.steps as u32;
    let mut rows = Vec::new();
    for c in candidates() {
        let builder = EnvBuilder::new(a.terrain, &root.child("terrain")).config(c.config.clone());
        let mut speeds =
            (0..a.reps).map(|_| super::sim::measure(&builder, 1, 1, a.speed_steps, &root)).collect::<anyhow::Result<Vec<_>>>()?;
        speeds.sort_by(f64::total_cmp);
        let stand = check_episode(&builder, steps, |_, _| [0.0; ACT_DIM]).with_context(|| format!("{}: standing", c.name))?;
        let trot = check_episode(&builder, steps, |t, _| {
            let mut act = [0.0; ACT_DIM];
            trot_action(t, 0, &mut act);
            act
        })
        .with_context(|| format!("{}: trot", c.name))?;
        let victim = match &victim {
            Some(agent) => {
                let gait = check_episode(&builder, steps, |_, obs| {
                    let mut act = [0.0; ACT_DIM];
                    act.copy_from_slice(&agent.act(obs));
                    act
                })
                .with_context(|| format!("{}: the victim's gait", c.name))?;
                let mut ctrl = eval::attacked(agent, agmr_repro::attack::Method::None, None, None, 0, false, false)?;
                let e = eval::Evaluation {
                    seed: 0,
                    terrain: a.terrain,
                    env: &c.config,
                    episodes: a.episodes as usize,
                    resamples: 1000,
                    threads: 1,
                };
                let s = eval::run_episodes(&e, &mut ctrl, None).with_context(|| format!("{}: the victim's evaluation", c.name))?;
                Some((gait, (s.reward_mean, s.velocity_mean, s.falls)))
            }
            None => None,
        };
        let row = Row { speed: speeds[speeds.len() / 2], stand, trot, victim };
        eprintln!("{}: {:.0} control steps/s", c.name, row.speed);
        rows.push((c, row));
    }
    let v3 = &rows[0].1;
    outln!(
        "terrain {}; speed: one env, one thread, the trot, median of {} x {} control steps; episodes of {} steps from the standing pose",
        a.terrain,
        a.reps,
        a.speed_steps,
        a.steps
    );
    outln!();
    let (vh, vs) = match &victim {
        Some(_) => (
            format!(
                " gait: drift (mm) | gait: penetration (mm) | gait: v_x (m/s) | victim ({} episodes): R, V, falls | screen |",
                a.episodes
            ),
            "---|---|---|---|---|",
        ),
        None => (String::new(), ""),
    };
    outln!("| setting | control steps/s | versus_v3 | stand: height (m) | stand: drift (mm) | stand: penetration (mm) | trot: steps | trot: drift (mm) | trot: torque RMS (N m) |{vh}");
    outln!("|---|---|---|---|---|---|---|---|---|{vs}");
    for (c, r) in &rows {
        let name = c.name;
        let fell = if r.trot.fell { " (fell)" } else { "" };
        let v = match &r.victim {
            Some((g, (rew, vx, f))) => {
                let failed = screen(r, v3, c.config.dt);
                let verdict = if failed.is_empty() { "passes".to_string() } else { format!("fails: {}", failed.join(", ")) };
                format!(
                    " {:.3} | {:.2} | {:.3} | {rew:.3}, {vx:.2}, {f} | {verdict} |",
                    g.max_anchor_drift_mm, g.max_penetration_mm, g.mean_vx
                )
            }
            None => String::new(),
        };
        outln!(
            "| {name} | {:.0} | {:.2} | {:.4} | {:.3} | {:.2} | {}{fell} | {:.3} | {:.2} |{v}",
            r.speed,
            r.speed / v3.speed,
            r.stand.final_height,
            r.stand.max_anchor_drift_mm,
            r.stand.max_penetration_mm,
            r.trot.steps,
            r.trot.max_anchor_drift_mm,
            r.trot.torque_rms
        );
    }
    Ok(())
}
