//! agmr-repro: a bit-exact reproduction of the AGMR paper's experiments.
//!
//! The modules follow the pipeline: robot and terrain -> environment ->
//! networks and PPO -> attacks -> defence -> evaluation -> specs and reports.

pub mod hash;
pub mod seed;
pub mod robot;
pub mod terrain;
pub mod env;
pub mod ronfile;
pub mod nn;
pub mod rl;
pub mod attack;
pub mod defense;
pub mod eval;
pub mod stats;
pub mod spec;
pub mod stage;
pub mod report;
pub mod diff;
