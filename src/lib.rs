//! agmr-repro: a bit-exact reproduction of the AGMR paper's experiments.
//!
//! The modules follow the pipeline: robot and terrain -> environment ->
//! networks and PPO -> attacks -> defence -> evaluation -> specs and reports.
#![warn(missing_docs)]

pub mod artifacts;
pub mod attack;
pub mod docs;
pub mod env;
pub mod error;
pub mod eval;
pub mod fsio;
pub mod hash;
pub mod interrupt;
pub mod nn;
pub mod report;
pub mod rl;
pub mod robot;
pub mod ronfile;
pub mod seed;
pub mod spec;
pub mod stage;
pub mod terrain;
pub mod train;
