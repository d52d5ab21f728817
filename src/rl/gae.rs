//! Generalised advantage estimation as raisimGymTorch's
//! `RolloutStorage.compute_returns`, time-major buffers (index t*N + e),
//! f32 arithmetic in its order:
//! `delta = r + (1-d) * gamma * V' - V`, `A = delta + (1-d) * gamma * lambda * A'`,
//! `R = A + V`, where `d` is whether step t ended the episode and V' is the
//! next step's value (the bootstrap `last_values` after the last step).
//! Truncations are handled by the caller, which adds gamma * V(terminal obs)
//! to the reward of a time-limit end, so `d = 1` is right for both ends.

/// Returns (advantages, returns), both T*N.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    last_values: &[f32],
    n: usize,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let len = rewards.len();
    assert!(n > 0 && len.is_multiple_of(n) && values.len() == len && dones.len() == len && last_values.len() == n);
    let t_len = len / n;
    let mut adv = vec![0.0f32; len];
    let mut ret = vec![0.0f32; len];
    let mut a_next = vec![0.0f32; n];
    for t in (0..t_len).rev() {
        for e in 0..n {
            let k = t * n + e;
            let next_v = if t + 1 == t_len { last_values[e] } else { values[k + n] };
            let nnt = if dones[k] { 0.0f32 } else { 1.0 };
            let delta = rewards[k] + nnt * gamma * next_v - values[k];
            let a = delta + nnt * gamma * lambda * a_next[e];
            a_next[e] = a;
            ret[k] = a + values[k];
        }
    }
    for k in 0..len {
        adv[k] = ret[k] - values[k];
    }
    (adv, ret)
}

/// `(a - mean) / (std + 1e-8)` over the whole batch, with the population
/// std (ddof 0): raisim's storage is numpy, whose `.std()` is that (torch's
/// would be the unbiased one). Sums in f64, index order.
pub fn normalise_advantages(adv: &mut [f32]) {
    let n = adv.len();
    if n == 0 {
        return;
    }
    let mut s = 0.0f64;
    for &a in adv.iter() {
        s += a as f64;
    }
    let mean = s / n as f64;
    let mut ss = 0.0f64;
    for &a in adv.iter() {
        let e = a as f64 - mean;
        ss += e * e;
    }
    let std = (ss / n as f64).sqrt();
    for a in adv.iter_mut() {
        *a = ((*a as f64 - mean) / (std + 1e-8)) as f32;
    }
}
