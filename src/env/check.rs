//! The physics check: what a solver setting does to the robot, measured on
//! one episode, so that fewer solver passes are chosen by numbers (joint
//! anchors held together, feet on the ground, the same standing height and
//! gait) rather than by speed alone. `repro bench physics` runs it for each
//! candidate setting beside rapier's defaults.

use super::{EnvBuilder, EnvError, ACT_DIM, OBS_DIM};

/// The open-loop trot of `repro bench sim` and of the physics check: the hip
/// and knee flexion joints of diagonal legs in phase, 2 Hz, amplitude 0.5,
/// env `env`'s phase shifted by 0.1 rad.
pub fn trot_action(t: usize, env: usize, out: &mut [f32]) {
    let phase = 2.0 * std::f32::consts::PI * 2.0 * (t as f32 * 0.01) + env as f32 * 0.1;
    for leg in 0..4 {
        let s = if leg == 0 || leg == 3 { 1.0 } else { -1.0 };
        let w = s * libm::sinf(phase);
        out[3 * leg] = 0.0;
        out[3 * leg + 1] = 0.5 * w;
        out[3 * leg + 2] = -0.5 * w;
    }
}

/// What one episode showed of the physics.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeCheck {
    /// Control steps taken (fewer than asked when the robot fell).
    pub steps: u32,
    /// Whether the episode ended in a fall.
    pub fell: bool,
    /// Base height at the last step (m).
    pub final_height: f32,
    /// Mean base height over the steps (m).
    pub mean_height: f64,
    /// Mean forward velocity over the steps (m/s).
    pub mean_vx: f64,
    /// RMS joint torque over the steps and joints (N m).
    pub torque_rms: f64,
    /// The largest gap between a joint's two anchors at any step's end (mm).
    pub max_anchor_drift_mm: f32,
    /// The deepest a foot went into the ground at any step's end (mm).
    pub max_penetration_mm: f32,
}

/// Runs one episode of at most `steps` control steps from the exact standing
/// pose at rest on `builder`'s terrain instance, each action given by
/// `policy(step, raw observation)`.
pub fn check_episode(
    builder: &EnvBuilder,
    steps: u32,
    mut policy: impl FnMut(usize, &[f32; OBS_DIM]) -> [f32; ACT_DIM],
) -> Result<EpisodeCheck, EnvError> {
    let mut env = builder.build();
    let mut obs = env.observe();
    let mut c = EpisodeCheck {
        steps: 0,
        fell: false,
        final_height: obs[0],
        mean_height: 0.0,
        mean_vx: 0.0,
        torque_rms: 0.0,
        max_anchor_drift_mm: 0.0,
        max_penetration_mm: 0.0,
    };
    let mut tau2 = 0.0f64;
    for t in 0..steps as usize {
        let s = env.step(&policy(t, &obs))?;
        c.steps += 1;
        c.mean_height += s.info.base_height as f64;
        c.mean_vx += s.info.vx as f64;
        tau2 += s.info.torques.iter().map(|&x| x as f64 * x as f64).sum::<f64>();
        c.max_anchor_drift_mm = c.max_anchor_drift_mm.max(1000.0 * env.anchor_drift());
        c.max_penetration_mm = c.max_penetration_mm.max(1000.0 * env.foot_penetration());
        c.final_height = s.info.base_height;
        obs = s.obs;
        if s.info.fell() {
            c.fell = true;
            break;
        }
    }
    let n = c.steps.max(1) as f64;
    c.mean_height /= n;
    c.mean_vx /= n;
    c.torque_rms = (tau2 / (n * ACT_DIM as f64)).sqrt();
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvConfig, SolverPasses};
    use crate::seed::SeedKey;
    use crate::terrain::TerrainKind;

    fn builder(solver_iterations: usize, passes: SolverPasses) -> EnvBuilder {
        let config = EnvConfig { solver_iterations, passes, ..EnvConfig::default() };
        EnvBuilder::new(TerrainKind::Flat, &SeedKey::root(0).child("terrain")).config(config)
    }

    #[test]
    fn standing_holds_the_joints_and_feet_within_millimetres() {
        let c = check_episode(&builder(4, SolverPasses::V3), 400, |_, _| [0.0; ACT_DIM]).unwrap();
        assert!(!c.fell && c.steps == 400, "{c:?}");
        assert!(c.max_anchor_drift_mm > 0.0 && c.max_anchor_drift_mm < 1.0, "{c:?}");
        assert!(c.max_penetration_mm > 0.0 && c.max_penetration_mm < 10.0, "{c:?}");
        assert!((c.final_height - 0.45).abs() < 0.05, "{c:?}");
    }

    #[test]
    fn the_passes_reach_rapier() {
        // One solver iteration and no stabilisation pass let the joints come
        // apart further than rapier's defaults do under a trot: if the
        // setting did not reach rapier, the two would be equal.
        let trot = |t: usize, _: &[f32; OBS_DIM]| {
            let mut a = [0.0; ACT_DIM];
            trot_action(t, 0, &mut a);
            a
        };
        let v3 = check_episode(&builder(4, SolverPasses::V3), 200, trot).unwrap();
        let loose = SolverPasses { stabilization_iterations: 0, ..SolverPasses::V3 };
        let few = check_episode(&builder(1, loose), 200, trot).unwrap();
        assert_ne!(v3, few);
        assert!(few.max_anchor_drift_mm > v3.max_anchor_drift_mm, "{v3:?} {few:?}");
    }
}
