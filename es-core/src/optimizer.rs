//! The ES family as one `ask`/`tell` state machine: ES (the paper's Algorithm 1, antithetic,
//! optional centered ranks), ARS V2-t (the paper's baseline), guided ES (Algorithm 2) and the
//! guided meta ES update of Algorithm 3 (top-b directions, decay of step and sigma).
//!
//! One iteration: [`Optimizer::ask`] says which directions to evaluate (`0..N`, each at
//! `theta + sigma eps` and `theta - sigma eps`); anyone can rebuild a direction's `eps` with
//! [`Optimizer::perturbation`] from the job seed, the iteration and the direction index (plus
//! the published subspace for the guided methods); [`Optimizer::tell`] takes the reward pairs in
//! direction order and updates the parameters. The whole state serializes (checkpoints), and a
//! resumed optimizer continues on the same bits.
//!
//! Updates, with `dr_i = r+_i - r-_i`:
//! - ES: `g = 1/(2 N sigma) sum_i dr_i eps_i` (rewards replaced by centered ranks in
//!   `[-0.5, 0.5]` if `fitness_shaping`), `theta += eta g`;
//! - ARS V2-t: keep the `b` directions with the largest `max(r+, r-)`, `sigma_R` the standard
//!   deviation of their `2b` rewards, `theta += eta / (b sigma_R) sum_kept dr_i eps_i` (ARS folds
//!   sigma into eta: no `1/sigma`);
//! - guided ES: `g = beta/(2 sigma N) sum_i dr_i eps_i`, `theta += eta g`, `g` joins the subspace;
//! - guided meta ES: top `b` as ARS, `g = 1/(b sigma sigma_R) sum_kept dr_i eps_i`,
//!   `theta += eta g`, `g` joins the subspace, then `eta *= xi`, `sigma *= xi`. The paper's
//!   Algorithm 3 does not divide by `sigma_R`; with rewards of order 1e4 and `eta = 1` its step
//!   would be huge, and the reference implementation (PNNL's PARS/MSO, derived from ARS) divides
//!   by the reward standard deviation, so this does too (`normalize_rewards`, on by default).
//!
//! Guided perturbations: `eps = sqrt(alpha) e' + sqrt((1 - alpha) n / k) U e''` with `e'` in
//! `R^n`, `e''` in `R^k` standard normal, so `Cov(eps) = alpha I + (1 - alpha)(n/k) U U^T` has
//! the trace of `I`: `sigma` keeps its ES meaning and `alpha = 1` is plain ES. The paper's eq. 9
//! and 10 write `Sigma = alpha^2 I + (1 - alpha)^2 U U^T` and `eps = alpha e' + (1 - alpha) e''`;
//! that is the same family with a different split of the variance (its trace,
//! `alpha^2 n + (1 - alpha)^2 k`, shrinks the search for `alpha < 1`), and the guided ES paper's
//! own code uses the trace-preserving form used here. Until the subspace has a direction, the
//! guided methods sample plain `e'`.

use serde::{Deserialize, Serialize};

use crate::noise::{fill_normal, perturbation_in_basis, Domain};
use crate::normalizer::Normalizer;
use crate::subspace::Subspace;
use crate::work::VersionContext;

/// The algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Antithetic ES (Algorithm 1).
    Es,
    /// ARS V2-t.
    Ars,
    /// Guided ES (Algorithm 2).
    GuidedEs,
    /// Guided meta ES (Algorithm 3's update).
    GuidedMetaEs,
}

/// Settings; the defaults are the paper's table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizerConfig {
    /// Algorithm.
    pub method: Method,
    /// Directions per iteration, N.
    pub directions: u32,
    /// Top directions kept, b (ARS, guided meta ES).
    pub top_directions: u32,
    /// Noise standard deviation, sigma.
    pub sigma: f64,
    /// Step size, eta.
    pub step_size: f64,
    /// Weight of the isotropic part, alpha (guided methods).
    pub alpha: f64,
    /// Surrogate gradients kept, k (guided methods).
    pub subspace: usize,
    /// Gradient scale, beta (guided ES).
    pub beta: f64,
    /// Decay of eta and sigma per iteration, xi (guided meta ES).
    pub decay: f64,
    /// Centered-rank fitness shaping (ES).
    pub fitness_shaping: bool,
    /// Divide by the standard deviation of the rewards used (ARS, guided meta ES).
    pub normalize_rewards: bool,
    /// Job seed.
    pub seed: u64,
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        OptimizerConfig {
            method: Method::GuidedMetaEs,
            directions: 128,
            top_directions: 64,
            sigma: 2.0,
            step_size: 1.0,
            alpha: 0.5,
            subspace: 16,
            beta: 1.0,
            decay: 0.998,
            fitness_shaping: false,
            normalize_rewards: true,
            seed: 0,
        }
    }
}

/// A config that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("optimizer field `{field}`: {message}")]
pub struct ConfigError {
    /// The field.
    pub field: &'static str,
    /// What was expected.
    pub message: String,
}

impl OptimizerConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// The first field out of range, by name.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field: &'static str, message: String| Err(ConfigError { field, message });
        if self.directions == 0 || self.directions >= crate::noise::MAX_DIRECTIONS {
            return bad("directions", format!("in 1..2^24, got {}", self.directions));
        }
        if matches!(self.method, Method::Ars | Method::GuidedMetaEs)
            && !(1..=self.directions).contains(&self.top_directions)
        {
            return bad(
                "top_directions",
                format!(
                    "in 1..=directions ({}), got {}",
                    self.directions, self.top_directions
                ),
            );
        }
        if !(self.sigma > 0.0 && self.sigma.is_finite()) {
            return bad("sigma", format!("positive, got {}", self.sigma));
        }
        if !(self.step_size > 0.0 && self.step_size.is_finite()) {
            return bad("step_size", format!("positive, got {}", self.step_size));
        }
        if !(0.0..=1.0).contains(&self.alpha) {
            return bad("alpha", format!("in [0, 1], got {}", self.alpha));
        }
        if !(self.decay > 0.0 && self.decay <= 1.0) {
            return bad("decay", format!("in (0, 1], got {}", self.decay));
        }
        if !(self.beta > 0.0 && self.beta.is_finite()) {
            return bad("beta", format!("positive, got {}", self.beta));
        }
        Ok(())
    }
}

/// What to evaluate this iteration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ask {
    /// Iteration number (0-based).
    pub iteration: u64,
    /// Directions `0..directions`, each at both signs.
    pub directions: u32,
    /// The noise scale in force.
    pub sigma: f64,
}

/// What an update did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TellReport {
    /// Iteration just completed.
    pub iteration: u64,
    /// Mean, largest and smallest of the `2N` rewards.
    pub mean_reward: f64,
    /// Largest.
    pub max_reward: f64,
    /// Smallest.
    pub min_reward: f64,
    /// Directions used in the update.
    pub directions_used: u32,
    /// Norm of the parameter change.
    pub step_norm: f64,
}

/// The optimizer state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Optimizer {
    config: OptimizerConfig,
    params: Vec<f64>,
    iteration: u64,
    sigma: f64,
    step_size: f64,
    subspace: Subspace,
}

impl Optimizer {
    /// Starts from `params`.
    ///
    /// # Errors
    /// A config out of range.
    pub fn new(config: OptimizerConfig, params: Vec<f64>) -> Result<Optimizer, ConfigError> {
        config.validate()?;
        let k = match config.method {
            Method::GuidedEs | Method::GuidedMetaEs => config.subspace,
            Method::Es | Method::Ars => 0,
        };
        Ok(Optimizer {
            sigma: config.sigma,
            step_size: config.step_size,
            subspace: Subspace::new(params.len(), k),
            config,
            params,
            iteration: 0,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &[f64] {
        &self.params
    }

    /// The config.
    pub fn config(&self) -> &OptimizerConfig {
        &self.config
    }

    /// Iterations completed.
    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    /// The subspace (guided methods; published to workers with each iteration).
    pub fn subspace(&self) -> &Subspace {
        &self.subspace
    }

    /// Adds an externally computed surrogate gradient to the subspace (guided methods).
    pub fn add_surrogate(&mut self, g: &[f64]) {
        self.subspace.push(g);
    }

    /// This iteration's work.
    pub fn ask(&self) -> Ask {
        Ask {
            iteration: self.iteration,
            directions: self.config.directions,
            sigma: self.sigma,
        }
    }

    fn guided(&self) -> bool {
        matches!(self.config.method, Method::GuidedEs | Method::GuidedMetaEs)
            && self.subspace.k() > 0
    }

    /// The unit-scale perturbation `eps` of `direction` in this iteration.
    pub fn perturbation(&self, direction: u32, out: &mut [f64]) {
        perturbation(
            self.config.seed,
            self.iteration,
            direction,
            if self.guided() {
                Some((&self.subspace, self.config.alpha))
            } else {
                None
            },
            out,
        );
    }

    /// What a rollout of this parameter version needs (published to workers once per
    /// version): parameters, noise scale and seed, the guided basis in force, and `normalizer`.
    pub fn context(&self, normalizer: Normalizer) -> VersionContext {
        let guided = self.guided();
        VersionContext {
            version: self.iteration,
            seed: self.config.seed,
            sigma: self.sigma,
            alpha: if guided { self.config.alpha } else { 1.0 },
            basis_k: if guided { self.subspace.k() } else { 0 },
            basis: if guided {
                self.subspace.basis().to_vec()
            } else {
                Vec::new()
            },
            params: self.params.clone(),
            normalizer,
        }
    }

    /// `theta + sign sigma eps` for `direction` (`sign` = +1 or -1).
    pub fn perturbed(&self, direction: u32, sign: f64, out: &mut [f64]) {
        self.perturbation(direction, out);
        for (o, p) in out.iter_mut().zip(&self.params) {
            *o = p + sign * self.sigma * *o;
        }
    }

    /// `sum_d w_d eps_d` over `weights` (sorted by direction). Regenerating the perturbations
    /// is the update's main cost, so it runs on all cores; the directions are cut into
    /// [`GRADIENT_CHUNKS`] fixed chunks summed in order, so the bits do not depend on the
    /// number of cores. With a guided basis, `eps = sqrt(alpha) z + c U zeta`: the `U` part of
    /// the sum is one product `c U (sum_d w_d zeta_d)` instead of one per direction.
    fn weighted_perturbations(&self, weights: &[(u32, f64)]) -> Vec<f64> {
        let n = self.params.len();
        let guided = self.guided();
        let k = if guided { self.subspace.k() } else { 0 };
        let (a, c) = if guided {
            let alpha = self.config.alpha;
            (alpha.sqrt(), ((1.0 - alpha) * n as f64 / k as f64).sqrt())
        } else {
            (1.0, 0.0)
        };
        let chunk = weights.len().div_ceil(GRADIENT_CHUNKS).max(1);
        let chunks: Vec<&[(u32, f64)]> = weights.chunks(chunk).collect();
        let partial = |ws: &[(u32, f64)]| -> (Vec<f64>, Vec<f64>) {
            let mut z_sum = vec![0.0; n];
            let mut zeta_sum = vec![0.0; k];
            let mut draw = vec![0.0; n + k];
            for &(d, w) in ws {
                fill_normal(
                    self.config.seed,
                    Domain::Perturbation,
                    self.iteration,
                    d,
                    &mut draw,
                );
                for (s, z) in z_sum.iter_mut().zip(&draw[..n]) {
                    *s += w * z;
                }
                for (s, z) in zeta_sum.iter_mut().zip(&draw[n..]) {
                    *s += w * z;
                }
            }
            (z_sum, zeta_sum)
        };
        let threads = std::thread::available_parallelism()
            .map_or(1, |t| t.get())
            .min(chunks.len());
        let parts: Vec<(Vec<f64>, Vec<f64>)> = if threads <= 1 || weights.len() * n < 1 << 20 {
            chunks.iter().map(|ws| partial(ws)).collect()
        } else {
            let per = chunks.len().div_ceil(threads);
            std::thread::scope(|scope| {
                let handles: Vec<_> = chunks
                    .chunks(per)
                    .map(|group| {
                        scope.spawn(move || group.iter().map(|ws| partial(ws)).collect::<Vec<_>>())
                    })
                    .collect();
                handles
                    .into_iter()
                    .flat_map(|h| h.join().expect("a gradient thread panicked"))
                    .collect()
            })
        };
        let mut z = vec![0.0; n];
        let mut zeta = vec![0.0; k];
        for (zs, ks) in &parts {
            for (a, b) in z.iter_mut().zip(zs) {
                *a += b;
            }
            for (a, b) in zeta.iter_mut().zip(ks) {
                *a += b;
            }
        }
        let mut g: Vec<f64> = z.iter().map(|v| a * v).collect();
        if k > 0 {
            self.subspace.add_combination(&zeta, c, &mut g);
        }
        g
    }

    /// Takes the reward pairs `(r+, r-)` of directions `0..N` in order and updates.
    ///
    /// # Panics
    /// The wrong number of pairs.
    pub fn tell(&mut self, rewards: &[(f64, f64)]) -> TellReport {
        let cfg = self.config.clone();
        assert_eq!(
            rewards.len(),
            cfg.directions as usize,
            "one pair per direction"
        );
        let all: Vec<f64> = rewards.iter().flat_map(|&(a, b)| [a, b]).collect();
        let mean = all.iter().sum::<f64>() / all.len() as f64;
        let max = all.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let min = all.iter().copied().fold(f64::INFINITY, f64::min);

        // Which directions, with which weights.
        let mut weights: Vec<(u32, f64)> = Vec::new();
        let n_dir = cfg.directions as usize;
        match cfg.method {
            Method::Es | Method::GuidedEs => {
                let shaped = if cfg.fitness_shaping && cfg.method == Method::Es {
                    centered_ranks(&all)
                } else {
                    all.clone()
                };
                let scale = match cfg.method {
                    Method::Es => 1.0 / (2.0 * n_dir as f64 * self.sigma),
                    _ => cfg.beta / (2.0 * n_dir as f64 * self.sigma),
                };
                for i in 0..n_dir {
                    weights.push((i as u32, scale * (shaped[2 * i] - shaped[2 * i + 1])));
                }
            }
            Method::Ars | Method::GuidedMetaEs => {
                let kept = top_directions(rewards, cfg.top_directions as usize);
                let mut used: Vec<f64> = Vec::with_capacity(2 * kept.len());
                for &i in &kept {
                    used.push(rewards[i].0);
                    used.push(rewards[i].1);
                }
                let sd = std_dev(&used);
                let norm = if cfg.normalize_rewards && sd > 0.0 {
                    sd
                } else {
                    1.0
                };
                let b = kept.len() as f64;
                let scale = match cfg.method {
                    Method::Ars => 1.0 / (b * norm),
                    _ => 1.0 / (b * self.sigma * norm),
                };
                for &i in &kept {
                    weights.push((i as u32, scale * (rewards[i].0 - rewards[i].1)));
                }
            }
        }
        // g in a fixed order: by direction index.
        weights.sort_by_key(|w| w.0);
        let g = self.weighted_perturbations(&weights);
        let mut step_sq = 0.0;
        for (p, gi) in self.params.iter_mut().zip(&g) {
            let d = self.step_size * gi;
            *p += d;
            step_sq += d * d;
        }
        if matches!(cfg.method, Method::GuidedEs | Method::GuidedMetaEs) {
            self.subspace.push(&g);
        }
        if cfg.method == Method::GuidedMetaEs {
            self.step_size *= cfg.decay;
            self.sigma *= cfg.decay;
        }
        let report = TellReport {
            iteration: self.iteration,
            mean_reward: mean,
            max_reward: max,
            min_reward: min,
            directions_used: weights.len() as u32,
            step_norm: step_sq.sqrt(),
        };
        self.iteration += 1;
        report
    }
}

/// Directions of an update are summed in this many fixed chunks (see
/// `Optimizer::weighted_perturbations`): more than any coordinator's cores, few enough that
/// the partial sums stay cheap.
pub const GRADIENT_CHUNKS: usize = 16;

/// The perturbation of `(seed, iteration, direction)`, guided by `subspace` with weight
/// `alpha` when given.
pub fn perturbation(
    seed: u64,
    iteration: u64,
    direction: u32,
    subspace: Option<(&Subspace, f64)>,
    out: &mut [f64],
) {
    match subspace {
        Some((s, alpha)) => {
            perturbation_in_basis(seed, iteration, direction, s.basis(), s.k(), alpha, out)
        }
        None => perturbation_in_basis(seed, iteration, direction, &[], 0, 1.0, out),
    }
}

/// Indices of the `b` directions with the largest `max(r+, r-)`; ties at the cut keep the lower
/// index (deterministic).
fn top_directions(rewards: &[(f64, f64)], b: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..rewards.len()).collect();
    idx.sort_by(|&i, &j| {
        let (a, c) = (
            rewards[i].0.max(rewards[i].1),
            rewards[j].0.max(rewards[j].1),
        );
        c.total_cmp(&a).then(i.cmp(&j))
    });
    idx.truncate(b.min(rewards.len()));
    idx
}

fn std_dev(x: &[f64]) -> f64 {
    if x.len() < 2 {
        return 0.0;
    }
    let m = x.iter().sum::<f64>() / x.len() as f64;
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64).sqrt()
}

/// Centered ranks in `[-0.5, 0.5]` (Salimans et al.); ties get the lower index's order.
pub fn centered_ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&i, &j| x[i].total_cmp(&x[j]).then(i.cmp(&j)));
    let mut out = vec![0.0; x.len()];
    let d = (x.len().max(2) - 1) as f64;
    for (rank, &i) in idx.iter().enumerate() {
        out[i] = rank as f64 / d - 0.5;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_and_top_directions() {
        assert_eq!(centered_ranks(&[3.0, 1.0, 2.0]), vec![0.5, -0.5, 0.0]);
        let r = [(1.0, 0.0), (5.0, -9.0), (0.0, 4.0), (2.0, 2.0)];
        assert_eq!(top_directions(&r, 2), vec![1, 2]);
    }

    #[test]
    fn bad_config_fields_are_named() {
        let c = OptimizerConfig {
            top_directions: 500,
            ..Default::default()
        };
        assert_eq!(
            Optimizer::new(c, vec![0.0]).unwrap_err().field,
            "top_directions"
        );
        let c = OptimizerConfig {
            alpha: 2.0,
            ..Default::default()
        };
        assert_eq!(Optimizer::new(c, vec![0.0]).unwrap_err().field, "alpha");
    }
}
