//! What every layer's error uses: [`ConfigError`], the error of every
//! settings check; [`Chain`], an error's cause chain as one line; and
//! `ensure!`, a check in one line.
//!
//! Each layer has its own error enum (next to its code: `EnvError`,
//! `TrainError`, `EvalError`, `StageError`, ...). An error that wraps
//! another keeps it as its `source`, not in its own message, so that the
//! command line, which prints the chain, says each part once. Where the
//! library itself puts an error into a message (a verdict, a problem of a
//! run folder), [`Chain`] writes the whole chain as the command line would.

use std::fmt;

/// A setting out of its range: one sentence that names the field (e.g.
/// "attack.eps must be finite and > 0, got 0"), and the whole story (no
/// source), so that a spec error can quote it. Every layer's `validate`
/// returns it, and every layer's error takes it as its `Config` variant.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ConfigError(pub String);

/// Displays an error and each of its sources, separated by `": "`.
pub struct Chain<'a>(pub &'a (dyn std::error::Error + 'static));

impl fmt::Display for Chain<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)?;
        let mut next = self.0.source();
        while let Some(e) = next {
            write!(f, ": {e}")?;
            next = e.source();
        }
        Ok(())
    }
}

/// `ensure!(cond, Error::Variant, "...", args)` returns
/// `Err(Error::Variant(format!("...", args)).into())` unless `cond` holds;
/// with [`ConfigError`] as the variant, a settings check.
macro_rules! ensure {
    ($cond:expr, $variant:path, $($msg:tt)+) => {{
        let holds: bool = $cond;
        if !holds {
            return Err($variant(format!($($msg)+)).into());
        }
    }};
}
pub(crate) use ensure;

#[cfg(test)]
mod tests {
    use super::Chain;

    #[derive(Debug, thiserror::Error)]
    #[error("outer")]
    struct Outer(#[source] std::io::Error);

    #[test]
    fn writes_every_cause_once() {
        let e = Outer(std::io::Error::other("inner"));
        assert_eq!(Chain(&e).to_string(), "outer: inner");
    }
}
