//! Portable numerics: our own differentiable ops on dfdx's tape, MLPs, the
//! Adam optimiser, safetensors I/O and a matmul benchmark.
//!
//! Every result-bearing number goes through code whose bits do not depend on
//! the CPU, the thread count or the build profile (docs/determinism.md):
//! matmuls through [`kernel`] (fixed k order, no FMA), transcendentals through
//! the `libm` crate ([`ops`]), and only dfdx element-wise / reduction ops that
//! have no CPU dispatch (add, mul, sub, div, square, clamp, maximum,
//! sum, mean, broadcast). dfdx's own matmul, exp, ln, sigmoid and tanh are
//! never used; LeakyReLU is ours too (dfdx's prelu is slow).

// `acc = acc + a * b` is written out on purpose: it shows the one fixed
// order of every result-bearing sum.
#![allow(clippy::assign_op_pattern)]

pub mod adam;
pub mod bench;
pub mod io;
pub mod json;
pub mod kernel;
pub mod mlp;
pub mod ops;

pub(crate) use dfdx::prelude::{Cpu, NoneTape, OwnedTape, Tensor};

/// The dfdx device (CPU).
pub(crate) type Dev = Cpu;
/// A 1-D f32 tensor of run-time length (every parameter is stored flat).
pub type Vec1<T = NoneTape> = Tensor<(usize,), f32, Dev, T>;
/// A 2-D f32 tensor [rows, cols] of run-time size (batches).
pub type Mat<T = NoneTape> = Tensor<(usize, usize), f32, Dev, T>;
/// The tape used when gradients are wanted.
pub type Tp = OwnedTape<f32, Dev>;

/// The CPU device. dfdx's device holds only a (unused here) RNG and a buffer
/// cache, so every call may make its own.
pub fn dev() -> Dev {
    Dev::default()
}
