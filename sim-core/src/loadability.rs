//! Loadability: how far an operating point is from the nose of its power-flow curve.
//!
//! Every load (all ZIP parts, P and Q) and every in-service non-swing generator is scaled by
//! one factor `lambda` (the swing bus picks up the losses), and the power flow (with or
//! without generator reactive limits) is solved for increasing `lambda`, each solve starting from the previous
//! solution, until it fails; the last solvable factor is then bracketed by bisection. Newton's
//! method stops converging a little before the exact nose (where the Jacobian becomes
//! singular), so the margin found is a slight underestimate; the bracket is reported.

use serde::Serialize;

use crate::case::Case;
use crate::network::{Network, NetworkOptions};
use crate::powerflow::{PowerFlow, PowerFlowOptions, PowerFlowSolution};
use crate::scenario::{NegativeGeneration, OperatingPoint, ReactiveLimits, ScaleRule, Scope};

/// The result of a loadability search.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Loadability {
    /// The largest factor on load and non-swing generation with a power-flow solution found.
    pub max_factor: f64,
    /// The smallest factor found without one (`max_factor` and this bracket the nose).
    pub first_failure: f64,
    /// Power-flow solves spent.
    pub solves: usize,
}

impl Loadability {
    /// The margin as a share of the operating point's load (`max_factor - 1`).
    pub fn margin(&self) -> f64 {
        self.max_factor - 1.0
    }
}

/// Why a loadability search could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LoadabilityError {
    /// The case itself (factor 1) has no solution.
    #[error("the operating point itself has no power-flow solution")]
    NotSolvable,
    /// The network could not be built.
    #[error("{0}")]
    Network(String),
}

fn uniform(factor: f64) -> OperatingPoint {
    let all = vec![ScaleRule {
        scope: Scope::All,
        factor,
    }];
    OperatingPoint {
        name: format!("x{factor}"),
        description: String::new(),
        load: all.clone(),
        generation: all,
        shunts: Vec::new(),
        reactive_limits: ReactiveLimits::Keep,
        // Units with negative output are loads in all but name.
        negative_generation: NegativeGeneration::AsLoad,
    }
}

/// Solves `case` scaled by `factor`, starting from `start` (bus voltages of a previous
/// solution of the same network) when given.
fn solve_scaled(
    case: &Case,
    factor: f64,
    start: Option<&PowerFlowSolution>,
    options: PowerFlowOptions,
) -> Result<Option<PowerFlowSolution>, LoadabilityError> {
    let mut scaled = case.clone();
    uniform(factor).scale(&mut scaled);
    let mut net = Network::from_case(&scaled, &NetworkOptions::default())
        .map_err(|e| LoadabilityError::Network(e.to_string()))?;
    if let Some(sol) = start {
        // Warm start: the stored voltages become the previous solution.
        let at: std::collections::HashMap<u32, usize> = net
            .buses
            .iter()
            .enumerate()
            .map(|(i, b)| (b.number, i))
            .collect();
        for cb in &mut scaled.buses {
            if let Some(&i) = at.get(&cb.number) {
                cb.vm_pu = sol.vm_pu[i];
                cb.va_deg = sol.va_rad[i].to_degrees();
            }
        }
        net = Network::from_case(&scaled, &NetworkOptions::default())
            .map_err(|e| LoadabilityError::Network(e.to_string()))?;
    }
    let Ok(mut pf) = PowerFlow::new(&net, options) else {
        return Ok(None);
    };
    let sol = pf.solve();
    Ok(sol.converged.then_some(sol))
}

/// Searches the largest uniform factor on load and non-swing generation of `case` that still
/// has a power-flow solution (with generator reactive limits if `q_limits`), to within
/// `resolution` (e.g. 0.001), taking steps of `step` (e.g. 0.05) before bisecting.
///
/// # Errors
/// The case itself has no solution, or its network cannot be built.
pub fn loadability(
    case: &Case,
    q_limits: bool,
    step: f64,
    resolution: f64,
) -> Result<Loadability, LoadabilityError> {
    let options = PowerFlowOptions {
        enforce_q_limits: q_limits,
        ..PowerFlowOptions::DEFAULT
    };
    let mut solves = 1;
    let Some(mut good_sol) = solve_scaled(case, 1.0, None, options)? else {
        return Err(LoadabilityError::NotSolvable);
    };
    let mut good = 1.0;
    let mut bad = loop {
        let next = good + step;
        solves += 1;
        match solve_scaled(case, next, Some(&good_sol), options)? {
            Some(sol) => {
                good = next;
                good_sol = sol;
            }
            None => break next,
        }
        if good > 20.0 {
            // No nose in sight: report what was reached.
            return Ok(Loadability {
                max_factor: good,
                first_failure: f64::INFINITY,
                solves,
            });
        }
    };
    while bad - good > resolution {
        let mid = 0.5 * (good + bad);
        solves += 1;
        match solve_scaled(case, mid, Some(&good_sol), options)? {
            Some(sol) => {
                good = mid;
                good_sol = sol;
            }
            None => bad = mid,
        }
    }
    Ok(Loadability {
        max_factor: good,
        first_failure: bad,
        solves,
    })
}
