//! `fidvr scenarios`: the paper's scenario sets.

use sim_core::scenario::ScenarioSet;

use crate::Failure;

/// Arguments of `fidvr scenarios`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Which set: train (36 scenarios) or test (136).
    #[arg(long, value_name = "SET", default_value = "train")]
    set: String,
    /// Print the scenarios as JSON (id, operating point, fault bus, start, duration).
    #[arg(long)]
    json: bool,
}

/// Runs `fidvr scenarios`.
pub fn run(args: Args) -> Result<(), Failure> {
    let set = ScenarioSet::from_name(&args.set).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown scenario set {:?}; expected train or test",
            args.set
        )
    })?;
    let scenarios = set.scenarios();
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
