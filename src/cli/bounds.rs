//! The value parsers of the flags that size anything: a value out of its
//! limit (`agmr_repro::spec::limits`) is a usage error naming the flag
//! (exit 2) before anything is allocated; input files must be regular files
//! of bounded size.

use agmr_repro::attack::Method;
use agmr_repro::spec::limits::*;
use clap::builder::{PathBufValueParser, PossibleValuesParser, RangedU64ValueParser, TypedValueParser};
use std::path::PathBuf;

fn ranged<T>(max: u64) -> RangedU64ValueParser<T>
where
    T: TryFrom<u64> + Clone + Send + Sync + 'static,
    <T as TryFrom<u64>>::Error: Send + Sync + 'static + std::error::Error + ToString,
{
    RangedU64ValueParser::<T>::new().range(1..=max)
}

pub fn envs() -> RangedU64ValueParser<usize> {
    ranged(MAX_ENVS as u64)
}
pub fn steps() -> RangedU64ValueParser<usize> {
    ranged(MAX_STEPS as u64)
}
pub fn iterations() -> RangedU64ValueParser<u64> {
    ranged(MAX_ITERATIONS)
}
pub fn episodes() -> RangedU64ValueParser<usize> {
    ranged(MAX_EPISODES as u64)
}
pub fn threads() -> RangedU64ValueParser<usize> {
    ranged(MAX_THREADS as u64)
}
/// Iterations of an attack.
pub fn attack_steps() -> RangedU64ValueParser<usize> {
    ranged(MAX_ATTACK_STEPS as u64)
}
/// Batch rows of a benchmark.
pub fn rows() -> RangedU64ValueParser<usize> {
    ranged(MAX_SAMPLES as u64)
}

/// A method by its registry name; `--help` and a usage error list every
/// name, taken from [`Method::all`] so that no attack is left out.
pub fn method() -> impl TypedValueParser<Value = Method> {
    PossibleValuesParser::new(Method::all().map(Method::name))
        .map(|name| Method::parse(&name).expect("every possible value is a method's name"))
}

/// Seconds of a measurement: finite, in (0, 3600].
pub fn seconds(s: &str) -> Result<f64, String> {
    let x: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if x.is_finite() && x > 0.0 && x <= 3600.0 {
        Ok(x)
    } else {
        Err(format!("{x} is not in (0, 3600]"))
    }
}

/// A finite f32.
pub fn finite(s: &str) -> Result<f32, String> {
    let x: f32 = s.parse().map_err(|e| format!("{e}"))?;
    if x.is_finite() {
        Ok(x)
    } else {
        Err(format!("{x} is not a finite number"))
    }
}

/// A finite f32 > 0 (an attack budget).
pub fn budget(s: &str) -> Result<f32, String> {
    let x = finite(s)?;
    if x > 0.0 {
        Ok(x)
    } else {
        Err(format!("{x} must be > 0"))
    }
}

/// A finite f32 >= 0 (a weight that may switch a term off).
pub fn non_negative(s: &str) -> Result<f32, String> {
    let x = finite(s)?;
    if x >= 0.0 {
        Ok(x)
    } else {
        Err(format!("{x} must be >= 0"))
    }
}

/// A weights file: a regular file of at most [`MAX_WEIGHTS_BYTES`]. Its
/// path may be any bytes (not only UTF-8), as every path flag's.
pub fn weights_file() -> impl TypedValueParser<Value = PathBuf> {
    PathBufValueParser::new().try_map(|p| input_file(p, MAX_WEIGHTS_BYTES))
}

/// A data file (RON): a regular file of at most `ronfile::MAX_DATA_BYTES`.
pub fn data_file() -> impl TypedValueParser<Value = PathBuf> {
    PathBufValueParser::new().try_map(|p| input_file(p, agmr_repro::ronfile::MAX_DATA_BYTES))
}

fn input_file(p: PathBuf, max: u64) -> Result<PathBuf, String> {
    let m = std::fs::metadata(&p).map_err(|e| format!("{}: {e}", p.display()))?;
    if !m.file_type().is_file() {
        return Err(format!("{}: not a regular file", p.display()));
    }
    if m.len() > max {
        return Err(format!("{}: {} bytes, more than the {max} this file may have", p.display(), m.len()));
    }
    Ok(p)
}

/// The most control steps `repro sim` and `repro bench sim` run.
pub const MAX_SIM_STEPS: u64 = 1_000_000;

pub fn sim_steps<T>() -> RangedU64ValueParser<T>
where
    T: TryFrom<u64> + Clone + Send + Sync + 'static,
    <T as TryFrom<u64>>::Error: Send + Sync + 'static + std::error::Error + ToString,
{
    ranged(MAX_SIM_STEPS)
}
