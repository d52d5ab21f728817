//! Multi-layer perceptrons of our [`ops::linear`] layers, and the Gaussian
//! policy head.
//!
//! Initialisation follows raisimGymTorch's `MLP` (algo/ppo/module.py), which
//! the paper's victim was trained with: every weight matrix orthogonal with
//! gain sqrt(2) — the output layer too (raisim uses sqrt(2) everywhere; the
//! CleanRL choice of 0.01 for the actor head and 1.0 for the critic head is
//! available through [`MlpBuilder::out_gain`] but not our default) — and
//! biases left at PyTorch's `nn.Linear` default, U(-1/sqrt(in), 1/sqrt(in)).
//! Orthogonalisation is PyTorch's `orthogonal_`: a row-major [out, in] matrix
//! of StandardNormal f64 draws from a seeded ChaCha stream (portable per the
//! notes), transposed when out < in, QR by nalgebra's Householder (no gemm,
//! so no `matrixmultiply` dispatch), Q's columns multiplied by sign(diag R).
//!
//! Parameter names are PyTorch `nn.Sequential` names: linear layer l of an
//! MLP named `actor` has `actor.{2l}.weight` [out, in] and `actor.{2l}.bias`.

use super::ops;
use super::{dev, Dev, Mat, Vec1};
use dfdx::prelude::*;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// An activation function.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Act {
    /// No activation (`y = x`).
    Identity,
    /// LeakyReLU with this negative slope (PyTorch's default 0.01).
    LeakyRelu(f32),
    /// Hyperbolic tangent ([`ops::tanh`], through libm).
    Tanh,
    /// Logistic sigmoid ([`ops::sigmoid`], through libm).
    Sigmoid,
}

impl Act {
    fn apply<T: Tape<f32, Dev>>(self, x: Mat<T>) -> Mat<T> {
        match self {
            Act::Identity => x,
            Act::LeakyRelu(s) => ops::leaky_relu(x, s),
            Act::Tanh => ops::tanh(x),
            Act::Sigmoid => ops::sigmoid(x),
        }
    }
}

/// One named parameter, stored flat; `shape` is its PyTorch shape.
#[derive(Clone, Debug)]
pub struct Param {
    /// PyTorch name, e.g. `actor.0.weight` (also the safetensors name).
    pub name: String,
    /// PyTorch shape, e.g. [out, in] for a weight.
    pub(crate) shape: Vec<usize>,
    /// The values, flat in row-major order (gradients are keyed by its id).
    pub t: Vec1,
}

impl Param {
    /// A parameter holding `data` (row-major); panics unless its length is
    /// the product of `shape`.
    pub fn new(name: impl Into<String>, shape: Vec<usize>, data: Vec<f32>) -> Self {
        let n: usize = shape.iter().product();
        assert_eq!(n, data.len(), "parameter data does not match its shape");
        Param { name: name.into(), shape, t: dev().tensor_from_vec(data, (n,)) }
    }
    /// Number of values.
    pub fn len(&self) -> usize {
        self.t.shape().0
    }
    /// Whether it holds no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The values (a copy).
    pub fn values(&self) -> Vec<f32> {
        ops::data(&self.t)
    }
    /// Overwrites the values in place (the tensor keeps its id, so gradients
    /// of later passes are still found under it).
    pub fn set(&mut self, v: &[f32]) {
        assert_eq!(v.len(), self.len(), "parameter {}: wrong length", self.name);
        self.t.copy_from(v);
    }
}

/// A fully connected layer: `y = x W^T + b`.
#[derive(Clone, Debug)]
pub struct Linear {
    /// Input width.
    pub(crate) in_dim: usize,
    /// Output width.
    pub(crate) out_dim: usize,
    /// Weight W, [out, in] row-major (PyTorch's layout).
    pub w: Param,
    /// Bias b, shape `[out]`.
    pub(crate) b: Param,
}

/// An MLP: linear layers with `hidden_act` between them and `out_act` after
/// the last one.
#[derive(Clone, Debug)]
pub struct Mlp {
    /// The parameter-name prefix (`actor`, `critic`, `mask`, ...).
    pub(crate) name: String,
    /// The linear layers, input side first.
    pub layers: Vec<Linear>,
    /// Activation after every layer but the last.
    pub(crate) hidden_act: Act,
    /// Activation after the last layer.
    pub(crate) out_act: Act,
}

/// Builder for [`Mlp`]; defaults are raisimGymTorch's (LeakyReLU 0.01,
/// gain sqrt(2) on every layer, PyTorch default biases, identity output).
#[derive(Clone, Debug)]
pub struct MlpBuilder {
    name: String,
    input: usize,
    hidden: Vec<usize>,
    output: usize,
    hidden_act: Act,
    out_act: Act,
    out_gain: f64,
}

impl MlpBuilder {
    /// An MLP named `name` (the parameter-name prefix) from `input` to `output`.
    pub fn new(name: &str, input: usize, output: usize) -> Self {
        MlpBuilder {
            name: name.to_string(),
            input,
            hidden: vec![],
            output,
            hidden_act: Act::LeakyRelu(0.01),
            out_act: Act::Identity,
            out_gain: std::f64::consts::SQRT_2,
        }
    }
    /// Hidden layer widths, input side first.
    #[must_use]
    pub fn hidden(mut self, h: &[usize]) -> Self {
        self.hidden = h.to_vec();
        self
    }
    /// Activation between layers (default LeakyReLU 0.01).
    #[must_use]
    pub fn hidden_act(mut self, a: Act) -> Self {
        self.hidden_act = a;
        self
    }
    /// Activation after the last layer (default identity).
    #[must_use]
    pub fn out_act(mut self, a: Act) -> Self {
        self.out_act = a;
        self
    }
    /// Orthogonal gain of the last layer (default sqrt(2)).
    #[must_use]
    pub fn out_gain(mut self, g: f64) -> Self {
        self.out_gain = g;
        self
    }
    /// Draws the weights from `rng` (layer by layer: weight then bias).
    pub fn build(self, rng: &mut ChaCha8Rng) -> Mlp {
        let mut dims = vec![self.input];
        dims.extend(&self.hidden);
        dims.push(self.output);
        let nl = dims.len() - 1;
        let mut layers = Vec::with_capacity(nl);
        for l in 0..nl {
            let (i, o) = (dims[l], dims[l + 1]);
            // Hidden layers take the orthogonal gain sqrt(2), the usual one for ReLU-like layers.
            let gain = if l + 1 == nl { self.out_gain } else { std::f64::consts::SQRT_2 };
            let w = orthogonal(o, i, gain, rng);
            let bound = 1.0 / (i as f64).sqrt();
            let b: Vec<f32> = (0..o).map(|_| ((2.0 * rng.gen::<f64>() - 1.0) * bound) as f32).collect();
            layers.push(Linear {
                in_dim: i,
                out_dim: o,
                w: Param::new(format!("{}.{}.weight", self.name, 2 * l), vec![o, i], w),
                b: Param::new(format!("{}.{}.bias", self.name, 2 * l), vec![o], b),
            });
        }
        Mlp { name: self.name, layers, hidden_act: self.hidden_act, out_act: self.out_act }
    }
}

/// PyTorch's `nn.init.orthogonal_` for a [rows, cols] weight, row-major f32.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut ChaCha8Rng) -> Vec<f32> {
    use nalgebra::DMatrix;
    let draws: Vec<f64> = (0..rows * cols).map(|_| rng.sample::<f64, _>(StandardNormal)).collect();
    let mut a = DMatrix::from_row_slice(rows, cols, &draws);
    let wide = rows < cols;
    if wide {
        a = a.transpose();
    }
    let qr = a.qr();
    let r = qr.r();
    let mut q = qr.q(); // (max x min)
    for c in 0..q.ncols() {
        let d = r[(c, c)];
        let s = if d > 0.0 {
            1.0
        } else if d < 0.0 {
            -1.0
        } else {
            0.0
        };
        for rr in 0..q.nrows() {
            q[(rr, c)] *= s;
        }
    }
    if wide {
        q = q.transpose();
    }
    assert_eq!((q.nrows(), q.ncols()), (rows, cols));
    let mut out = Vec::with_capacity(rows * cols);
    for rr in 0..rows {
        for c in 0..cols {
            out.push((q[(rr, c)] * gain) as f32);
        }
    }
    out
}

impl Mlp {
    /// Input width (of the first layer).
    pub(crate) fn input_dim(&self) -> usize {
        self.layers[0].in_dim
    }
    /// Output width (of the last layer).
    pub fn output_dim(&self) -> usize {
        self.layers.last().unwrap().out_dim
    }

    /// Forward pass on `x: [B, in]`. With `input_grad` the first layer also
    /// passes gradients back to `x` (for attacks); otherwise that product is
    /// skipped.
    pub fn forward<T: Tape<f32, Dev>>(&self, x: Mat<T>, input_grad: bool) -> Mat<T> {
        self.forward_grads(x, input_grad, true)
    }

    /// [`Mlp::forward`], its backward computing the parameters' gradients
    /// only when `param_grads`.
    fn forward_grads<T: Tape<f32, Dev>>(&self, x: Mat<T>, input_grad: bool, param_grads: bool) -> Mat<T> {
        let n = self.layers.len();
        let mut h = x;
        for (l, lin) in self.layers.iter().enumerate() {
            h = ops::linear(h, &lin.w.t, &lin.b.t, lin.out_dim, l > 0 || input_grad, param_grads);
            h = if l + 1 < n { self.hidden_act.apply(h) } else { self.out_act.apply(h) };
        }
        h
    }

    /// Forward pass without a tape on row-major `x` (`batch` rows).
    pub fn infer(&self, x: &[f32], batch: usize) -> Vec<f32> {
        assert_eq!(x.len(), batch * self.input_dim(), "{}: input has the wrong length", self.name);
        let t: Mat = dev().tensor_from_vec(x.to_vec(), (batch, self.input_dim()));
        ops::data(&self.forward(t, false))
    }

    /// The vector-Jacobian product `d(sum_ij out_grad[i,j] * y[i,j]) / dx`,
    /// i.e. the gradient of a loss w.r.t. the input given dLoss/dOutput.
    pub fn input_grad(&self, x: &[f32], batch: usize, out_grad: &[f32]) -> Vec<f32> {
        assert_eq!(out_grad.len(), batch * self.output_dim());
        let xt: Mat = dev().tensor_from_vec(x.to_vec(), (batch, self.input_dim()));
        let g: Mat = dev().tensor_from_vec(out_grad.to_vec(), (batch, self.output_dim()));
        // The input's gradient alone: the weights' would be thrown away.
        let y = self.forward_grads(xt.leaky_trace(), true, false);
        let loss = (y * g).sum::<(), _>();
        let mut grads = loss.backward();
        ops::grad_of(&mut grads, &xt)
    }

    /// The parameters in a fixed order (layer by layer, weight then bias).
    pub fn params(&self) -> Vec<&Param> {
        self.layers.iter().flat_map(|l| [&l.w, &l.b]).collect()
    }
    /// The parameters, mutable, in the order of [`Mlp::params`].
    pub(crate) fn params_mut(&mut self) -> Vec<&mut Param> {
        self.layers.iter_mut().flat_map(|l| [&mut l.w, &mut l.b]).collect()
    }
}

/// A diagonal Gaussian policy with a state-independent std parameter, as
/// raisimGymTorch's `MultivariateGaussianDiagonalCovariance`: the parameter
/// is the std itself (named `std`, init 1.0); a floor is applied by clamping
/// the parameter after each update ([`GaussianPolicy::enforce_min_std`]).
#[derive(Clone, Debug)]
pub struct GaussianPolicy {
    /// The mean network mu(s).
    pub mean: Mlp,
    /// The std per action dimension (the parameter is the std itself), named `std`.
    pub std: Param,
}

/// 0.5 * ln(2 pi), as f32 (the constant raisim's sampler uses).
pub(crate) const HALF_LN_2PI: f32 = 0.918_938_5;

impl GaussianPolicy {
    /// The policy with mean network `mean` and every std at `init_std`.
    pub fn new(mean: Mlp, init_std: f32) -> Self {
        let d = mean.output_dim();
        GaussianPolicy { mean, std: Param::new("std", vec![d], vec![init_std; d]) }
    }
    /// Action dimensions (the mean network's output width).
    pub(crate) fn act_dim(&self) -> usize {
        self.mean.output_dim()
    }
    /// `std = max(std, floor)` element-wise.
    pub fn enforce_min_std(&mut self, floor: f32) {
        let v: Vec<f32> = self.std.values().iter().map(|&s| s.max(floor)).collect();
        self.std.set(&v);
    }

    /// Log-probability of `actions: [B, A]` given means `mu: [B, A]`,
    /// differentiable w.r.t. `mu` and the std parameter:
    /// `sum_j -(a-mu)^2 / (2 std^2) - ln std - 0.5 ln(2 pi)`.
    pub fn log_prob<T: Tape<f32, Dev>>(&self, mu: Mat<T>, actions: &Mat) -> Tensor<(usize,), f32, Dev, T> {
        let (b, a) = *mu.shape();
        // Two views of the std parameter, each with a fresh tape of mu's kind:
        // both send their gradients to the parameter's id. ln(std) is taken
        // on the [A] parameter (libm), then broadcast over the batch.
        let std_b = self.std.t.retaped::<T>().broadcast_like::<_, dfdx::shapes::Axis<0>>(&(b, a));
        let ln_std_b = ops::ln(self.std.t.retaped::<T>()).broadcast_like::<_, dfdx::shapes::Axis<0>>(&(b, a));
        // (mu - a)^2 == (a - mu)^2; mu goes first because the tape rides on the left operand.
        let z = (mu - actions.clone()) / std_b;
        let per = z.square() * (-0.5f32) - ln_std_b - HALF_LN_2PI;
        per.sum::<(usize,), dfdx::shapes::Axis<1>>()
    }

    /// All parameters: the mean network's, then `std`.
    pub fn params(&self) -> Vec<&Param> {
        let mut p = self.mean.params();
        p.push(&self.std);
        p
    }
    /// All parameters, mutable, in the order of [`GaussianPolicy::params`].
    pub fn params_mut(&mut self) -> Vec<&mut Param> {
        let mut p = self.mean.params_mut();
        p.push(&mut self.std);
        p
    }
}
