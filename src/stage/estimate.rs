//! A rough wall-time estimate of a run's stages, from rates measured on the
//! 2-vCPU Intel Xeon machine the project was built on (docs/performance.md; the reduced
//! goldens' `timings.ron`). Good to about a factor of 2 on a machine of that
//! kind: it is there to say "hours" or "days" before a run starts, not to
//! schedule one.

use super::{StageConfig, StageDef};
use crate::attack::Method;

/// Training samples per second on one thread: victim PPO, the AGMR
/// adversary (the victim's forward pass and the mask network), the defence
/// (PPO under AGMR).
const VICTIM_SPS: f64 = 3_600.0;
const ADVERSARY_SPS: f64 = 5_000.0;
/// PA-AD's director (the adversary's rollout plus the actor's 10 gradient steps per env step).
const PAAD_SPS: f64 = 3_000.0;
const DEFENSE_SPS: f64 = 4_000.0;
/// Robust Sarsa's Q (the victim's rollout and a small TD update).
const SARSA_SPS: f64 = 4_000.0;
/// Evaluation control steps per second on one thread: no attack, a
/// gradient attack (10 steps), EOT-PGD.
const EVAL_CLEAN_SPS: f64 = 6_000.0;
const EVAL_ATTACK_SPS: f64 = 1_800.0;
const EVAL_EOT_SPS: f64 = 1_200.0;

/// How much faster a stage runs on `threads` threads: the learner and the
/// envs of PPO and the defence split well, the adversary's iteration barely
/// (measured 1.0-1.1x), evaluations about 1.5x.
fn speedup(def: &StageDef, threads: usize) -> f64 {
    if threads < 2 {
        return 1.0;
    }
    match def.config {
        StageConfig::TrainVictim { .. } | StageConfig::Defend { .. } => 1.8,
        StageConfig::TrainAdversary { .. }
        | StageConfig::TrainSarl { .. }
        | StageConfig::TrainPaad { .. }
        | StageConfig::TrainSarsa { .. } => 1.05,
        StageConfig::Evaluate { .. } => 1.5,
        _ => 1.0,
    }
}

/// The estimated wall time of computing `def` on `threads` threads (s).
pub fn seconds(def: &StageDef, threads: usize) -> f64 {
    let one = match &def.config {
        StageConfig::TrainVictim { train } => (train.iterations as f64) * (train.ppo.num_envs * train.ppo.steps) as f64 / VICTIM_SPS,
        StageConfig::TrainAdversary { adversary: a, .. } => (a.iterations as f64) * (a.ppo.num_envs * a.ppo.steps) as f64 / ADVERSARY_SPS,
        // The same rollout as the AGMR adversary's, without the attack's gradient: its rate bounds it.
        StageConfig::TrainSarl { sarl: s } => {
            (s.train.iterations as f64) * (s.train.ppo.num_envs * s.train.ppo.steps) as f64 / ADVERSARY_SPS
        }
        // The actor's 10 gradient steps per env step: about PGD-10's cost on top.
        StageConfig::TrainPaad { paad: s } => (s.train.iterations as f64) * (s.train.ppo.num_envs * s.train.ppo.steps) as f64 / PAAD_SPS,
        StageConfig::TrainSarsa { sarsa: s } => (s.train.iterations as f64) * (s.train.num_envs * s.train.steps) as f64 / SARSA_SPS,
        StageConfig::Defend { victim, defense: d, .. } => {
            let envs = d.num_envs.unwrap_or(victim.ppo.num_envs);
            let steps = d.steps.unwrap_or(victim.ppo.steps);
            (d.iterations as f64) * (envs * steps) as f64 / DEFENSE_SPS
        }
        StageConfig::Evaluate { env, attack, episodes, diagnostics, .. } => {
            let rate = match attack {
                Method::None | Method::Random | Method::Agmr | Method::Sarl => EVAL_CLEAN_SPS,
                Method::Eotpgd => EVAL_EOT_SPS,
                _ => EVAL_ATTACK_SPS,
            };
            // The diagnostics draw every attack twice.
            let draws = if *diagnostics && attack.is_attack() { 2.0 } else { 1.0 };
            draws * (*episodes as f64) * env.max_steps as f64 / rate
        }
        StageConfig::ImportVictim { .. }
        | StageConfig::ImportAdversary { .. }
        | StageConfig::ImportDefended { .. }
        | StageConfig::Render { .. } => 0.1,
    };
    one / speedup(def, threads)
}

/// The iterations of a training stage, None for any other.
pub fn iterations(def: &StageDef) -> Option<u64> {
    match &def.config {
        StageConfig::TrainVictim { train } => Some(train.iterations),
        StageConfig::TrainAdversary { adversary, .. } => Some(adversary.iterations),
        StageConfig::TrainSarl { sarl: s } => Some(s.train.iterations),
        StageConfig::TrainPaad { paad: s } => Some(s.train.iterations),
        StageConfig::TrainSarsa { sarsa: s } => Some(s.train.iterations),
        StageConfig::Defend { defense, .. } => Some(defense.iterations),
        _ => None,
    }
}

/// The estimated wall time of computing all of `defs` one after the other (s).
pub fn total(defs: &[StageDef], threads: usize) -> f64 {
    defs.iter().map(|d| seconds(d, threads)).sum()
}

/// The estimated wall time of computing all of `defs` on `threads` threads
/// each, `jobs` stages at a time (s).
pub fn wall(defs: &[StageDef], threads: usize, jobs: usize) -> f64 {
    makespan(defs, &defs.iter().map(|d| seconds(d, threads)).collect::<Vec<_>>(), jobs)
}

/// The wall time of computing all of `defs`, stage `i` taking `secs[i]`,
/// `jobs` at a time (s): the schedule `repro run --jobs` follows (a free job
/// takes the first stage in graph order whose inputs are done). Stages that
/// would share cores are not slowed, so give `jobs x threads` no more than
/// the cores.
pub fn makespan(defs: &[StageDef], secs: &[f64], jobs: usize) -> f64 {
    let Ok(deps) = super::schedule::dependencies(defs) else { return secs.iter().sum() };
    let mut done: Vec<Option<f64>> = vec![None; defs.len()];
    let mut free = vec![0.0_f64; jobs.max(1)];
    while done.iter().any(Option::is_none) {
        let (w, t) = free.iter().copied().enumerate().min_by(|a, b| a.1.total_cmp(&b.1)).expect("at least one job");
        let ready = (0..defs.len()).find(|&i| done[i].is_none() && deps[i].iter().all(|&d| done[d].is_some_and(|f| f <= t)));
        match ready {
            Some(i) => {
                let end = t + secs[i];
                done[i] = Some(end);
                free[w] = end;
            }
            // Nothing is ready yet: this job waits for the next stage to end.
            None => match done.iter().flatten().copied().filter(|&f| f > t).min_by(f64::total_cmp) {
                Some(next) => free[w] = next,
                None => break,
            },
        }
    }
    done.into_iter().flatten().fold(0.0, f64::max)
}

pub use crate::rl::train::human_duration as human;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reduced_table2_estimate_is_near_its_measured_time_and_paper_scale_is_overnight() {
        let loaded = crate::spec::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/specs/table2.ron"))).unwrap();
        let reduced = total(&super::super::graph(&loaded.resolve("reduced").unwrap()), 2);
        // Measured: 741 s with 10 evaluation episodes (2026-12-13); 50 episodes add a few minutes.
        assert!((500.0..2000.0).contains(&reduced), "{reduced}");
        let paper = total(&super::super::graph(&loaded.resolve("paper").unwrap()), 2);
        // Three victims to convergence, 3 x 2000 adversary and 3 x 200 defence iterations:
        // many hours on two threads, so far past the one-hour warning.
        assert!(paper > 12.0 * 3600.0, "{}", human(paper));
        // Two jobs of one thread: the three terrains' chains side by side.
        let plan = super::super::graph(&loaded.resolve("reduced").unwrap());
        let secs: Vec<f64> = plan.iter().map(|d| seconds(d, 1)).collect();
        let (seq, two) = (total(&plan, 1), makespan(&plan, &secs, 2));
        assert!(two < 0.6 * seq && two >= seq / 2.0 - 1e-6, "{two} vs {seq}");
        assert_eq!(makespan(&plan, &secs, 1), seq);
        assert_eq!(human(30.0), "30 s");
        assert_eq!(human(3000.0), "50 min");
        assert_eq!(human(7200.0), "2.0 h");
    }
}
