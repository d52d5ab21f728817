//! One environment with the paper's interface (the raisimGymTorch ANYmal
//! task): 34-d observation, 12-d action mapped to PD targets, 400-step
//! episodes, reward -4e-5 sum(tau^2) + 0.3 min(v_x, 4), and a fall when any
//! body other than the shanks and feet touches the ground.

mod check;
mod vec;

pub use check::{check_episode, trot_action, EpisodeCheck};
pub use vec::{StepBatch, VecEnv, VecEnvBuilder};

use crate::robot::{Robot, RobotAsset, RobotBuilder};
use crate::seed::SeedKey;
use crate::terrain::{Terrain, TerrainKind, TerrainParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::math::Vector;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Length of the observation vector (see [`OBS_NAMES`]).
pub const OBS_DIM: usize = 34;
/// Length of the action vector: one PD target offset per joint, leg order.
pub const ACT_DIM: usize = 12;

/// Names of the observation's dimensions, in order (for reports and figures).
pub const OBS_NAMES: [&str; OBS_DIM] = [
    "base_z",
    "up_x",
    "up_y",
    "up_z",
    "q_LF_HAA",
    "q_LF_HFE",
    "q_LF_KFE",
    "q_RF_HAA",
    "q_RF_HFE",
    "q_RF_KFE",
    "q_LH_HAA",
    "q_LH_HFE",
    "q_LH_KFE",
    "q_RH_HAA",
    "q_RH_HFE",
    "q_RH_KFE",
    "v_x",
    "v_y",
    "v_z",
    "w_x",
    "w_y",
    "w_z",
    "qd_LF_HAA",
    "qd_LF_HFE",
    "qd_LF_KFE",
    "qd_RF_HAA",
    "qd_RF_HFE",
    "qd_RF_KFE",
    "qd_LH_HAA",
    "qd_LH_HFE",
    "qd_LH_KFE",
    "qd_RH_HAA",
    "qd_RH_HFE",
    "qd_RH_KFE",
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
    /// Cap on v_x in the reward (m/s): faster running earns nothing more.
    pub velocity_cap: f32,
    /// Reset perturbation: each joint angle gets U(-a, a) rad added.
    pub reset_joint_noise: f32,
    /// Reset perturbation: each base velocity component gets U(-a, a) m/s.
    pub reset_velocity_noise: f32,
    /// A body counts as touching the ground when its deepest contact point is
    /// at most this far apart (m); rapier keeps resting contacts within ~5 mm.
    pub contact_tolerance: f32,
    /// rapier solver iterations per physics step: its substeps, each of
    /// which rebuilds every constraint row.
    pub solver_iterations: usize,
    /// rapier's other passes inside a physics step. Written only when they
    /// differ from [`SolverPasses::V3`], the passes every file before the
    /// setting was made with, so that those keep their keys and bytes and a
    /// spec or file without it reads as them.
    #[serde(skip_serializing_if = "SolverPasses::is_v3")]
    pub passes: SolverPasses,
    /// Which terrain instance an episode runs on.
    pub terrain_draw: TerrainDraw,
    /// The base origin must stay at least this high above the terrain
    /// surface under it (m); lower is a fall. Standing, it is ~0.45 m up and
    /// the trunk box reaches 0.04 m below it, so only a body sunk into or
    /// through the ground gets this low without touching it.
    pub base_clearance: f32,
}

/// rapier's passes inside each of its solver iterations, and its CCD.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverPasses {
    /// Projected Gauss-Seidel iterations per solver iteration, without a
    /// rebuild of the constraint rows (rapier's `num_internal_pgs_iterations`).
    pub pgs_iterations: usize,
    /// Position-stabilisation iterations per solver iteration
    /// (`num_internal_stabilization_iterations`).
    pub stabilization_iterations: usize,
    /// Warm-start the joint constraints with the previous step's impulses
    /// (`warmstart_joints`).
    pub warmstart_joints: bool,
    /// The most CCD substeps; 0 turns continuous collision detection off
    /// (`max_ccd_substeps`).
    pub ccd_substeps: usize,
}

impl SolverPasses {
    /// rapier 0.36's defaults, with which every result up to `CODE_VERSION` 3 was made.
    pub const V3: SolverPasses = SolverPasses { pgs_iterations: 1, stabilization_iterations: 1, warmstart_joints: false, ccd_substeps: 1 };

    /// Whether these are [`SolverPasses::V3`].
    pub fn is_v3(&self) -> bool {
        *self == Self::V3
    }
}

impl Default for SolverPasses {
    fn default() -> Self {
        Self::V3
    }
}

impl EnvConfig {
    /// These settings with the candidate solver setting, the fastest that
    /// passed `repro bench physics`' screen: one solver iteration of two
    /// internal PGS iterations (docs/performance.md, "Choosing the solver setting").
    pub fn with_candidate_solver(&self) -> EnvConfig {
        EnvConfig { solver_iterations: 1, passes: SolverPasses { pgs_iterations: 2, ..SolverPasses::V3 }, ..self.clone() }
    }
}

/// Which terrain instance an episode runs on (flat has only one).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum TerrainDraw {
    /// Every episode draws its own instance from its reset seed, so results
    /// average over terrains rather than depend on one.
    PerEpisode,
    /// One instance per run, from the run's terrain seed.
    Fixed,
}

/// Why an episode ended as a fall.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) enum FallCause {
    /// A body other than the shanks and feet touches the ground.
    Contact,
    /// The base origin is less than `base_clearance` above the surface under it.
    BelowSurface,
    /// The base's up axis points below the horizon.
    UpsideDown,
    /// The base left the terrain's extent.
    OffTerrain,
    /// The physics produced a non-finite state value.
    NonFinite,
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
            passes: SolverPasses::V3,
            terrain_draw: TerrainDraw::PerEpisode,
            base_clearance: 0.05,
        }
    }
}

/// What a control step reports beside the observation and reward.
#[derive(Clone, Debug, PartialEq)]
pub struct StepInfo {
    /// Forward velocity in the base frame (m/s).
    pub vx: f32,
    /// Joint torques of the last physics step (N m), joint order.
    pub(crate) torques: [f32; 12],
    /// World z of the base origin (m).
    pub base_height: f32,
    /// World position of the base origin (m).
    pub(crate) base_pos: [f32; 3],
    /// Terrain surface height under the base (m); None off the terrain.
    pub(crate) ground: Option<f32>,
    /// Foot contacts, leg order.
    pub(crate) feet_contact: [bool; 4],
    /// Why the episode ended as a fall; None when it did not.
    pub(crate) fall: Option<FallCause>,
    /// The episode reached its step limit.
    pub truncated: bool,
}

impl StepInfo {
    /// Whether the episode ended as a fall.
    pub fn fell(&self) -> bool {
        self.fall.is_some()
    }
}

/// The outcome of one control step of an [`Env`].
#[derive(Clone, Debug)]
pub struct Step {
    /// Observation after the step (all zeros when the physics went non-finite).
    pub obs: [f32; OBS_DIM],
    /// Env reward: `torque_coef` sum(tau^2) + `velocity_coef` min(v_x, `velocity_cap`); 0 on a non-finite state.
    pub reward: f32,
    /// The episode ended: a fall, or the step limit was reached.
    pub done: bool,
    /// Velocity, torques, contacts and the fall cause of the step.
    pub info: StepInfo,
}

/// An error of the physics stage: of one env, or of a vector of them.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A single env's action does not have [`ACT_DIM`] values.
    #[error("action has {got} values, expected {ACT_DIM}")]
    ActionSize {
        /// Number of action values given.
        got: usize,
    },
    /// An action value (at this index) is NaN or infinite.
    #[error("non-finite action value at index {0}")]
    ActionNonFinite(usize),
    /// A vector of envs was asked for with zero envs.
    #[error("the number of envs must be positive")]
    NoEnvs,
    /// The actions of a whole vector, of the wrong length.
    #[error("expected {want} action values, got {got}")]
    Actions {
        /// Number of action values given.
        got: usize,
        /// Number expected: envs x [`ACT_DIM`].
        want: usize,
    },
    /// Saved env state of another vector's size.
    #[error("saved env state has {got} episode counters, the vector has {envs} envs")]
    State {
        /// Episode counters in the saved state.
        got: usize,
        /// Envs in this vector.
        envs: usize,
    },
    /// An error of env `env` of a vector, during its episode `episode`.
    #[error("env {env} (episode {episode})")]
    InEnv {
        /// Index of the env in the vector.
        env: usize,
        /// Episode counter of that env when it failed.
        episode: u64,
        /// What went wrong in that env.
        #[source]
        source: Box<EnvError>,
    },
    /// The thread pool of a vector of envs could not be built.
    #[error(transparent)]
    Threads(#[from] rayon::ThreadPoolBuildError),
}

/// Builder of single environments: robot, terrain and settings.
#[derive(Clone)]
#[must_use]
pub struct EnvBuilder {
    /// The robot every env builds.
    pub asset: Arc<RobotAsset>,
    /// The run's instance, used when `config.terrain_draw` is `Fixed` (and before the first reset).
    pub terrain: Arc<Terrain>,
    /// What per-episode instances are built from.
    pub params: Arc<TerrainParams>,
    /// Physics, reward and reset settings of every env.
    pub config: EnvConfig,
}

impl EnvBuilder {
    /// The embedded robot on terrain `kind` built from `terrain_seed`.
    pub fn new(kind: TerrainKind, terrain_seed: &SeedKey) -> Self {
        let asset = RobotAsset::default_asset();
        let params = TerrainParams::default_params();
        let terrain = Terrain::build(kind, &params, terrain_seed, asset.friction);
        Self { asset: Arc::new(asset), terrain: Arc::new(terrain), params: Arc::new(params), config: EnvConfig::default() }
    }

    /// Replaces the env settings.
    pub fn config(mut self, config: EnvConfig) -> Self {
        self.config = config;
        self
    }

    /// Builds one env on the run's terrain instance, reset to the exact standing pose at rest.
    pub fn build(&self) -> Env {
        let mut env = Env {
            cfg: self.config.clone(),
            asset: self.asset.clone(),
            terrain: self.terrain.clone(),
            params: self.params.clone(),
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
    /// The current episode's terrain.
    terrain: Arc<Terrain>,
    params: Arc<TerrainParams>,
    standing: [f32; 12],
    world: PhysicsWorld,
    robot: Option<Robot>,
    step: u32,
    target: [f32; 12],
    torques: [f32; 12],
}

impl Env {
    /// Starts a new episode: the standing pose with a small perturbation drawn
    /// from `seed` (joint angles U(-a, a), base velocity U(-b, b) per axis),
    /// on the terrain instance of key `root(seed)` when terrains are drawn per episode.
    pub fn reset(&mut self, seed: u64) -> [f32; OBS_DIM] {
        let kind = self.terrain.kind;
        if self.cfg.terrain_draw == TerrainDraw::PerEpisode && kind != TerrainKind::Flat {
            let key = SeedKey::root(seed).child("terrain");
            self.terrain = Arc::new(Terrain::build(kind, &self.params, &key, self.asset.friction));
        }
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
        let (ip, passes) = (&mut w.integration_parameters, self.cfg.passes);
        ip.num_solver_iterations = self.cfg.solver_iterations;
        ip.num_internal_pgs_iterations = passes.pgs_iterations;
        ip.num_internal_stabilization_iterations = passes.stabilization_iterations;
        ip.warmstart_joints = passes.warmstart_joints;
        ip.max_ccd_substeps = passes.ccd_substeps;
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
    pub(crate) fn observe(&self) -> [f32; OBS_DIM] {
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
        for (k, &a) in action.iter().enumerate() {
            self.target[k] = self.standing[k] + scale * a;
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

        let mut obs = self.observe();
        let robot = self.robot();
        let p = self.world.bodies[robot.base].translation();
        let base_pos = [p.x, p.y, p.z];
        let mut feet_contact = [false; 4];
        for (f, &c) in feet_contact.iter_mut().zip(&robot.feet) {
            *f = self.touches_ground(c);
        }
        let ground = self.terrain.surface(p.x, p.y);
        let fall = self.fall_cause(&obs, base_pos, ground);
        let (vx, reward) = if fall == Some(FallCause::NonFinite) {
            // A broken state is zeroed, so that nothing downstream computes with it; the fall is counted.
            obs = [0.0; OBS_DIM];
            (0.0, 0.0)
        } else {
            let vx = obs[16];
            let tau2: f32 = self.torques.iter().map(|t| t * t).sum();
            (vx, self.cfg.torque_coef * tau2 + self.cfg.velocity_coef * vx.min(self.cfg.velocity_cap))
        };
        let fell = fall.is_some();
        let truncated = !fell && self.step >= self.cfg.max_steps;
        let info = StepInfo { vx, torques: self.torques, base_height: obs[0], base_pos, ground, feet_contact, fall, truncated };
        Ok(Step { obs, reward, done: fell || truncated, info })
    }

    /// The fall rule, in order: a non-finite state, a fall collider touching
    /// the ground, the base off the terrain, below its surface, upside down.
    fn fall_cause(&self, obs: &[f32; OBS_DIM], base: [f32; 3], ground: Option<f32>) -> Option<FallCause> {
        if obs.iter().chain(&base).chain(&self.torques).any(|x| !x.is_finite()) {
            return Some(FallCause::NonFinite);
        }
        if self.robot().fall_colliders.iter().any(|&c| self.touches_ground(c)) {
            return Some(FallCause::Contact);
        }
        let Some(ground) = ground else {
            return Some(FallCause::OffTerrain);
        };
        if base[2] < ground + self.cfg.base_clearance {
            return Some(FallCause::BelowSurface);
        }
        if obs[3] < 0.0 {
            return Some(FallCause::UpsideDown);
        }
        None
    }

    /// Whether collider `c` (of the robot) touches the terrain: robot colliders
    /// only ever pair with terrain colliders (collision groups).
    fn touches_ground(&self, c: ColliderHandle) -> bool {
        self.world
            .narrow_phase
            .contact_pairs_with(c)
            .any(|pair| pair.find_deepest_contact().is_some_and(|(_, pt)| pt.dist <= self.cfg.contact_tolerance))
    }

    /// The largest distance between a joint's two anchors (m): how far the
    /// solver lets the joint constraint come apart.
    pub(crate) fn anchor_drift(&self) -> f32 {
        let bodies = &self.world.bodies;
        let gap = |j: &crate::robot::build::Joint| {
            let at_parent = bodies[j.parent].position().transform_point(j.anchor);
            (at_parent - bodies[j.child].translation()).length()
        };
        self.robot().joints.iter().map(gap).fold(0.0, f32::max)
    }

    /// The deepest a foot is inside the ground (m, 0 when none is).
    pub(crate) fn foot_penetration(&self) -> f32 {
        let deepest = |c: ColliderHandle| {
            let pairs = self.world.narrow_phase.contact_pairs_with(c);
            pairs.filter_map(|pair| pair.find_deepest_contact().map(|(_, pt)| -pt.dist)).fold(0.0, f32::max)
        };
        self.robot().feet.iter().map(|&c| deepest(c)).fold(0.0, f32::max)
    }

    /// The current episode's terrain instance.
    pub fn terrain(&self) -> &Terrain {
        &self.terrain
    }

    /// Control steps taken in the current episode.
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

#[cfg(test)]
mod tests {
    use super::*;

    fn env(kind: TerrainKind) -> Env {
        let mut e = EnvBuilder::new(kind, &SeedKey::root(0).child("terrain")).build();
        e.reset(1);
        e
    }

    /// Moves the whole robot rigidly by `shift` and turns it by `rot` about
    /// the base origin (no physics step, so no contact is reported).
    fn place(e: &mut Env, shift: Vector, rot: rapier3d::math::Rotation) {
        let robot = e.robot.take().unwrap();
        let origin = e.world.bodies[robot.base].translation();
        for (_, b) in e.world.bodies.iter_mut() {
            let p = *b.position();
            let t = origin + shift + rot * (p.translation - origin);
            b.set_position(Pose::from_parts(t, rot * p.rotation), true);
        }
        e.robot = Some(robot);
    }

    fn cause(e: &Env) -> Option<FallCause> {
        let obs = e.observe();
        let p = e.world.bodies[e.robot().base].translation();
        e.fall_cause(&obs, [p.x, p.y, p.z], e.terrain.surface(p.x, p.y))
    }

    /// The torques as rapier's own API applies them: through mutable
    /// access, which puts every body in the modified set at every step.
    fn set_torques_tracked(robot: &Robot, bodies: &mut RigidBodySet, tau: &[f32; 12]) {
        for b in robot.body_handles() {
            bodies[b].reset_torques(false);
        }
        for (jt, &t) in robot.joints.iter().zip(tau) {
            let axis_world = *bodies[jt.parent].rotation() * jt.axis;
            bodies[jt.child].add_torque(axis_world * t, false);
            bodies[jt.parent].add_torque(axis_world * -t, false);
        }
    }

    #[test]
    fn untracked_torques_give_the_bits_of_rapiers_own_api() {
        // The same episode twice: once through `Env::step`, once with the
        // PD loop written out and the torques applied the tracked way. The
        // bodies' states must agree bit for bit at every control step, on
        // every terrain, with actions that saturate the torque limit too.
        for kind in TerrainKind::ALL {
            let (mut a, mut b) = (env(kind), env(kind));
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            for t in 0..200 {
                let act: Vec<f32> = (0..ACT_DIM).map(|_| 3.0 * (2.0 * rng.gen::<f32>() - 1.0)).collect();
                a.step(&act).unwrap();
                let robot = b.robot.take().unwrap();
                let (kp, kd, limit, scale) = (b.asset.pd.kp, b.asset.pd.kd, b.asset.torque_limit, b.asset.action_scale);
                for _ in 0..b.cfg.substeps {
                    let (q, qd) = robot.joint_state(&b.world.bodies);
                    let mut tau = [0.0; 12];
                    for k in 0..ACT_DIM {
                        tau[k] = (kp * (b.standing[k] + scale * act[k] - q[k]) - kd * qd[k]).clamp(-limit, limit);
                    }
                    set_torques_tracked(&robot, &mut b.world.bodies, &tau);
                    b.world.step();
                }
                b.robot = Some(robot);
                for ((_, x), (_, y)) in a.world.bodies.iter().zip(b.world.bodies.iter()) {
                    let bits = |r: &RigidBody| {
                        let p = r.position();
                        let v = [p.translation.x, p.translation.y, p.translation.z, p.rotation.x, p.rotation.y, p.rotation.z, p.rotation.w];
                        let w = [r.linvel(), r.angvel(), r.user_torque()].map(|v| [v.x, v.y, v.z]);
                        v.into_iter().chain(w.into_iter().flatten()).map(f32::to_bits).collect::<Vec<_>>()
                    };
                    assert_eq!(bits(x), bits(y), "{kind}, control step {t}");
                }
            }
        }
    }

    #[test]
    fn standing_is_no_fall() {
        for kind in TerrainKind::ALL {
            assert_eq!(cause(&env(kind)), None, "{kind}");
        }
    }

    #[test]
    fn a_base_sunk_below_the_surface_is_a_fall() {
        let mut e = env(TerrainKind::Flat);
        let z = e.observe()[0];
        place(&mut e, Vector::new(0.0, 0.0, 0.04 - z), rapier3d::math::Rotation::IDENTITY);
        assert_eq!(cause(&e), Some(FallCause::BelowSurface));
        // Far below, as a body that went through the ground.
        place(&mut e, Vector::new(0.0, 0.0, -1.0), rapier3d::math::Rotation::IDENTITY);
        assert_eq!(cause(&e), Some(FallCause::BelowSurface));
    }

    #[test]
    fn an_upside_down_base_is_a_fall() {
        let mut e = env(TerrainKind::Flat);
        let flip = rapier3d::math::Rotation::from_axis_angle(Vector::X, 2.0);
        place(&mut e, Vector::new(0.0, 0.0, 1.0), flip);
        assert_eq!(cause(&e), Some(FallCause::UpsideDown));
    }

    #[test]
    fn leaving_the_terrain_is_a_fall() {
        for kind in [TerrainKind::Hill, TerrainKind::Obstacle] {
            let mut e = env(kind);
            let h = e.terrain.half_size.unwrap();
            place(&mut e, Vector::new(0.5, h + 0.1, 0.5), rapier3d::math::Rotation::IDENTITY);
            assert_eq!(cause(&e), Some(FallCause::OffTerrain), "{kind}");
        }
    }

    #[test]
    fn a_non_finite_state_ends_the_episode_as_a_fall() {
        let mut e = env(TerrainKind::Flat);
        let mut obs = e.observe();
        obs[20] = f32::NAN;
        assert_eq!(e.fall_cause(&obs, [0.0, 0.0, 0.5], Some(0.0)), Some(FallCause::NonFinite));
        // Through a step: a base whose position is broken.
        let base = e.robot().base;
        e.world.bodies[base].set_translation(Vector::new(f32::NAN, 0.0, 0.5), true);
        let s = e.step(&[0.0; ACT_DIM]).expect("a broken state is a fall, not an error");
        assert_eq!(s.info.fall, Some(FallCause::NonFinite));
        assert!(s.done && s.info.fell() && !s.info.truncated);
        assert!(s.reward == 0.0 && s.obs.iter().all(|x| *x == 0.0));
    }

    #[test]
    fn terrain_instances_follow_the_episode_seed() {
        let mut e = env(TerrainKind::Hill);
        let probe = |e: &Env| (0..20).map(|i| e.terrain().surface(3.0 + i as f32, -(i as f32)).unwrap()).collect::<Vec<_>>();
        e.reset(5);
        let a = probe(&e);
        e.reset(6);
        let b = probe(&e);
        e.reset(5);
        assert_eq!(probe(&e), a, "the same seed gives the same instance");
        assert_ne!(a, b, "another seed gives another instance");
        // With one instance per run, resets keep it.
        let mut f = EnvBuilder::new(TerrainKind::Hill, &SeedKey::root(0).child("terrain"))
            .config(EnvConfig { terrain_draw: TerrainDraw::Fixed, ..EnvConfig::default() })
            .build();
        f.reset(5);
        let c = probe(&f);
        f.reset(6);
        assert_eq!(probe(&f), c);
    }

    #[test]
    fn a_robot_thrown_at_the_ground_never_passes_through_it() {
        // Dropped from 1 m above the surface at 8 m/s down and 4 m/s forward
        // (far harder than any gait's footfall), no collider of the robot gets
        // through the surface under it. Continuous collision detection would
        // not change this: a foot moves 2 cm per physics step at this speed,
        // less than its 3.5 cm radius, so nothing can skip the surface.
        for kind in TerrainKind::ALL {
            for (x, y) in [(3.0, 2.0), (-7.5, 11.0), (14.2, -6.3), (20.0, 20.0)] {
                let mut e = env(kind);
                let z = e.terrain.surface(x, y).unwrap();
                let base_z = e.observe()[0];
                place(&mut e, Vector::new(x, y, z + 1.0 - base_z + 0.5), rapier3d::math::Rotation::IDENTITY);
                for (_, b) in e.world.bodies.iter_mut() {
                    b.set_linvel(Vector::new(4.0, 0.0, -8.0), true);
                }
                for step in 0..60 {
                    e.step(&[0.0; ACT_DIM]).unwrap();
                    for (_, c) in e.world.colliders.iter().filter(|(_, c)| c.parent().is_some()) {
                        let p = c.position().translation;
                        let ground = e.terrain.surface(p.x, p.y).unwrap();
                        let top = c.compute_aabb().maxs.z;
                        // A hard landing presses a foot a few mm in (measured: at most 4.5 mm); through is more.
                        assert!(
                            p.z > ground - 0.01 && top > ground,
                            "{kind} at ({x}, {y}), step {step}: a collider centre at {p:?} (top {top}) under the surface {ground}"
                        );
                    }
                }
            }
        }
    }
}
