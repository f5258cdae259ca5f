//! Observation normalization as ARS V2: running mean and variance of every observation seen
//! in perturbation rollouts (Welford per rollout, merged with Chan's parallel formula in a fixed
//! order), applied as a snapshot that is frozen for a whole iteration.

use serde::{Deserialize, Serialize};

/// Below this standard deviation an input is treated as constant and zeroed (ARS's rule).
pub const MIN_STD: f64 = 1e-7;

/// Running statistics of vectors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningStat {
    /// Samples.
    pub n: u64,
    /// Mean.
    pub mean: Vec<f64>,
    /// Sum of squared deviations.
    pub m2: Vec<f64>,
}

impl RunningStat {
    /// Empty statistics of `dim`-vectors.
    pub fn new(dim: usize) -> RunningStat {
        RunningStat {
            n: 0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
        }
    }

    /// Adds one vector.
    pub fn push(&mut self, x: &[f64]) {
        self.n += 1;
        let n = self.n as f64;
        for ((m, s), &v) in self.mean.iter_mut().zip(&mut self.m2).zip(x) {
            let d = v - *m;
            *m += d / n;
            *s += d * (v - *m);
        }
    }

    /// Merges another's samples into this one (Chan et al.).
    pub fn merge(&mut self, other: &RunningStat) {
        if other.n == 0 {
            return;
        }
        if self.n == 0 {
            self.clone_from(other);
            return;
        }
        let (na, nb) = (self.n as f64, other.n as f64);
        let n = na + nb;
        for k in 0..self.mean.len() {
            let d = other.mean[k] - self.mean[k];
            self.mean[k] += d * nb / n;
            self.m2[k] += other.m2[k] + d * d * na * nb / n;
        }
        self.n += other.n;
    }

    /// The normalization these statistics define (identity with fewer than two samples).
    pub fn snapshot(&self) -> Normalizer {
        let dim = self.mean.len();
        if self.n < 2 {
            return Normalizer::identity(dim);
        }
        let n = self.n as f64;
        Normalizer {
            mean: self.mean.clone(),
            inv_std: self
                .m2
                .iter()
                .map(|s| {
                    let std = (s / (n - 1.0)).sqrt();
                    if std < MIN_STD {
                        0.0
                    } else {
                        1.0 / std
                    }
                })
                .collect(),
        }
    }
}

/// A frozen normalization `(x - mean) / std`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Means.
    pub mean: Vec<f64>,
    /// Reciprocal standard deviations (0 for constant inputs).
    pub inv_std: Vec<f64>,
}

impl Normalizer {
    /// No normalization.
    pub fn identity(dim: usize) -> Normalizer {
        Normalizer {
            mean: vec![0.0; dim],
            inv_std: vec![1.0; dim],
        }
    }

    /// Writes the normalized `x` into `out`.
    pub fn apply(&self, x: &[f64], out: &mut [f64]) {
        for (((o, v), m), s) in out.iter_mut().zip(x).zip(&self.mean).zip(&self.inv_std) {
            *o = (v - m) * s;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merged_statistics_equal_one_pass() {
        let xs: Vec<[f64; 2]> = (0..50)
            .map(|i| [f64::from(i).sin(), 1.0 + 0.01 * f64::from(i)])
            .collect();
        let mut all = RunningStat::new(2);
        xs.iter().for_each(|x| all.push(x));
        let mut a = RunningStat::new(2);
        let mut b = RunningStat::new(2);
        xs[..17].iter().for_each(|x| a.push(x));
        xs[17..].iter().for_each(|x| b.push(x));
        a.merge(&b);
        assert_eq!(a.n, 50);
        for k in 0..2 {
            assert!((a.mean[k] - all.mean[k]).abs() < 1e-12);
            assert!((a.m2[k] - all.m2[k]).abs() < 1e-10);
        }
        // By hand: the second component is 1 + 0.01 i, mean 1.245, sample std
        // 0.01 * sqrt(50 * 51 / 12) = 0.145774.
        let s = all.snapshot();
        assert!((s.mean[1] - 1.245).abs() < 1e-12);
        assert!((1.0 / s.inv_std[1] - 0.145774).abs() < 1e-6);
    }

    #[test]
    fn constant_inputs_are_zeroed() {
        let mut r = RunningStat::new(2);
        r.push(&[1.0, 2.0]);
        r.push(&[1.0, 4.0]);
        let s = r.snapshot();
        let mut out = [9.0; 2];
        s.apply(&[5.0, 3.0], &mut out);
        assert_eq!(out[0], 0.0);
        assert!((out[1] - 0.0).abs() < 1e-12);
    }
}
