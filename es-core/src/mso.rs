//! Meta strategy optimization (Yu et al. 2020) as the paper uses it: every training scenario
//! has a latent vector that the policy reads with its observation; every `inner_iterations`
//! iterations each latent is re-optimized for the current policy by a derivative-free search
//! (CMA-ES here; the reference code used Bayesian optimization with 16 iterations), and the
//! policy is trained with the latents held. For an unseen scenario, test-time adaptation
//! searches its latent with the weights frozen, within a stated rollout budget.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::cmaes;

/// MSO settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MsoConfig {
    /// Latent length (the paper: 16).
    pub latent_dim: usize,
    /// Re-optimize the latents every this many iterations (t_inner).
    pub inner_iterations: u64,
    /// Rollouts per latent search (whole CMA-ES generations of 12 at 16 dimensions).
    pub evaluations: usize,
    /// Initial CMA-ES step.
    pub sigma: f64,
    /// Box of every latent component.
    pub bounds: (f64, f64),
}

impl Default for MsoConfig {
    fn default() -> Self {
        MsoConfig {
            latent_dim: 16,
            inner_iterations: 20,
            evaluations: 24,
            sigma: 0.3,
            bounds: (-1.0, 1.0),
        }
    }
}

impl MsoConfig {
    /// Checks what a latent search needs of its floats: a finite `sigma > 0` and finite
    /// `bounds` with `lo < hi` (a zero or NaN step gives NaN latents, reversed bounds a panic
    /// in the clamp). The integer fields are [`crate::train::TrainConfig::validate`]'s.
    ///
    /// # Errors
    /// The field (`sigma` or `bounds`) and what was expected.
    pub fn check_search(&self) -> Result<(), (&'static str, String)> {
        if !(self.sigma > 0.0 && self.sigma.is_finite()) {
            return Err(("sigma", format!("finite and positive, got {}", self.sigma)));
        }
        let (lo, hi) = self.bounds;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err((
                "bounds",
                format!("finite [lo, hi] with lo < hi, got [{lo}, {hi}]"),
            ));
        }
        Ok(())
    }
}

/// The latent of every training scenario, by scenario id (zeros until optimized).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatentTable {
    /// Latent length.
    pub dim: usize,
    /// Latents by scenario id.
    pub latents: BTreeMap<String, Vec<f64>>,
}

impl LatentTable {
    /// The mean of the latents (zeros when there are none): what a trained policy uses on a
    /// scenario it was not trained on without adaptation.
    pub fn mean(&self) -> Vec<f64> {
        if self.latents.is_empty() {
            return vec![0.0; self.dim];
        }
        let n = self.latents.len() as f64;
        (0..self.dim)
            .map(|k| self.latents.values().map(|l| l[k]).sum::<f64>() / n)
            .collect()
    }

    /// Zero latents for `ids`.
    pub fn new<'a>(dim: usize, ids: impl IntoIterator<Item = &'a str>) -> LatentTable {
        LatentTable {
            dim,
            latents: ids
                .into_iter()
                .map(|id| (id.to_string(), vec![0.0; dim]))
                .collect(),
        }
    }

    /// The latent of `id` (zeros for an unknown id).
    pub fn get(&self, id: &str) -> Vec<f64> {
        self.latents
            .get(id)
            .cloned()
            .unwrap_or_else(|| vec![0.0; self.dim])
    }
}

/// The CMA-ES stream of training scenario `scenario`'s latent search in MSO round `round`
/// (iteration / `inner_iterations`): `(round << 12) | scenario` while both are below 4096 (the
/// ids every run so far used), with the bits above 12 of the round in bits 24..44 and those of
/// the scenario in bits 44..64 (`noise::stream_wide` keys on them). Distinct for every round
/// and scenario below 2^32: a run has at most `limits::ITERATIONS` rounds, and 2^32 scenarios
/// would not fit in memory.
pub fn search_stream(round: u64, scenario: u64) -> u64 {
    const LOW: u64 = (1 << 12) - 1;
    ((round & LOW) << 12) | (scenario & LOW) | ((round >> 12) << 24) | ((scenario >> 12) << 44)
}

/// Searches the latent that maximizes `evaluate` (a batch of latents in, their rewards out),
/// starting from `start`, with exactly `config.evaluations` calls' worth of candidates (at
/// least one): whole CMA-ES generations, then, when the budget is not a multiple of the
/// population, the first candidates of one more generation, evaluated but not told (a
/// generation cannot be told in part). Returns the best latent and its reward (`start` and
/// minus infinity when no reward was finite). `stream` separates the searches of different
/// scenarios and rounds ([`search_stream`]).
pub fn search_latent(
    mut evaluate: impl FnMut(&[Vec<f64>]) -> Vec<f64>,
    start: Vec<f64>,
    config: &MsoConfig,
    seed: u64,
    stream: u64,
) -> (Vec<f64>, f64) {
    let start: Vec<f64> = start
        .iter()
        .map(|x| x.clamp(config.bounds.0, config.bounds.1))
        .collect();
    let mut es = cmaes::Cmaes::new(start.clone(), config.sigma, config.bounds, seed, stream);
    let mut left = config.evaluations.max(1);
    let mut partial: Option<(Vec<f64>, f64)> = None;
    while left > 0 {
        let candidates = es.ask();
        let clipped: Vec<Vec<f64>> = candidates.iter().map(|c| es.clip(c)).collect();
        if left >= es.population() {
            let values = evaluate(&clipped);
            es.tell(&candidates, &values);
            left -= es.population();
        } else {
            let values = evaluate(&clipped[..left]);
            for (x, &v) in clipped.iter().zip(&values) {
                if v.is_finite() && partial.as_ref().is_none_or(|b| v > b.1) {
                    partial = Some((x.clone(), v));
                }
            }
            left = 0;
        }
    }
    let told = es.best().map(|(x, v)| (x.to_vec(), v));
    match (told, partial) {
        (Some(t), Some(p)) if p.1 > t.1 => p,
        (Some(t), _) => t,
        (None, Some(p)) => p,
        (None, None) => (start, f64::NEG_INFINITY),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_toy_family_needs_its_own_latent_and_mso_finds_it() {
        // Four tasks; the "policy" acts with its latent, and a task rewards acting near its
        // hidden target. No single latent serves all tasks; the search finds each one's.
        let targets = [
            [0.5, -0.5, 0.2, 0.0],
            [-0.6, 0.3, 0.0, 0.4],
            [0.1, 0.8, -0.7, -0.2],
            [-0.3, -0.3, 0.6, 0.6],
        ];
        let reward =
            |t: &[f64; 4], c: &[f64]| -t.iter().zip(c).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
        let config = MsoConfig {
            latent_dim: 4,
            evaluations: 400,
            ..Default::default()
        };
        let mut table = LatentTable::new(4, ["a", "b", "c", "d"]);
        for (k, (id, t)) in ["a", "b", "c", "d"].iter().zip(&targets).enumerate() {
            let (best, value) = search_latent(
                |cands| cands.iter().map(|c| reward(t, c)).collect(),
                table.get(id),
                &config,
                9,
                k as u64,
            );
            assert!(value > -1e-3, "task {id}: {value}");
            table.latents.insert(id.to_string(), best);
        }
        // With its own latent every task is solved; with the zero latent (or another task's)
        // none is.
        for (id, t) in ["a", "b", "c", "d"].iter().zip(&targets) {
            assert!(reward(t, &table.get(id)) > -1e-3);
            assert!(reward(t, &[0.0; 4]) < -0.2);
        }
        assert!(reward(&targets[0], &table.get("b")) < -0.2);
    }

    #[test]
    fn search_streams_keep_the_old_ids_and_never_collide() {
        // The ids of every run so far, `((round as u32) << 12) | s as u32`, stay.
        for round in [0u64, 1, 7, 4095] {
            for s in [0u64, 1, 35, 4095] {
                assert_eq!(
                    search_stream(round, s),
                    u64::from(((round as u32) << 12) | s as u32)
                );
            }
        }
        // Past 4096 rounds or scenarios the old ids overflowed 2^24 (a panic in `noise`) or
        // collided (scenario 4096 of round 0 was scenario 0 of round 1).
        let mut ids = Vec::new();
        for round in [
            0u64,
            1,
            4095,
            4096,
            4097,
            1 << 20,
            1_000_000,
            u64::from(u32::MAX),
        ] {
            for s in [0u64, 1, 4095, 4096, 4097, 1 << 20, u64::from(u32::MAX)] {
                ids.push((search_stream(round, s), round, s));
            }
        }
        ids.sort_unstable();
        for w in ids.windows(2) {
            assert_ne!(w[0].0, w[1].0, "{:?} and {:?}", w[0], w[1]);
        }
    }

    #[test]
    fn a_search_spends_exactly_its_budget_and_keeps_the_best_of_a_partial_generation() {
        // Four dimensions: a population of 8.
        let f = |c: &[f64]| -c.iter().map(|x| (x - 0.3).powi(2)).sum::<f64>();
        for budget in [1, 5, 8, 13, 24] {
            let mut seen = Vec::new();
            let config = MsoConfig {
                latent_dim: 4,
                evaluations: budget,
                ..Default::default()
            };
            let (best, value) = search_latent(
                |cands| {
                    seen.extend(cands.iter().map(|c| f(c)));
                    cands.iter().map(|c| f(c)).collect()
                },
                vec![0.0; 4],
                &config,
                5,
                1,
            );
            assert_eq!(seen.len(), budget);
            let top = seen.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            assert_eq!(value, top, "budget {budget}");
            assert_eq!(f(&best), value);
        }
    }
}
