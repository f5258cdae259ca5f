//! Helpers shared by the fidelity tests: paths into the repository's `data/` folder and reference
//! CSV readers.

#![allow(dead_code)]

use std::collections::HashMap;
use std::path::PathBuf;

use sim_core::case::raw::read_raw_file;
use sim_core::case::Case;
use sim_core::network::{Network, NetworkOptions};
use sim_core::powerflow::{PowerFlow, PowerFlowOptions, PowerFlowSolution};

/// `data/<rel>` from the repository root.
pub fn data(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../data")
        .join(rel)
}

pub const IEEE300: &str = "ieee300/IEEE300Bus_modified_noHVDC_v2.raw";
pub const IEEE39: &str = "ieee39/IEEE39bus_multiloads_xfmr4_smallX_v30.raw";

pub fn case(rel: &str) -> Case {
    read_raw_file(&data(rel)).unwrap_or_else(|e| panic!("{e}"))
}

pub fn solve(case: &Case, enforce_q_limits: bool) -> (Network, PowerFlowSolution) {
    let net = Network::from_case(case, &NetworkOptions::default()).unwrap();
    let sol = PowerFlow::new(
        &net,
        PowerFlowOptions {
            enforce_q_limits,
            ..Default::default()
        },
    )
    .unwrap()
    .solve();
    (net, sol)
}

/// Reads a CSV with a header into rows of strings keyed by column name.
pub fn read_csv(rel: &str) -> Vec<HashMap<String, String>> {
    let text = std::fs::read_to_string(data(rel)).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(|s| s.trim().to_string())
        .collect();
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            header
                .iter()
                .cloned()
                .zip(l.split(',').map(|s| s.trim().to_string()))
                .collect()
        })
        .collect()
}

/// Largest |dV| (pu) and |d angle| (deg) between a solution and per-bus references, with the
/// buses where they occur.
pub fn max_differences(
    net: &Network,
    sol: &PowerFlowSolution,
    reference: &HashMap<u32, (f64, f64)>,
) -> ((f64, u32), (f64, u32)) {
    let mut dv = (0.0, 0);
    let mut da = (0.0, 0);
    let mut n = 0;
    for (i, b) in net.buses.iter().enumerate() {
        let Some(&(vm, va_deg)) = reference.get(&b.number) else {
            continue;
        };
        n += 1;
        let e = (sol.vm_pu[i] - vm).abs();
        if e > dv.0 {
            dv = (e, b.number);
        }
        let e = (sol.va_rad[i].to_degrees() - va_deg).abs();
        if e > da.0 {
            da = (e, b.number);
        }
    }
    assert_eq!(
        n,
        reference.len(),
        "every reference bus must be in the network"
    );
    (dv, da)
}

/// The voltages stored in the case's bus records.
pub fn stored_voltages(case: &Case) -> HashMap<u32, (f64, f64)> {
    case.buses
        .iter()
        .map(|b| (b.number, (b.vm_pu, b.va_deg)))
        .collect()
}
