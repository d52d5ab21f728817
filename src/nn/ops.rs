//! Our differentiable ops, plugged into dfdx's tape through its public API
//! (`split_tape`, `Tape::add_backward_op`, `Gradients::get_or_alloc_mut`,
//! `ghost`). They exist because dfdx's versions are not portable: its matmul
//! dispatches to FMA kernels at run time, and its exp/ln/sigmoid/tanh call
//! std, whose f64 versions differ between CPUs. Here every matmul goes
//! through [`kernel`] and every transcendental through `libm`.
//!
//! Inputs must be contiguous tensors (everything dfdx ops return is; only an
//! explicit broadcast is not), since gradients are written by physical index.

use super::kernel::{self, Init, Lhs};
use super::{Dev, Mat, Vec1};
use dfdx::prelude::*;
use rayon::prelude::*;

/// The values of a contiguous tensor (a physical copy; dfdx's `as_vec`
/// walks an index per element and cost 15% of a PPO update). Debug builds
/// check it against `as_vec`, which catches a broadcast or permuted input.
pub(crate) fn data<S: Shape, T>(t: &Tensor<S, f32, Dev, T>) -> Vec<f32> {
    let mut v = vec![0.0f32; t.shape().num_elements()];
    t.copy_into(&mut v);
    debug_assert!(v == t.as_vec() || v.iter().any(|x| x.is_nan()), "ops: input tensor is not contiguous");
    v
}

/// Element-wise work on at least this many elements is split over the
/// current rayon pool, in chunks of [`PAR_CHUNK`]: each element is computed
/// on its own, so the split cannot change a bit. (The PPO update's hidden
/// activations are 10,000 x 128; the test minibatches 256 x 64.)
const PAR_MIN_ELEMS: usize = 1 << 14;
/// Elements per task of a split element-wise op.
const PAR_CHUNK: usize = 1 << 12;

/// Whether element-wise work on `n` elements is split over threads.
fn split(n: usize) -> bool {
    n >= PAR_MIN_ELEMS && rayon::current_num_threads() > 1
}

/// Runs `f(offset, chunk)` over `out`: on chunks of [`PAR_CHUNK`] in
/// parallel when [`split`] says so, else once on the whole of it.
pub(crate) fn for_chunks(out: &mut [f32], f: impl Fn(usize, &mut [f32]) + Sync) {
    if split(out.len()) {
        out.par_chunks_mut(PAR_CHUNK).enumerate().for_each(|(c, o)| f(c * PAR_CHUNK, o));
    } else {
        f(0, out);
    }
}

/// `f(i)` for each of `rows` rows of `width` elements, in row order; the
/// rows are computed in parallel when [`split`] says so for `rows * width`
/// elements. A caller that sums the results does so afterwards, in order.
pub(crate) fn per_row(rows: usize, width: usize, f: impl Fn(usize) -> f32 + Sync) -> Vec<f32> {
    if split(rows * width) {
        (0..rows).into_par_iter().with_min_len((PAR_CHUNK / width.max(1)).max(1)).map(&f).collect()
    } else {
        (0..rows).map(f).collect()
    }
}

/// `g[i] = g[i] + d[i]` (gradient accumulation; separate add, fixed order).
fn add_into(g: &mut [f32], d: &[f32]) {
    assert_eq!(g.len(), d.len(), "gradient length mismatch");
    for_chunks(g, |at, g| {
        for (g, d) in g.iter_mut().zip(&d[at..]) {
            *g = *g + *d;
        }
    });
}

/// Transpose of a row-major `rows x cols` matrix. Every linear layer's
/// forward transposes its weight, which for the small batches of an
/// attack's gradient steps cost as much as the product: so it goes in
/// tiles, whose strided writes stay in cache (a copy: no bit can change).
pub fn transpose(a: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    const TILE: usize = 16;
    assert_eq!(a.len(), rows * cols);
    let mut t = vec![0.0; a.len()];
    for r0 in (0..rows).step_by(TILE) {
        for c0 in (0..cols).step_by(TILE) {
            for r in r0..(r0 + TILE).min(rows) {
                for c in c0..(c0 + TILE).min(cols) {
                    t[c * rows + r] = a[r * cols + c];
                }
            }
        }
    }
    t
}

/// `y = x W^T + b` with `x: [B, in]`, `w` the flat PyTorch-layout weight
/// `[out, in]`, `b: [out]`. Gradients flow to `w` and `b` when
/// `param_grads` (training; an attack wants the input's alone, and `dW`
/// costs as much as the forward) and to `x` when `input_grad`. Every
/// output element is summed in k order (see [`kernel`]); backward:
/// `dW = gy^T x` summed over the batch in row order, `db` = column sums in
/// row order, `dx = gy W` summed in output order, each independent of the
/// others.
pub fn linear<T: Tape<f32, Dev>>(x: Mat<T>, w: &Vec1, b: &Vec1, out_dim: usize, input_grad: bool, param_grads: bool) -> Mat<T> {
    let (bsz, in_dim) = *x.shape();
    assert_eq!(w.shape().0, out_dim * in_dim, "linear: weight is not [{out_dim}, {in_dim}]");
    assert_eq!(b.shape().0, out_dim, "linear: bias is not [{out_dim}]");
    let xv = data(&x);
    let wv = data(w);
    let wt = transpose(&wv, out_dim, in_dim);
    let bv = data(b);
    let mut y = vec![0.0f32; bsz * out_dim];
    kernel::matmul(bsz, in_dim, out_dim, Lhs { data: &xv, rs: in_dim, cs: 1 }, &wt, Init::Row(&bv), &mut y);
    let dev = x.device().clone();
    let (x, mut tape) = x.split_tape();
    let out = dev.tensor_from_vec(y, (bsz, out_dim));
    if T::OWNS_TAPE {
        let (xg, wg, bg, og) = (x.ghost(), w.ghost(), b.ghost(), out.ghost());
        tape.add_backward_op(move |grads| {
            let gy: Vec<f32> = grads.get_or_alloc_mut(&og)?.to_vec();
            if param_grads {
                let dw = weight_grad(bsz, in_dim, out_dim, &xv, &gy);
                add_into(grads.get_or_alloc_mut(&wg)?, &dw);
                kernel::col_sums_into(bsz, out_dim, &gy, grads.get_or_alloc_mut(&bg)?);
            }
            if input_grad {
                let mut dx = vec![0.0f32; bsz * in_dim];
                kernel::matmul(bsz, out_dim, in_dim, Lhs { data: &gy, rs: out_dim, cs: 1 }, &wv, Init::Zero, &mut dx);
                add_into(grads.get_or_alloc_mut(&xg)?, &dx);
            }
            Ok(())
        });
    }
    out.put_tape(tape)
}

/// `dW[o, i] = sum_b gy[b, o] * x[b, i]` (b in order), returned as
/// [out, in]. The kernel vectorises over its output columns, so the product
/// is taken in whichever orientation has the wider rows (the transposed one,
/// `dW^T = x^T gy`, when out > in) and transposed after; `gy*x` and `x*gy`
/// are the same IEEE product, so both orientations give the same bits.
pub(crate) fn weight_grad(bsz: usize, in_dim: usize, out_dim: usize, x: &[f32], gy: &[f32]) -> Vec<f32> {
    let mut dw = vec![0.0f32; out_dim * in_dim];
    if out_dim > in_dim {
        kernel::matmul(in_dim, bsz, out_dim, Lhs { data: x, rs: 1, cs: in_dim }, gy, Init::Zero, &mut dw);
        transpose(&dw, in_dim, out_dim)
    } else {
        kernel::matmul(out_dim, bsz, in_dim, Lhs { data: gy, rs: 1, cs: out_dim }, x, Init::Zero, &mut dw);
        dw
    }
}

/// An element-wise op `y = f(x)` with derivative `df(x, y)`.
fn unary<S: Shape, T: Tape<f32, Dev>>(
    x: Tensor<S, f32, Dev, T>,
    f: impl Fn(f32) -> f32 + Sync,
    df: impl Fn(f32, f32) -> f32 + Sync + 'static,
) -> Tensor<S, f32, Dev, T> {
    let xv = data(&x);
    let mut yv = vec![0.0f32; xv.len()];
    for_chunks(&mut yv, |at, y| {
        for (y, &v) in y.iter_mut().zip(&xv[at..]) {
            *y = f(v);
        }
    });
    let dev = x.device().clone();
    let shape = *x.shape();
    let (x, mut tape) = x.split_tape();
    if T::OWNS_TAPE {
        let y2 = yv.clone();
        let out = dev.tensor_from_vec(yv, shape);
        let (xg, og) = (x.ghost(), out.ghost());
        tape.add_backward_op(move |grads| {
            let gy: Vec<f32> = grads.get_or_alloc_mut(&og)?.to_vec();
            let gx = grads.get_or_alloc_mut(&xg)?;
            assert_eq!(gx.len(), gy.len(), "element-wise op on a non-contiguous tensor");
            for_chunks(gx, |at, gx| {
                for (i, g) in (at..).zip(gx.iter_mut()) {
                    *g = *g + df(xv[i], y2[i]) * gy[i];
                }
            });
            Ok(())
        });
        out.put_tape(tape)
    } else {
        dev.tensor_from_vec(yv, shape).put_tape(tape)
    }
}

/// `exp` via `libm::expf`.
pub fn exp<S: Shape, T: Tape<f32, Dev>>(x: Tensor<S, f32, Dev, T>) -> Tensor<S, f32, Dev, T> {
    unary(x, libm::expf, |_, y| y)
}

/// Natural log via `libm::logf`.
pub fn ln<S: Shape, T: Tape<f32, Dev>>(x: Tensor<S, f32, Dev, T>) -> Tensor<S, f32, Dev, T> {
    unary(x, libm::logf, |x, _| 1.0 / x)
}

/// `tanh` via `libm::tanhf`.
pub fn tanh<S: Shape, T: Tape<f32, Dev>>(x: Tensor<S, f32, Dev, T>) -> Tensor<S, f32, Dev, T> {
    unary(x, libm::tanhf, |_, y| 1.0 - y * y)
}

/// The logistic sigmoid `1 / (1 + exp(-x))` via `libm::expf`.
pub fn sigmoid<S: Shape, T: Tape<f32, Dev>>(x: Tensor<S, f32, Dev, T>) -> Tensor<S, f32, Dev, T> {
    unary(x, sigmoid_f32, |_, y| y * (1.0 - y))
}

/// The scalar sigmoid used everywhere (libm, no std).
pub(crate) fn sigmoid_f32(x: f32) -> f32 {
    1.0 / (1.0 + libm::expf(-x))
}

/// LeakyReLU as PyTorch: `x > 0 ? x : slope * x`, gradient `x > 0 ? 1 : slope`.
/// Our own because dfdx's prelu (built from compare + choose) cost a third of
/// a PPO update.
pub(crate) fn leaky_relu<S: Shape, T: Tape<f32, Dev>>(x: Tensor<S, f32, Dev, T>, slope: f32) -> Tensor<S, f32, Dev, T> {
    unary(x, move |v| if v > 0.0 { v } else { slope * v }, move |v, _| if v > 0.0 { 1.0 } else { slope })
}

/// Reads a gradient as a plain vector (zeros if the tensor got none).
pub fn grad_of<S: Shape, T>(grads: &mut Gradients<f32, Dev>, t: &Tensor<S, f32, Dev, T>) -> Vec<f32> {
    grads.get_or_alloc_mut(t).expect("cpu allocation cannot fail").to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::dev;
    use rand_distr::{Distribution, StandardNormal};

    fn on_threads<R: Send>(t: usize, f: impl FnOnce() -> R + Send) -> R {
        rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap().install(f)
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn split_elementwise_work_keeps_the_bits() {
        // Above the split threshold, with a tail chunk: the forward values,
        // the accumulated input gradient of an element-wise op and a per-row
        // reduction are the same on one thread and on two.
        let (rows, cols) = (333, 128);
        assert!(rows * cols >= PAR_MIN_ELEMS && (rows * cols) % PAR_CHUNK != 0);
        let mut rng = crate::seed::SeedKey::root(3).stream("ops");
        let xv: Vec<f32> = (0..rows * cols).map(|_| StandardNormal.sample(&mut rng)).collect();
        let run = || {
            let x: Mat = dev().tensor_from_vec(xv.clone(), (rows, cols));
            // Three uses of x, so that its gradient is accumulated by the
            // element-wise ops and by the linear layer's input gradient (add_into).
            let w: Vec1 = dev().tensor_from_vec(xv[..cols * cols].to_vec(), (cols * cols,));
            let b: Vec1 = dev().tensor_from_vec(xv[..cols].to_vec(), (cols,));
            let y = leaky_relu(x.leaky_trace(), 0.01) + linear(x.leaky_trace(), &w, &b, cols, true, true);
            let z = exp(tanh(x.leaky_trace()));
            let (yv, zv) = (data(&y), data(&z));
            // A weight per element, so that no two rows' gradients are alike.
            let c: Mat = dev().tensor_from_vec(xv.iter().rev().copied().collect(), (rows, cols));
            let mut g = ((y + z) * c).sum::<(), _>().backward();
            let gx = grad_of(&mut g, &x);
            let sums = per_row(rows, cols, |i| xv[i * cols..(i + 1) * cols].iter().fold(0.0f32, |a, &b| a + b * b));
            (bits(&yv), bits(&zv), bits(&gx), bits(&sums))
        };
        let one = on_threads(1, run);
        assert_eq!(one, on_threads(2, run));
        assert_eq!(one, on_threads(3, run));
    }

    /// The tiled transpose puts every element where the plain one does,
    /// at the network's shapes and at shapes that end inside a tile.
    #[test]
    fn the_tiled_transpose_is_the_transpose() {
        for (rows, cols) in [(128, 34), (34, 128), (128, 128), (12, 128), (1, 7), (7, 1), (17, 33), (16, 16), (0, 5)] {
            let a: Vec<f32> = (0..rows * cols).map(|i| i as f32).collect();
            let t = transpose(&a, rows, cols);
            for r in 0..rows {
                for c in 0..cols {
                    assert_eq!(t[c * rows + r], a[r * cols + c], "{rows} x {cols}: ({r}, {c})");
                }
            }
            assert_eq!(transpose(&t, cols, rows), a, "{rows} x {cols}: twice");
        }
    }
}
