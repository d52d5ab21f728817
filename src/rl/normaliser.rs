//! Running observation normalisation, as raisimGymTorch's
//! `VectorizedEnvironment::updateObservationStatisticsAndNormalize`: one
//! update per observed batch (all envs at one step), population variance of
//! the batch, count starting at 1e-4, mean 0, var 1; then
//! `(x - mean) / sqrt(var + 1e-8)`. Updated during training only.
//!
//! Clipping: the current raisimGymTorch does not clip; older versions and
//! most PPO codes clip normalised observations to +-10, and so do we
//! (`Normaliser::clip`, default 10; `None` turns it off). On its own
//! terrain a committed victim stays within about 6 sigma, but off it the
//! clamp is hit: on the hill, `repro eval --episodes 10` (seed 0) gives the
//! obstacle victim 19 of 3,229 observations beyond 10 sigma (up to 24) and
//! the flat victim 5 of 3,533 (up to 13), so there the two conventions give
//! different actions.
//!
//! Statistics are f64 (raisim: f32); only + - * / and sqrt are used, all
//! exactly rounded IEEE operations, so the bits are portable.

use serde::{Deserialize, Serialize};

/// Running mean and variance per observation dimension.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normaliser {
    /// Running mean per dimension (starts at 0).
    pub mean: Vec<f64>,
    /// Running population variance per dimension (starts at 1).
    pub var: Vec<f64>,
    /// Observations folded in so far (starts at 1e-4, as raisim's).
    pub count: f64,
    /// Normalised values are clamped to [-clip, clip] when set.
    pub(crate) clip: Option<f32>,
}

impl Normaliser {
    /// Fresh statistics for `dim`-wide observations: mean 0, var 1, count 1e-4.
    pub fn new(dim: usize, clip: Option<f32>) -> Self {
        Normaliser { mean: vec![0.0; dim], var: vec![1.0; dim], count: 1e-4, clip }
    }

    /// Observation width.
    pub(crate) fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Folds a batch of `x.len() / dim` rows into the statistics.
    pub fn update(&mut self, x: &[f32]) {
        let d = self.dim();
        assert_eq!(x.len() % d, 0, "normaliser: batch is not a whole number of rows");
        let n = x.len() / d;
        if n == 0 {
            return;
        }
        let nf = n as f64;
        let tot = self.count + nf;
        for j in 0..d {
            let mut s = 0.0f64;
            for i in 0..n {
                s += x[i * d + j] as f64;
            }
            let bm = s / nf;
            let mut ss = 0.0f64;
            for i in 0..n {
                let e = x[i * d + j] as f64 - bm;
                ss += e * e;
            }
            let bv = ss / nf;
            let delta = self.mean[j] - bm;
            let m2 = self.var[j] * self.count + bv * nf + delta * delta * (self.count * nf / tot);
            self.mean[j] = self.mean[j] * (self.count / tot) + bm * (nf / tot);
            self.var[j] = m2 / tot;
        }
        self.count = tot;
    }

    /// Normalises rows of `x` with the current statistics.
    pub fn normalise(&self, x: &[f32]) -> Vec<f32> {
        let d = self.dim();
        assert_eq!(x.len() % d, 0);
        let sd: Vec<f64> = self.var.iter().map(|v| (v + 1e-8).sqrt()).collect();
        x.iter()
            .enumerate()
            .map(|(k, &v)| {
                let j = k % d;
                let z = ((v as f64 - self.mean[j]) / sd[j]) as f32;
                match self.clip {
                    Some(c) => z.clamp(-c, c),
                    None => z,
                }
            })
            .collect()
    }

    /// The derivative of [`Normaliser::normalise`] element-wise: `1 / sd_j`,
    /// or 0 where the clip holds the value (an attack's gradient through the
    /// normaliser, `attack::units`).
    pub fn slope(&self, x: &[f32]) -> Vec<f32> {
        let d = self.dim();
        assert_eq!(x.len() % d, 0);
        x.iter()
            .enumerate()
            .map(|(k, &v)| {
                let j = k % d;
                let sd = (self.var[j] + 1e-8).sqrt();
                let z = ((v as f64 - self.mean[j]) / sd) as f32;
                match self.clip {
                    Some(c) if !(z > -c && z < c) => 0.0,
                    _ => (1.0 / sd) as f32,
                }
            })
            .collect()
    }

    /// `update` (when training) then `normalise`, as raisim's `observe`.
    pub(crate) fn observe(&mut self, x: &[f32], update: bool) -> Vec<f32> {
        if update {
            self.update(x);
        }
        self.normalise(x)
    }
}
