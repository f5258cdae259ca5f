//! CMA-ES (Hansen's `(mu/mu_w, lambda)` with rank-one and rank-mu updates and cumulative
//! step-size adaptation), as an `ask`/`tell` state machine with seeded sampling, for the small
//! latent searches of MSO (16 dimensions). Candidates are clipped to box bounds when
//! evaluated; the distribution itself is unbounded. The `cmaes` crate drives the objective
//! through a closure, which does not fit a search whose evaluations are batches of rollouts
//! spread over workers, so this is its own implementation (the eigendecomposition is faer's).

use faer::{Mat, Side};
use serde::{Deserialize, Serialize};

use crate::noise::{fill_normal_wide, Domain};

/// A CMA-ES search (maximizing).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cmaes {
    dim: usize,
    lambda: usize,
    mu: usize,
    weights: Vec<f64>,
    mu_eff: f64,
    cc: f64,
    cs: f64,
    c1: f64,
    cmu: f64,
    damps: f64,
    chi_n: f64,
    mean: Vec<f64>,
    sigma: f64,
    /// Covariance, row-major.
    cov: Vec<f64>,
    /// `B D` (columns: eigenvectors scaled by the square roots of the eigenvalues).
    bd: Vec<f64>,
    /// `C^{-1/2}`.
    inv_sqrt: Vec<f64>,
    pc: Vec<f64>,
    ps: Vec<f64>,
    generation: u64,
    seed: u64,
    stream: u64,
    bounds: (f64, f64),
    best: Option<(Vec<f64>, f64)>,
}

impl Cmaes {
    /// A search from `mean` with step `sigma`, default population `4 + floor(3 ln n)`; draws
    /// come from `(seed, Domain::Latent, generation, stream)` (`noise::stream_wide`: a stream
    /// below 2^24 draws what `noise::stream` does).
    pub fn new(mean: Vec<f64>, sigma: f64, bounds: (f64, f64), seed: u64, stream: u64) -> Cmaes {
        let n = mean.len();
        let nf = n as f64;
        let lambda = 4 + (3.0 * nf.ln()).floor() as usize;
        let mu = lambda / 2;
        let raw: Vec<f64> = (0..mu)
            .map(|i| ((lambda as f64 + 1.0) / 2.0).ln() - ((i + 1) as f64).ln())
            .collect();
        let sum: f64 = raw.iter().sum();
        let weights: Vec<f64> = raw.iter().map(|w| w / sum).collect();
        let mu_eff = 1.0 / weights.iter().map(|w| w * w).sum::<f64>();
        let cc = (4.0 + mu_eff / nf) / (nf + 4.0 + 2.0 * mu_eff / nf);
        let cs = (mu_eff + 2.0) / (nf + mu_eff + 5.0);
        let c1 = 2.0 / ((nf + 1.3).powi(2) + mu_eff);
        let cmu =
            (1.0 - c1).min(2.0 * (mu_eff - 2.0 + 1.0 / mu_eff) / ((nf + 2.0).powi(2) + mu_eff));
        let damps = 1.0 + 2.0 * (0.0f64).max(((mu_eff - 1.0) / (nf + 1.0)).sqrt() - 1.0) + cs;
        let chi_n = nf.sqrt() * (1.0 - 1.0 / (4.0 * nf) + 1.0 / (21.0 * nf * nf));
        let mut eye = vec![0.0; n * n];
        for i in 0..n {
            eye[i * n + i] = 1.0;
        }
        Cmaes {
            dim: n,
            lambda,
            mu,
            weights,
            mu_eff,
            cc,
            cs,
            c1,
            cmu,
            damps,
            chi_n,
            mean,
            sigma,
            cov: eye.clone(),
            bd: eye.clone(),
            inv_sqrt: eye,
            pc: vec![0.0; n],
            ps: vec![0.0; n],
            generation: 0,
            seed,
            stream,
            bounds,
            best: None,
        }
    }

    /// Candidates per generation.
    pub fn population(&self) -> usize {
        self.lambda
    }

    /// The best candidate seen (clipped) and its value.
    pub fn best(&self) -> Option<(&[f64], f64)> {
        self.best.as_ref().map(|(x, v)| (x.as_slice(), *v))
    }

    /// The distribution mean, clipped to the bounds.
    pub fn mean(&self) -> Vec<f64> {
        self.mean
            .iter()
            .map(|x| x.clamp(self.bounds.0, self.bounds.1))
            .collect()
    }

    /// This generation's candidates (unclipped); evaluate them clipped ([`Cmaes::clip`]).
    pub fn ask(&self) -> Vec<Vec<f64>> {
        let n = self.dim;
        let mut z = vec![0.0; n * self.lambda];
        fill_normal_wide(
            self.seed,
            Domain::Latent,
            self.generation,
            self.stream,
            &mut z,
        );
        (0..self.lambda)
            .map(|k| {
                let zk = &z[k * n..(k + 1) * n];
                (0..n)
                    .map(|i| {
                        self.mean[i]
                            + self.sigma * (0..n).map(|j| self.bd[i * n + j] * zk[j]).sum::<f64>()
                    })
                    .collect()
            })
            .collect()
    }

    /// A candidate inside the bounds.
    pub fn clip(&self, x: &[f64]) -> Vec<f64> {
        x.iter()
            .map(|v| v.clamp(self.bounds.0, self.bounds.1))
            .collect()
    }

    /// Takes the values (larger is better) of the candidates `ask` returned, in order.
    ///
    /// # Panics
    /// The wrong number of values or candidates.
    pub fn tell(&mut self, candidates: &[Vec<f64>], values: &[f64]) {
        assert_eq!(candidates.len(), self.lambda);
        assert_eq!(values.len(), self.lambda);
        let n = self.dim;
        for (x, &v) in candidates.iter().zip(values) {
            if v.is_finite() && self.best.as_ref().is_none_or(|b| v > b.1) {
                self.best = Some((self.clip(x), v));
            }
        }
        let mut order: Vec<usize> = (0..self.lambda).collect();
        // Best first; non-finite values last; ties by index (deterministic).
        order.sort_by(|&a, &b| {
            let (va, vb) = (values[a], values[b]);
            let key = |v: f64| if v.is_finite() { v } else { f64::NEG_INFINITY };
            key(vb).total_cmp(&key(va)).then(a.cmp(&b))
        });
        let old = self.mean.clone();
        let mut mean = vec![0.0; n];
        for (w, &k) in self.weights.iter().zip(&order[..self.mu]) {
            for i in 0..n {
                mean[i] += w * candidates[k][i];
            }
        }
        let y: Vec<f64> = (0..n).map(|i| (mean[i] - old[i]) / self.sigma).collect();
        // Step-size path.
        let cy: Vec<f64> = (0..n)
            .map(|i| (0..n).map(|j| self.inv_sqrt[i * n + j] * y[j]).sum())
            .collect();
        let a = (self.cs * (2.0 - self.cs) * self.mu_eff).sqrt();
        for i in 0..n {
            self.ps[i] = (1.0 - self.cs) * self.ps[i] + a * cy[i];
        }
        let ps_norm = self.ps.iter().map(|v| v * v).sum::<f64>().sqrt();
        let gen = (self.generation + 1) as f64;
        let h_sig = ps_norm / (1.0 - (1.0 - self.cs).powf(2.0 * gen)).sqrt() / self.chi_n
            < 1.4 + 2.0 / (n as f64 + 1.0);
        let b = (self.cc * (2.0 - self.cc) * self.mu_eff).sqrt();
        for i in 0..n {
            self.pc[i] = (1.0 - self.cc) * self.pc[i] + if h_sig { b * y[i] } else { 0.0 };
        }
        // Covariance.
        let delta = if h_sig {
            0.0
        } else {
            self.cc * (2.0 - self.cc)
        };
        let keep = 1.0 - self.c1 - self.cmu + self.c1 * delta;
        for i in 0..n {
            for j in 0..n {
                let mut rank_mu = 0.0;
                for (w, &k) in self.weights.iter().zip(&order[..self.mu]) {
                    let yi = (candidates[k][i] - old[i]) / self.sigma;
                    let yj = (candidates[k][j] - old[j]) / self.sigma;
                    rank_mu += w * yi * yj;
                }
                self.cov[i * n + j] = keep * self.cov[i * n + j]
                    + self.c1 * self.pc[i] * self.pc[j]
                    + self.cmu * rank_mu;
            }
        }
        self.sigma *= ((self.cs / self.damps) * (ps_norm / self.chi_n - 1.0)).exp();
        self.mean = mean;
        self.generation += 1;
        self.decompose();
    }

    fn decompose(&mut self) {
        let n = self.dim;
        let c = Mat::<f64>::from_fn(n, n, |i, j| {
            0.5 * (self.cov[i * n + j] + self.cov[j * n + i])
        });
        let Ok(evd) = c.self_adjoint_eigen(Side::Lower) else {
            return;
        };
        let u = evd.U();
        let s = evd.S();
        let d: Vec<f64> = (0..n).map(|k| s[k].max(1e-20).sqrt()).collect();
        for i in 0..n {
            for j in 0..n {
                self.bd[i * n + j] = u[(i, j)] * d[j];
                self.inv_sqrt[i * n + j] = (0..n).map(|k| u[(i, k)] * u[(j, k)] / d[k]).sum();
            }
        }
    }
}

/// Maximizes `f` over the box `bounds` from `start` with at most `budget` evaluations
/// (whole generations), returning the best point and value. `f` gets a generation's clipped
/// candidates at once (evaluate them in parallel if you like) and returns their values.
pub fn maximize(
    mut f: impl FnMut(&[Vec<f64>]) -> Vec<f64>,
    start: Vec<f64>,
    sigma: f64,
    bounds: (f64, f64),
    budget: usize,
    seed: u64,
    stream: u64,
) -> (Vec<f64>, f64) {
    let mut es = Cmaes::new(start, sigma, bounds, seed, stream);
    let mut used = 0;
    while used + es.population() <= budget.max(es.population()) {
        let cands = es.ask();
        let clipped: Vec<Vec<f64>> = cands.iter().map(|c| es.clip(c)).collect();
        let values = f(&clipped);
        es.tell(&cands, &values);
        used += es.population();
        if used >= budget {
            break;
        }
    }
    let (x, v) = es.best().expect("at least one generation ran");
    (x.to_vec(), v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_optimum_of_a_shifted_ellipsoid() {
        let target: Vec<f64> = (0..8).map(|i| 0.1 * i as f64 - 0.3).collect();
        let f = |x: &[f64]| {
            -x.iter()
                .zip(&target)
                .enumerate()
                .map(|(i, (a, b))| (1.0 + i as f64) * (a - b).powi(2))
                .sum::<f64>()
        };
        let (best, value) = maximize(
            |c| c.iter().map(|x| f(x)).collect(),
            vec![0.0; 8],
            0.5,
            (-1.0, 1.0),
            3000,
            1,
            0,
        );
        assert!(value > -1e-8, "{value}");
        for (a, b) in best.iter().zip(&target) {
            assert!((a - b).abs() < 1e-4);
        }
    }

    #[test]
    fn deterministic_and_serializable() {
        let f = |c: &[Vec<f64>]| {
            c.iter()
                .map(|x| -x.iter().map(|v| v * v).sum::<f64>())
                .collect()
        };
        let a = maximize(f, vec![0.5; 4], 0.3, (-1.0, 1.0), 120, 7, 3);
        let b = maximize(f, vec![0.5; 4], 0.3, (-1.0, 1.0), 120, 7, 3);
        assert_eq!(a.0, b.0);
        let mut es = Cmaes::new(vec![0.5; 4], 0.3, (-1.0, 1.0), 7, 3);
        let c = es.ask();
        es.tell(&c, &f(&c));
        let json = serde_json::to_string(&es).unwrap();
        let back: Cmaes = serde_json::from_str(&json).unwrap();
        assert_eq!(es, back);
        assert_eq!(es.ask(), back.ask());
    }
}
