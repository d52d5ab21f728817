//! A rough wall-time estimate of a run's stages, from rates measured on the
//! project's 2-core build machine (REPRODUCE.md, Performance; the reduced
//! goldens' `timings.ron`). Good to about a factor of 2 on a machine of that
//! kind: it is there to say "hours" or "days" before a run starts, not to
//! schedule one.

use super::{StageConfig, StageDef};

/// Training samples per second on one thread: victim PPO, the AGMR
/// adversary (the victim's forward pass and the mask network), the defence
/// (PPO under AGMR).
const VICTIM_SPS: f64 = 3_600.0;
const ADVERSARY_SPS: f64 = 5_000.0;
const DEFENSE_SPS: f64 = 4_000.0;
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
        StageConfig::TrainAdversary { .. } => 1.05,
        StageConfig::Evaluate { .. } => 1.5,
        _ => 1.0,
    }
}

/// The estimated wall time of computing `def` on `threads` threads (s).
pub fn seconds(def: &StageDef, threads: usize) -> f64 {
    let one = match &def.config {
        StageConfig::TrainVictim { train } => (train.iterations as f64) * (train.ppo.num_envs * train.ppo.steps) as f64 / VICTIM_SPS,
        StageConfig::TrainAdversary { adversary: a, .. } => (a.iterations as f64) * (a.num_envs * a.steps) as f64 / ADVERSARY_SPS,
        StageConfig::Defend { victim, defense: d, .. } => {
            let envs = d.num_envs.unwrap_or(victim.ppo.num_envs);
            let steps = d.steps.unwrap_or(victim.ppo.steps);
            (d.iterations as f64) * (envs * steps) as f64 / DEFENSE_SPS
        }
        StageConfig::Evaluate { env, attack, episodes, diagnostics, .. } => {
            let rate = match attack.as_str() {
                "none" | "random" | "agmr" => EVAL_CLEAN_SPS,
                "eotpgd" => EVAL_EOT_SPS,
                _ => EVAL_ATTACK_SPS,
            };
            // The diagnostics draw every attack twice.
            let draws = if *diagnostics && attack != "none" { 2.0 } else { 1.0 };
            draws * (*episodes as f64) * env.max_steps as f64 / rate
        }
        StageConfig::ImportVictim { .. } | StageConfig::Render { .. } => 0.1,
    };
    one / speedup(def, threads)
}

/// The estimated wall time of computing all of `defs` one after the other (s).
pub fn total(defs: &[StageDef], threads: usize) -> f64 {
    defs.iter().map(|d| seconds(d, threads)).sum()
}

pub use crate::rl::train::human_duration as human;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reduced_table2_estimate_is_near_its_measured_time_and_paper_scale_is_days() {
        let loaded = crate::spec::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/specs/table2.ron"))).unwrap();
        let reduced = total(&super::super::graph(&loaded.resolve("reduced").unwrap()), 2);
        // Measured: 741 s with 10 evaluation episodes (2026-12-13); 50 episodes add a few minutes.
        assert!((500.0..2000.0).contains(&reduced), "{reduced}");
        let paper = total(&super::super::graph(&loaded.resolve("paper").unwrap()), 2);
        assert!(paper > 86400.0, "{}", human(paper));
        assert_eq!(human(30.0), "30 s");
        assert_eq!(human(3000.0), "50 min");
        assert_eq!(human(7200.0), "2.0 h");
    }
}
