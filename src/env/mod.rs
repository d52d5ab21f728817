//! One environment with the paper's interface (the raisimGymTorch ANYmal
//! task): 34-d observation, 12-d action mapped to PD targets, 400-step
//! episodes, reward -4e-5 sum(tau^2) + 0.3 min(v_x, 4), and a fall when any
//! body other than the shanks and feet touches the ground.

mod vec;

pub use vec::{StepBatch, VecEnv, VecEnvBuilder};

use crate::robot::{Robot, RobotAsset, RobotBuilder};
use crate::terrain::{Terrain, TerrainKind, TerrainParams};
use crate::seed::SeedKey;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::math::Vector;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

pub const OBS_DIM: usize = 34;
pub const ACT_DIM: usize = 12;

/// Names of the observation's dimensions, in order (for reports and figures).
pub const OBS_NAMES: [&str; OBS_DIM] = [
    "base_z", "up_x", "up_y", "up_z",
    "q_LF_HAA", "q_LF_HFE", "q_LF_KFE", "q_RF_HAA", "q_RF_HFE", "q_RF_KFE",
    "q_LH_HAA", "q_LH_HFE", "q_LH_KFE", "q_RH_HAA", "q_RH_HFE", "q_RH_KFE",
    "v_x", "v_y", "v_z", "w_x", "w_y", "w_z",
    "qd_LF_HAA", "qd_LF_HFE", "qd_LF_KFE", "qd_RF_HAA", "qd_RF_HFE", "qd_RF_KFE",
    "qd_LH_HAA", "qd_LH_HFE", "qd_LH_KFE", "qd_RH_HAA", "qd_RH_HFE", "qd_RH_KFE",
];

/// The environment's settings; defaults follow the reference notes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Physics step (s).
    pub dt: f32,
    /// Physics steps per control step.
    pub substeps: u32,
    /// Control steps per episode.
    pub max_steps: u32,
    /// Coefficient of sum(tau^2) in the reward.
    pub torque_coef: f32,
    /// Coefficient of min(v_x, velocity_cap) in the reward.
    pub velocity_coef: f32,
    pub velocity_cap: f32,
    /// Reset perturbation: each joint angle gets U(-a, a) rad added.
    pub reset_joint_noise: f32,
    /// Reset perturbation: each base velocity component gets U(-a, a) m/s.
    pub reset_velocity_noise: f32,
    /// A body counts as touching the ground when its deepest contact point is
    /// at most this far apart (m); rapier keeps resting contacts within ~5 mm.
    pub contact_tolerance: f32,
    /// rapier solver iterations per physics step.
    pub solver_iterations: usize,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            dt: 0.0025,
            substeps: 4,
            max_steps: 400,
            torque_coef: -4e-5,
            velocity_coef: 0.3,
            velocity_cap: 4.0,
            reset_joint_noise: 0.05,
            reset_velocity_noise: 0.05,
            contact_tolerance: 0.002,
            solver_iterations: 4,
        }
    }
}

/// What a control step reports beside the observation and reward.
#[derive(Clone, Debug, PartialEq)]
pub struct StepInfo {
    /// Forward velocity in the base frame (m/s).
    pub vx: f32,
    /// Joint torques of the last physics step (N m), joint order.
    pub torques: [f32; 12],
    /// World z of the base origin (m).
    pub base_height: f32,
    /// Foot contacts, leg order.
    pub feet_contact: [bool; 4],
    /// Whether a fall collider touches the ground.
    pub fell: bool,
    /// The episode reached its step limit.
    pub truncated: bool,
}

#[derive(Clone, Debug)]
pub struct Step {
    pub obs: [f32; OBS_DIM],
    pub reward: f32,
    pub done: bool,
    pub info: StepInfo,
}

/// An error of the physics stage.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("physics produced a non-finite observation (dimension {dim}, {name}) at control step {step}")]
    NonFinite { step: u32, dim: usize, name: &'static str },
    #[error("action has {got} values, expected {ACT_DIM}")]
    ActionSize { got: usize },
    #[error("non-finite action value at index {0}")]
    ActionNonFinite(usize),
}

/// Builder of single environments: robot, terrain and settings.
#[derive(Clone)]
pub struct EnvBuilder {
    pub asset: Arc<RobotAsset>,
    pub terrain: Arc<Terrain>,
    pub config: EnvConfig,
}

impl EnvBuilder {
    /// The embedded robot on terrain `kind` built from `terrain_seed`.
    pub fn new(kind: TerrainKind, terrain_seed: &SeedKey) -> Self {
        let asset = RobotAsset::default_asset();
        let terrain = Terrain::build(kind, &TerrainParams::default_params(), terrain_seed, asset.friction);
        Self { asset: Arc::new(asset), terrain: Arc::new(terrain), config: EnvConfig::default() }
    }

    pub fn asset(mut self, asset: RobotAsset) -> Self {
        self.asset = Arc::new(asset);
        self
    }

    pub fn terrain(mut self, terrain: Terrain) -> Self {
        self.terrain = Arc::new(terrain);
        self
    }

    pub fn config(mut self, config: EnvConfig) -> Self {
        self.config = config;
        self
    }

    pub fn build(&self) -> Env {
        let mut env = Env {
            cfg: self.config.clone(),
            asset: self.asset.clone(),
            terrain: self.terrain.clone(),
            standing: self.asset.standing(),
            world: PhysicsWorld::new(),
            robot: None,
            step: 0,
            target: self.asset.standing(),
            torques: [0.0; 12],
        };
        env.reset_with(self.asset.standing(), Vector::ZERO);
        env
    }
}

/// One simulated robot on one terrain.
pub struct Env {
    cfg: EnvConfig,
    asset: Arc<RobotAsset>,
    terrain: Arc<Terrain>,
    standing: [f32; 12],
    world: PhysicsWorld,
    robot: Option<Robot>,
    step: u32,
    target: [f32; 12],
    torques: [f32; 12],
}

impl Env {
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// Starts a new episode: the standing pose with a small perturbation drawn
    /// from `seed` (joint angles U(-a, a), base velocity U(-b, b) per axis).
    pub fn reset(&mut self, seed: u64) -> [f32; OBS_DIM] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (a, b) = (self.cfg.reset_joint_noise, self.cfg.reset_velocity_noise);
        let mut q = self.standing;
        for x in &mut q {
            *x += a * (2.0 * rng.gen::<f32>() - 1.0);
        }
        let mut v = [0.0f32; 3];
        for x in &mut v {
            *x = b * (2.0 * rng.gen::<f32>() - 1.0);
        }
        self.reset_with(q, Vector::new(v[0], v[1], v[2]));
        self.observe()
    }

    /// The world is rebuilt from scratch at every reset, so that no solver or
    /// contact cache carries over: a reset env is bit-identical to a new one.
    fn reset_with(&mut self, q: [f32; 12], linvel: Vector) {
        let mut w = PhysicsWorld::new();
        w.gravity = Vector::new(0.0, 0.0, -9.81);
        w.integration_parameters.dt = self.cfg.dt;
        w.integration_parameters.num_solver_iterations = self.cfg.solver_iterations;
        self.terrain.insert(&mut w.colliders);
        let robot = RobotBuilder::new(&self.asset)
            .base_position(Vector::new(0.0, 0.0, self.terrain.start_height + self.asset.base_height))
            .joint_angles(q)
            .linvel(linvel)
            .build(&mut w.bodies, &mut w.colliders, &mut w.impulse_joints);
        self.world = w;
        self.robot = Some(robot);
        self.step = 0;
        self.target = self.standing;
        self.torques = [0.0; 12];
    }

    fn robot(&self) -> &Robot {
        self.robot.as_ref().expect("env is built with a robot")
    }

    /// The 34-d observation (see `OBS_NAMES`).
    pub fn observe(&self) -> [f32; OBS_DIM] {
        let robot = self.robot();
        let bodies = &self.world.bodies;
        let base = &bodies[robot.base];
        let rot = *base.rotation();
        let inv = rot.inverse();
        let up = inv * Vector::Z;
        let lin = inv * base.linvel();
        let ang = inv * base.angvel();
        let (q, qd) = robot.joint_state(bodies);
        let mut o = [0.0; OBS_DIM];
        o[0] = base.translation().z;
        o[1..4].copy_from_slice(&[up.x, up.y, up.z]);
        o[4..16].copy_from_slice(&q);
        o[16..19].copy_from_slice(&[lin.x, lin.y, lin.z]);
        o[19..22].copy_from_slice(&[ang.x, ang.y, ang.z]);
        o[22..34].copy_from_slice(&qd);
        o
    }

    /// One control step: PD targets standing + scale * action, `substeps`
    /// physics steps with our PD torques (clamped at the limit), then reward,
    /// fall check and observation. Does not reset on `done`.
    pub fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        if action.len() != ACT_DIM {
            return Err(EnvError::ActionSize { got: action.len() });
        }
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            return Err(EnvError::ActionNonFinite(i));
        }
        let scale = self.asset.action_scale;
        for k in 0..ACT_DIM {
            self.target[k] = self.standing[k] + scale * action[k];
        }
        let (kp, kd, limit) = (self.asset.pd.kp, self.asset.pd.kd, self.asset.torque_limit);
        let robot = self.robot.take().expect("env is built with a robot");
        for _ in 0..self.cfg.substeps {
            let (q, qd) = robot.joint_state(&self.world.bodies);
            for k in 0..ACT_DIM {
                let t = kp * (self.target[k] - q[k]) - kd * qd[k];
                self.torques[k] = t.clamp(-limit, limit);
            }
            robot.set_torques(&mut self.world.bodies, &self.torques);
            self.world.step();
        }
        self.robot = Some(robot);
        self.step += 1;

        let obs = self.observe();
        if let Some(dim) = obs.iter().position(|x| !x.is_finite()) {
            return Err(EnvError::NonFinite { step: self.step, dim, name: OBS_NAMES[dim] });
        }
        let vx = obs[16];
        let tau2: f32 = self.torques.iter().map(|t| t * t).sum();
        let reward = self.cfg.torque_coef * tau2 + self.cfg.velocity_coef * vx.min(self.cfg.velocity_cap);
        let robot = self.robot();
        let fell = robot.fall_colliders.iter().any(|&c| self.touches_ground(c));
        let mut feet_contact = [false; 4];
        for (f, &c) in feet_contact.iter_mut().zip(&robot.feet) {
            *f = self.touches_ground(c);
        }
        let truncated = !fell && self.step >= self.cfg.max_steps;
        let info = StepInfo { vx, torques: self.torques, base_height: obs[0], feet_contact, fell, truncated };
        Ok(Step { obs, reward, done: fell || truncated, info })
    }

    /// Whether collider `c` (of the robot) touches the terrain: robot colliders
    /// only ever pair with terrain colliders (collision groups).
    fn touches_ground(&self, c: ColliderHandle) -> bool {
        self.world.narrow_phase.contact_pairs_with(c).any(|pair| {
            pair.find_deepest_contact().is_some_and(|(_, pt)| pt.dist <= self.cfg.contact_tolerance)
        })
    }

    pub fn steps_taken(&self) -> u32 {
        self.step
    }

    /// Sets the PD gains (e.g. zero for a passive robot).
    pub fn set_pd(&mut self, kp: f32, kd: f32) {
        let mut a = (*self.asset).clone();
        a.pd.kp = kp;
        a.pd.kd = kd;
        self.asset = Arc::new(a);
    }
}
