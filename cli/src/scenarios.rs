//! `fidvr scenarios`: the paper's scenario sets, and whether a case can run them.

use std::path::PathBuf;

use anyhow::anyhow;
use sim_core::scenario::ScenarioSet;

use crate::Failure;

/// Arguments of `fidvr scenarios`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Which set: train (36 scenarios) or test (136).
    #[arg(long, value_name = "SET", default_value = "train")]
    set: String,
    /// A PSS/E RAW file to check the scenarios against, as the base operating point (pf1;
    /// pf2 to pf4 scaled from it): lists only the scenarios whose fault bus it has, after
    /// checking that every operating point has a power-flow solution.
    #[arg(long, value_name = "RAW")]
    case: Option<PathBuf>,
    /// Print the scenarios as JSON (id, operating point, fault bus, start, duration).
    #[arg(long)]
    json: bool,
}

/// Runs `fidvr scenarios`.
pub fn run(args: Args) -> Result<(), Failure> {
    let set = ScenarioSet::from_name(&args.set).ok_or_else(|| {
        anyhow!(
            "unknown scenario set {:?}; expected train or test",
            args.set
        )
    })?;
    let mut scenarios = set.scenarios();
    if let Some(path) = &args.case {
        let case = sim_core::case::raw::read_raw_file(path).map_err(|e| anyhow!(e))?;
        // Every operating point the scenarios use must solve on this case.
        let mut ops: Vec<&str> = scenarios
            .iter()
            .map(|s| s.operating_point.as_str())
            .collect();
        ops.dedup();
        for name in ops {
            let op = sim_core::scenario::OperatingPoint::by_name(name).expect("a paper point");
            let scaled = op
                .build(&case)
                .map_err(|e| anyhow!("{}: {e}", path.display()))?;
            solvable(&scaled).map_err(|e| {
                Failure::Input(anyhow!(
                    "{}: operating point {name} has no power-flow solution: {e}",
                    path.display()
                ))
            })?;
        }
        let before = scenarios.len();
        scenarios.retain(|s| s.fault_bus.is_none_or(|b| case.bus(b).is_some()));
        if scenarios.len() < before {
            tracing::warn!(
                "{} of {before} scenarios left out: {} has no bus where they put their faults",
                before - scenarios.len(),
                path.display()
            );
        }
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&scenarios).map_err(anyhow::Error::from)?
        );
    } else {
        for s in &scenarios {
            println!("{}", s.id);
        }
    }
    Ok(())
}

/// Solves a case's power flow with generator reactive limits, as the environment does.
fn solvable(case: &sim_core::case::Case) -> anyhow::Result<()> {
    let net = sim_core::network::Network::from_case(case, &Default::default())?;
    let sol = sim_core::powerflow::PowerFlow::new(&net, sim_core::env::OPERATING_POINT_POWER_FLOW)?
        .solve();
    if !sol.converged {
        anyhow::bail!(
            "{}",
            sol.failure
                .map_or_else(|| "no convergence".to_string(), |f| f.to_string())
        );
    }
    Ok(())
}
