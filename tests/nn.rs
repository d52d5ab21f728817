//! Portable numerics: gradient checks, kernel variants bit for bit, a short
//! training loop whose weights hash the same natively, under qemu (Nehalem:
//! no AVX, no FMA) and with 1 or 2 threads, and safetensors I/O.

#![allow(clippy::assign_op_pattern)] // the written-out order is the point

mod common;

use agmr_repro::hash::Hasher;
use agmr_repro::nn::adam::{clip_grad_norm, Adam};
use agmr_repro::nn::kernel::{self, Init, Isa, Lhs, Product};
use agmr_repro::nn::mlp::{Act, GaussianPolicy, MlpBuilder, Param};
use agmr_repro::nn::{dev, io, ops, Mat, Vec1};
use agmr_repro::seed::SeedKey;
use dfdx::prelude::*;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

fn randn(rng: &mut ChaCha8Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.sample::<f32, _>(StandardNormal) * scale).collect()
}

fn rng(label: &str) -> ChaCha8Rng {
    SeedKey::root(42).stream(label)
}

// ---------------------------------------------------------------- kernel

#[test]
fn kernel_matches_f64_reference_and_all_isas_agree() {
    let mut r = rng("kernel");
    let mut isas = vec![Isa::Baseline];
    if std::is_x86_feature_detected!("avx2") {
        isas.push(Isa::Avx2);
    }
    if std::is_x86_feature_detected!("avx512f") {
        isas.push(Isa::Avx512);
    }
    for &(m, k, n) in
        &[(1, 1, 1), (5, 7, 19), (9, 34, 128), (13, 128, 12), (4, 3, 1), (67, 65, 130), (3, 200, 73), (5, 600, 21), (9, 513, 70)]
    {
        let a = randn(&mut r, m * k, 1.0);
        let b = randn(&mut r, k * n, 1.0);
        let bias = randn(&mut r, n, 1.0);
        let mut outs = vec![];
        for &isa in &isas {
            let mut o = vec![0.0f32; m * n];
            kernel::run_isa(isa, Product { m, kk: k, n, lhs: Lhs { data: &a, rs: k, cs: 1 }, b: &b, init: Init::Row(&bias) }, &mut o);
            outs.push(o);
        }
        // The definition, written the slow way: one accumulator per element, k order.
        let mut def = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut acc = bias[j];
                for kk in 0..k {
                    acc = acc + a[i * k + kk] * b[kk * n + j];
                }
                def[i * n + j] = acc;
            }
        }
        for o in &outs {
            assert_eq!(bits(o), bits(&def), "an ISA variant differs from the definition at {m}x{k}x{n}");
        }
        // And it is a matmul (f64 reference, loose tolerance).
        for i in 0..m {
            for j in 0..n {
                let mut acc = bias[j] as f64;
                for kk in 0..k {
                    acc += a[i * k + kk] as f64 * b[kk * n + j] as f64;
                }
                assert!((acc - def[i * n + j] as f64).abs() < 1e-3 * (1.0 + acc.abs()));
            }
        }
        // Transposed (strided) lhs gives the same as an explicit transpose.
        let at = ops::transpose(&a, m, k); // [k, m]
        let mut o1 = vec![0.0f32; m * n];
        let mut o2 = vec![0.0f32; m * n];
        kernel::matmul(m, k, n, Lhs { data: &at, rs: 1, cs: m }, &b, Init::Zero, &mut o1);
        kernel::matmul(m, k, n, Lhs { data: &a, rs: k, cs: 1 }, &b, Init::Zero, &mut o2);
        assert_eq!(bits(&o1), bits(&o2));
    }
}

#[test]
fn kernel_threads_do_not_change_bits() {
    let mut r = rng("threads");
    let (m, k, n) = (1000, 128, 128);
    let a = randn(&mut r, m * k, 1.0);
    let b = randn(&mut r, k * n, 1.0);
    let run = |t: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap();
        pool.install(|| {
            let mut o = vec![0.0f32; m * n];
            kernel::matmul(m, k, n, Lhs { data: &a, rs: k, cs: 1 }, &b, Init::Zero, &mut o);
            o
        })
    };
    assert_eq!(bits(&run(1)), bits(&run(2)));
    assert_eq!(bits(&run(1)), bits(&run(3)));
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

// ---------------------------------------------------------------- gradients

/// Central finite differences of a scalar function in f32 (step h) against
/// the analytic gradient, with a relative tolerance.
fn check_grad(name: &str, x: &[f32], analytic: &[f32], f: &dyn Fn(&[f32]) -> f32, h: f32, tol: f32) {
    assert_eq!(x.len(), analytic.len());
    for i in 0..x.len() {
        let mut xp = x.to_vec();
        xp[i] += h;
        let mut xm = x.to_vec();
        xm[i] -= h;
        let fd = (f(&xp) - f(&xm)) / (2.0 * h);
        let a = analytic[i];
        assert!((fd - a).abs() <= tol * (1.0 + a.abs().max(fd.abs())), "{name}[{i}]: finite difference {fd} vs analytic {a}");
    }
}

#[test]
fn gradcheck_linear() {
    let mut r = rng("gradcheck_linear");
    let (b, i, o) = (5, 7, 9);
    let x = randn(&mut r, b * i, 1.0);
    let w = randn(&mut r, o * i, 0.5);
    let bias = randn(&mut r, o, 0.5);
    let c = randn(&mut r, b * o, 1.0); // loss = sum(c * tanh(linear))
    let loss = |x: &[f32], w: &[f32], bias: &[f32]| -> f32 {
        let xt: Mat = dev().tensor_from_vec(x.to_vec(), (b, i));
        let wt: Vec1 = dev().tensor_from_vec(w.to_vec(), (o * i,));
        let bt: Vec1 = dev().tensor_from_vec(bias.to_vec(), (o,));
        let ct: Mat = dev().tensor_from_vec(c.clone(), (b, o));
        (ops::tanh(ops::linear(xt, &wt, &bt, o, true, true)) * ct).sum::<(), _>().as_vec()[0]
    };
    let xt: Mat = dev().tensor_from_vec(x.clone(), (b, i));
    let wt: Vec1 = dev().tensor_from_vec(w.clone(), (o * i,));
    let bt: Vec1 = dev().tensor_from_vec(bias.clone(), (o,));
    let ct: Mat = dev().tensor_from_vec(c.clone(), (b, o));
    let y = ops::tanh(ops::linear(xt.leaky_trace(), &wt, &bt, o, true, true));
    let mut g = (y * ct.clone()).sum::<(), _>().backward();
    let (gx, gw, gb) = (ops::grad_of(&mut g, &xt), ops::grad_of(&mut g, &wt), ops::grad_of(&mut g, &bt));
    check_grad("dx", &x, &gx, &|v| loss(v, &w, &bias), 1e-2, 1e-2);
    check_grad("dW", &w, &gw, &|v| loss(&x, v, &bias), 1e-2, 1e-2);
    check_grad("db", &bias, &gb, &|v| loss(&x, &w, v), 1e-2, 1e-2);
    // Without the parameters' gradients (an attack's backward) dx keeps its bits.
    let y = ops::tanh(ops::linear(xt.leaky_trace(), &wt, &bt, o, true, false));
    let mut g = (y * ct).sum::<(), _>().backward();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&ops::grad_of(&mut g, &xt)), bits(&gx), "dx without the parameters' gradients");
}

#[test]
fn gradcheck_unary_ops() {
    let mut r = rng("gradcheck_unary");
    let x: Vec<f32> = (0..11).map(|_| r.gen_range(0.2f32..2.0)).collect();
    type F = fn(Vec1<agmr_repro::nn::Tp>) -> Vec1<agmr_repro::nn::Tp>;
    type G = fn(Vec1) -> Vec1;
    let cases: [(&str, F, G); 4] =
        [("exp", ops::exp, ops::exp), ("ln", ops::ln, ops::ln), ("tanh", ops::tanh, ops::tanh), ("sigmoid", ops::sigmoid, ops::sigmoid)];
    for (name, ft, fn_) in cases {
        let xt: Vec1 = dev().tensor_from_vec(x.clone(), (x.len(),));
        let mut g = ft(xt.leaky_trace()).sum::<(), _>().backward();
        let ga = ops::grad_of(&mut g, &xt);
        let f = |v: &[f32]| -> f32 {
            let t: Vec1 = dev().tensor_from_vec(v.to_vec(), (v.len(),));
            fn_(t).sum::<(), _>().as_vec()[0]
        };
        check_grad(name, &x, &ga, &f, 1e-3, 2e-2);
    }
    // Values come from libm.
    let t: Vec1 = dev().tensor_from_vec(x.clone(), (x.len(),));
    let e = ops::exp(t).as_vec();
    for (a, b) in e.iter().zip(&x) {
        assert_eq!(a.to_bits(), libm::expf(*b).to_bits());
    }
}

#[test]
fn gradcheck_policy_log_prob_and_mlp_input_grad() {
    let mut r = rng("gradcheck_policy");
    let mlp = MlpBuilder::new("actor", 6, 3).hidden(&[8, 8]).build(&mut r);
    let mut pol = GaussianPolicy::new(mlp, 1.0);
    pol.std.set(&[0.7, 1.3, 0.4]);
    let b = 4;
    let obs = randn(&mut r, b * 6, 1.0);
    let act = randn(&mut r, b * 3, 1.0);
    let act_t: Mat = dev().tensor_from_vec(act.clone(), (b, 3));
    // loss = sum log_prob(actions | mean(obs)); grads w.r.t. obs, std and a weight.
    let loss_of = |pol: &GaussianPolicy, obs: &[f32]| -> f32 {
        let x: Mat = dev().tensor_from_vec(obs.to_vec(), (b, 6));
        let mu = pol.mean.forward(x, false);
        pol.log_prob(mu, &act_t).sum::<(), _>().as_vec()[0]
    };
    let x: Mat = dev().tensor_from_vec(obs.clone(), (b, 6));
    let mu = pol.mean.forward(x.leaky_trace(), true);
    let mut g = pol.log_prob(mu, &act_t).sum::<(), _>().backward();
    let gx = ops::grad_of(&mut g, &x);
    let gstd = ops::grad_of(&mut g, &pol.std.t);
    let gw0 = ops::grad_of(&mut g, &pol.mean.layers[0].w.t);
    check_grad("d/dobs", &obs, &gx, &|v| loss_of(&pol, v), 1e-2, 2e-2);
    let std0 = pol.std.values();
    check_grad(
        "d/dstd",
        &std0,
        &gstd,
        &|v| {
            let mut p = pol.clone();
            p.std.set(v);
            loss_of(&p, &obs)
        },
        1e-3,
        2e-2,
    );
    let w0 = pol.mean.layers[0].w.values();
    check_grad(
        "d/dW0",
        &w0,
        &gw0,
        &|v| {
            let mut p = pol.clone();
            p.mean.layers[0].w.set(v);
            loss_of(&p, &obs)
        },
        1e-2,
        2e-2,
    );
    // log_prob itself against the closed form.
    let mu = pol.mean.infer(&obs, b);
    let lp = {
        let x: Mat = dev().tensor_from_vec(obs.clone(), (b, 6));
        pol.log_prob(pol.mean.forward(x, false), &act_t).as_vec()
    };
    for i in 0..b {
        let mut want = 0.0f64;
        for j in 0..3 {
            let s = std0[j] as f64;
            let z = (act[i * 3 + j] - mu[i * 3 + j]) as f64 / s;
            want += -0.5 * z * z - s.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        }
        assert!((lp[i] as f64 - want).abs() < 1e-4, "log_prob {} vs {want}", lp[i]);
    }
    // Mlp::input_grad equals the taped gradient of sum(out_grad * y).
    let og = randn(&mut r, b * 3, 1.0);
    let ig = pol.mean.input_grad(&obs, b, &og);
    let f = |v: &[f32]| -> f32 { pol.mean.infer(v, b).iter().zip(&og).map(|(a, c)| a * c).sum() };
    check_grad("input_grad", &obs, &ig, &f, 1e-2, 2e-2);
    // It skips the parameters' gradients and keeps the bits of the training forward's.
    let (x, o): (Mat, Mat) = (dev().tensor_from_vec(obs.clone(), (b, 6)), dev().tensor_from_vec(og.clone(), (b, 3)));
    let mut g = (pol.mean.forward(x.leaky_trace(), true) * o).sum::<(), _>().backward();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&ig), bits(&ops::grad_of(&mut g, &x)), "Mlp::input_grad");
}

#[test]
fn orthogonal_init_is_orthogonal_with_gain() {
    let mut r = rng("ortho");
    for &(rows, cols) in &[(128usize, 34usize), (12, 128), (64, 64)] {
        let g = 2f64.sqrt();
        let w = agmr_repro::nn::mlp::orthogonal(rows, cols, g, &mut r);
        // W W^T = g^2 I when rows <= cols, W^T W = g^2 I otherwise.
        let (p, q) = if rows <= cols { (rows, cols) } else { (cols, rows) };
        for a in 0..p {
            for b in 0..p {
                let mut s = 0.0f64;
                for c in 0..q {
                    let (x, y) = if rows <= cols { (w[a * cols + c], w[b * cols + c]) } else { (w[c * cols + a], w[c * cols + b]) };
                    s += x as f64 * y as f64;
                }
                let want = if a == b { g * g } else { 0.0 };
                assert!((s - want).abs() < 1e-4, "{rows}x{cols}: ({a},{b}) = {s}");
            }
        }
    }
}

#[test]
fn adam_first_step_matches_closed_form_and_clip() {
    let mut p = Param::new("p", vec![3], vec![1.0, -2.0, 0.5]);
    let mut adam = Adam::new(&[3], 0.1);
    let g = vec![vec![0.3f32, -4.0, 0.0]];
    adam.step(&mut [&mut p], &g);
    // After one step Adam moves each coordinate by lr * sign(g) (g != 0), up to eps.
    let v = p.values();
    assert!((v[0] - 0.9).abs() < 1e-6 && (v[1] + 1.9).abs() < 1e-6 && v[2] == 0.5, "{v:?}");
    let mut gs = vec![vec![3.0f32, 4.0], vec![0.0]];
    let n = clip_grad_norm(&mut gs, 0.5);
    assert_eq!(n, 5.0);
    assert!((gs[0][0] - 0.3).abs() < 1e-6 && (gs[0][1] - 0.4).abs() < 1e-6);
}

// ---------------------------------------------------------------- training hash

/// 30 Adam steps of the victim policy network (34 -> 128 -> 128 -> 12 plus
/// std) on seeded data, loss = -mean log_prob + mean squared mean; returns
/// the hash of the final weights.
fn train_hash(batch: usize, steps: usize) -> String {
    let mut r = SeedKey::root(7).stream("nn-train-test");
    let mlp = MlpBuilder::new("actor", 34, 12).hidden(&[128, 128]).build(&mut r);
    let mut pol = GaussianPolicy::new(mlp, 1.0);
    let obs = randn(&mut r, batch * 34, 1.0);
    let act = randn(&mut r, batch * 12, 0.5);
    let act_t: Mat = dev().tensor_from_vec(act, (batch, 12));
    let sizes: Vec<usize> = pol.params().iter().map(|p| p.len()).collect();
    let mut adam = Adam::new(&sizes, 5e-4);
    for _ in 0..steps {
        let x: Mat = dev().tensor_from_vec(obs.clone(), (batch, 34));
        let mu = pol.mean.forward(x.leaky_trace(), false);
        let reg = ops::exp(mu.with_empty_tape() * 0.1).square().mean::<(), _>();
        let lp = pol.log_prob(mu, &act_t).mean::<(), _>();
        let loss = reg - lp;
        let mut g = loss.backward();
        let mut grads: Vec<Vec<f32>> = pol.params().iter().map(|p| ops::grad_of(&mut g, &p.t)).collect();
        clip_grad_norm(&mut grads, 0.5);
        adam.step(&mut pol.params_mut(), &grads);
        pol.enforce_min_std(0.2);
    }
    let mut h = Hasher::new();
    for p in pol.params() {
        h.f32s(&p.values());
    }
    for m in &adam.state.m {
        h.f32s(m);
    }
    h.finish()
}

/// Pinned (the same in debug and release builds): a change here is a change
/// of the numerics and must be deliberate.
#[test]
fn train_hash_is_pinned() {
    let hash = train_hash(64, 30);
    // Leading newline: libtest prints "test name ... " on the same line first.
    println!("\nHASH={hash}");
    assert_eq!(hash, TRAIN_HASH);
}

#[test]
fn train_hash_native_equals_qemu_nehalem() {
    let other = common::qemu_test_hash("train_hash_is_pinned");
    assert_eq!(other, TRAIN_HASH, "trained weights differ between this CPU and qemu -cpu {}", common::OTHER_CPU);
}

const TRAIN_HASH: &str = "08cf97a43fd50854a34605b78d9d56839a9444463ac072910d92e4071b8352d8";

#[test]
fn train_hash_independent_of_threads() {
    let run = |t: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap();
        pool.install(|| train_hash(600, 3))
    };
    assert_eq!(run(1), run(2));
}

// ---------------------------------------------------------------- I/O

#[test]
fn safetensors_roundtrip_and_corruption() {
    let dir = std::env::temp_dir().join(format!("agmr-nn-io-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("policy.safetensors");
    let mut r = rng("io");
    let mlp = MlpBuilder::new("actor", 34, 12).hidden(&[128, 128]).out_act(Act::Identity).build(&mut r);
    let pol = GaussianPolicy::new(mlp, 1.0);
    let extra = vec![io::Named::f32("obs_mean", vec![34], vec![0.5; 34]), io::Named::f32("obs_var", vec![34], vec![2.0; 34])];
    let h1 = io::save_params(&path, &pol.params(), &extra).unwrap();
    let h2 = io::save_params(&path, &pol.params(), &extra).unwrap();
    assert_eq!(h1, h2, "equal contents must give equal bytes");
    let l = io::load(&path).unwrap();
    assert_eq!(l.f32("actor.0.weight", &[128, 34]).unwrap(), &pol.mean.layers[0].w.values()[..]);
    assert_eq!(l.f32("actor.4.bias", &[12]).unwrap().len(), 12);
    let mut other = GaussianPolicy::new(MlpBuilder::new("actor", 34, 12).hidden(&[128, 128]).build(&mut rng("io2")), 0.5);
    l.into_params(&mut other.params_mut()).unwrap();
    for (a, b) in other.params().iter().zip(pol.params()) {
        assert_eq!(a.values(), b.values());
    }
    // Wrong shape: a typed error whose message names the file.
    let e = l.f32("actor.0.weight", &[34, 128]).unwrap_err();
    assert!(matches!(&e, io::FileError::Shape { name, got, .. } if name == "actor.0.weight" && got == &[128, 34]), "{e:?}");
    assert!(e.to_string().contains("policy.safetensors"), "{e}");
    // Missing tensor; a tensor of another type.
    assert!(matches!(l.f32("critic.0.weight", &[1]), Err(io::FileError::Missing { name, .. }) if name == "critic.0.weight"));
    assert!(matches!(l.f64("std", &[12]), Err(io::FileError::Type { want: "F64", .. })));
    // Corruption: one flipped byte.
    let mut bytes = std::fs::read(&path).unwrap();
    let n = bytes.len();
    bytes[n - 3] ^= 1;
    std::fs::write(&path, &bytes).unwrap();
    let e = io::load(&path).unwrap_err();
    assert!(matches!(&e, io::FileError::Corrupt { path: p, got, want, .. } if *p == path && got != want), "{e:?}");
    assert!(e.to_string().contains("policy.safetensors") && e.to_string().contains("corrupt"), "{e}");
    // Missing sidecar: the error names it, and the OS's reason is its source.
    std::fs::remove_file(io::sha_path(&path)).unwrap();
    let e = io::load(&path).unwrap_err();
    assert!(matches!(&e, io::FileError::NoSidecar { sidecar, .. } if *sidecar == io::sha_path(&path)), "{e:?}");
    assert!(std::error::Error::source(&e).is_some());
    // Not a safetensors file at all (with a matching sidecar).
    std::fs::write(&path, b"not a safetensors file").unwrap();
    std::fs::write(io::sha_path(&path), format!("{}  policy.safetensors\n", agmr_repro::hash::sha256_bytes(b"not a safetensors file")))
        .unwrap();
    assert!(matches!(io::load(&path), Err(io::FileError::NotSafetensors { .. })));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn generic_mlp_sizes_for_the_adversary() {
    let mut r = rng("adv");
    let adv = MlpBuilder::new("adv_actor", 34, 34).hidden(&[64, 64, 64]).out_act(Act::Sigmoid).build(&mut r);
    let val = MlpBuilder::new("adv_critic", 34, 1).hidden(&[64, 64, 64]).build(&mut r);
    let x = randn(&mut r, 3 * 34, 1.0);
    let y = adv.infer(&x, 3);
    assert_eq!(y.len(), 3 * 34);
    assert!(y.iter().all(|&v| v > 0.0 && v < 1.0));
    assert_eq!(val.infer(&x, 3).len(), 3);
    assert_eq!(adv.params().len(), 8);
    assert_eq!(adv.params()[6].name, "adv_actor.6.weight");
}
