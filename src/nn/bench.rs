//! `repro bench nn`: our fixed-order matmul against dfdx's `gemm` path on the
//! victim network's shapes (batch 4096: 34x128, 128x128, 128x12), forward
//! (`y = x W^T`) and both backward products (`dx = gy W`, `dW = gy^T x`),
//! each exactly as [`super::ops::linear`] calls it, on one thread.

use super::kernel::{self, Init, Lhs};
use super::{dev, Mat};
use dfdx::prelude::*;
use std::time::Instant;

/// One measured product.
#[derive(Clone, Debug)]
pub(crate) struct MatmulRow {
    /// e.g. "fwd 4096x34x128" (m x k x n).
    pub(crate) case: String,
    /// Our fixed-order kernel's speed (GFLOP/s).
    pub(crate) ours_gflops: f64,
    /// dfdx's `gemm` speed on the same product (GFLOP/s).
    pub(crate) gemm_gflops: f64,
}

/// The whole benchmark.
#[derive(Clone, Debug)]
pub struct BenchReport {
    /// Three rows per layer shape of the victim: forward, dx and dW.
    pub(crate) rows: Vec<MatmulRow>,
    /// Total flops / total time, ours.
    pub(crate) ours_gflops: f64,
    /// Total flops / total time, dfdx gemm.
    pub(crate) gemm_gflops: f64,
    /// The instruction set our kernel ran with.
    pub(crate) isa: String,
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "{:<22} {:>12} {:>12}", "product (m x k x n)", "ours GF/s", "gemm GF/s")?;
        for r in &self.rows {
            writeln!(f, "{:<22} {:>12.2} {:>12.2}", r.case, r.ours_gflops, r.gemm_gflops)?;
        }
        writeln!(f, "{:<22} {:>12.2} {:>12.2}", "total", self.ours_gflops, self.gemm_gflops)?;
        write!(f, "ours/gemm = {:.2} (kernel ISA: {}, one thread)", self.ours_gflops / self.gemm_gflops, self.isa)
    }
}

fn fill(n: usize, seed: u32) -> Vec<f32> {
    // A cheap deterministic pattern; values do not matter for timing.
    (0..n).map(|i| (((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8) as f32 / 16777216.0) - 0.5).collect()
}

/// Seconds per call of `f`, timed over at least `min_s` seconds.
fn time_it(min_s: f64, mut f: impl FnMut()) -> f64 {
    f();
    let mut reps = 1usize;
    loop {
        let t = Instant::now();
        for _ in 0..reps {
            f();
        }
        let dt = t.elapsed().as_secs_f64();
        if dt >= min_s {
            return dt / reps as f64;
        }
        reps *= 2;
    }
}

/// Runs the benchmark on one thread; `min_s` seconds per measurement
/// (0.2 is plenty). Wall-clock numbers: for logs only, never hashed.
/// The dW product runs through `super::ops::weight_grad` (with its
/// orientation choice and transpose, as training does it).
pub fn bench_matmul(batch: usize, min_s: f64) -> BenchReport {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("rayon pool");
    pool.install(|| run(batch, min_s))
}

fn run(batch: usize, min_s: f64) -> BenchReport {
    let d = dev();
    let mut rows = vec![];
    let (mut fl, mut t_ours, mut t_gemm) = (0.0f64, 0.0f64, 0.0f64);
    for &(i, o) in &[(34usize, 128usize), (128, 128), (128, 12)] {
        let x = fill(batch * i, 1);
        let w = fill(o * i, 2); // [out, in]
        let wt = super::ops::transpose(&w, o, i); // [in, out]
        let bias = fill(o, 3);
        let gy = fill(batch * o, 4);
        let xt: Mat = d.tensor_from_vec(x.clone(), (batch, i));
        let wtt: Mat = d.tensor_from_vec(wt.clone(), (i, o));
        let wtn: Mat = d.tensor_from_vec(w.clone(), (o, i));
        let gyt: Mat = d.tensor_from_vec(gy.clone(), (batch, o));
        let mut y = vec![0.0f32; batch * o];
        let mut dx = vec![0.0f32; batch * i];
        let mut dw = vec![0.0f32; o * i];
        let cases: [(String, usize, usize, usize); 3] = [
            (format!("fwd {batch}x{i}x{o}"), batch, i, o),
            (format!("dx  {batch}x{o}x{i}"), batch, o, i),
            (format!("dW  {o}x{batch}x{i}"), o, batch, i),
        ];
        for (c, (name, m, k, n)) in cases.iter().enumerate() {
            let flops = 2.0 * (*m * *k * *n) as f64;
            let ours = match c {
                0 => time_it(min_s, || kernel::matmul_serial(batch, i, o, Lhs { data: &x, rs: i, cs: 1 }, &wt, Init::Row(&bias), &mut y)),
                1 => time_it(min_s, || kernel::matmul_serial(batch, o, i, Lhs { data: &gy, rs: o, cs: 1 }, &w, Init::Zero, &mut dx)),
                _ => time_it(min_s, || {
                    dw = super::ops::weight_grad(batch, i, o, &x, &gy);
                }),
            };
            let gemm = match c {
                0 => time_it(min_s, || {
                    std::hint::black_box(xt.clone().matmul(wtt.clone()));
                }),
                1 => time_it(min_s, || {
                    std::hint::black_box(gyt.clone().matmul(wtn.clone()));
                }),
                _ => time_it(min_s, || {
                    let gtt = gyt.clone().permute::<(usize, usize), dfdx::shapes::Axes2<1, 0>>();
                    std::hint::black_box(gtt.matmul(xt.clone()));
                }),
            };
            fl += flops;
            t_ours += ours;
            t_gemm += gemm;
            rows.push(MatmulRow { case: name.clone(), ours_gflops: flops / ours / 1e9, gemm_gflops: flops / gemm / 1e9 });
        }
    }
    BenchReport { rows, ours_gflops: fl / t_ours / 1e9, gemm_gflops: fl / t_gemm / 1e9, isa: format!("{:?}", kernel::detected_isa()) }
}
