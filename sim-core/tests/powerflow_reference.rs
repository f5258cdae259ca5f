//! The power flow against independent solutions of the same data.
//!
//! - ANDES 2.0.0's solution of the 300-bus file with generator Q limits
//!   (`data/reference/andes300/pf.csv`, settings in its README).
//! - The VM/VA stored in the 300-bus RAW, which only satisfy the file's data after the two edits
//!   the reference README (section 3) identifies.
//! - The 39-bus file's stored solution.

mod common;

use std::collections::HashMap;

use common::*;
use sim_core::case::{Case, Load};
use sim_core::powerflow::BusControl;

fn andes_pf() -> HashMap<u32, (f64, f64)> {
    read_csv("reference/andes300/pf.csv")
        .into_iter()
        .map(|r| {
            (
                r["bus"].parse().unwrap(),
                (r["vm"].parse().unwrap(), r["va_deg"].parse().unwrap()),
            )
        })
        .collect()
}

#[test]
fn ieee300_matches_andes_with_q_limits() {
    let case = case(IEEE300);
    let (net, sol) = solve(&case, true);
    assert!(sol.converged, "{:?}", sol.failure);
    assert!(sol.max_mismatch_pu < 1e-8);
    let reference = andes_pf();
    assert_eq!(reference.len(), 369);
    let ((dv, bv), (da, ba)) = max_differences(&net, &sol, &reference);
    println!("vs ANDES: max |dV| = {dv:.2e} pu at bus {bv}, max |dVA| = {da:.2e} deg at bus {ba}");
    assert!(dv < 1e-4, "max |dV| = {dv} at bus {bv}");
    assert!(da < 0.01, "max |dVA| = {da} deg at bus {ba}");

    // The same 17 units end at a limit as in ANDES (reference README section 2).
    let mut at_qmax: Vec<u32> = Vec::new();
    let mut at_qmin: Vec<u32> = Vec::new();
    for (i, b) in net.buses.iter().enumerate() {
        match sol.control[i] {
            BusControl::PqAtQmax => at_qmax.push(b.number),
            BusControl::PqAtQmin => at_qmin.push(b.number),
            _ => {}
        }
    }
    at_qmax.sort();
    let expected_qmax = [
        10000, 10001, 10002, 10011, 10012, 10013, 10016, 10018, 10021, 10022, 10023, 10025, 10039,
        10047, 10056, 10064,
    ];
    assert_eq!(at_qmax, expected_qmax);
    assert_eq!(at_qmin, vec![10019]);

    // Swing unit output: ANDES reports P = 555.69 MW, Q = 46.43 Mvar.
    let k = net
        .gens
        .iter()
        .position(|g| net.buses[g.bus].number == 10055)
        .unwrap();
    let (p, q) = (sol.gen_p_pu[k] * 100.0, sol.gen_q_pu[k] * 100.0);
    assert!(
        (p - 555.69).abs() < 0.01 && (q - 46.43).abs() < 0.01,
        "swing P = {p}, Q = {q}"
    );
}

#[test]
fn ieee300_v33_conversion_solves_identically() {
    // ANDES's v33 rewrite of the same network: only the format differs, so the solutions must
    // agree to round-off. This exercises the v33 bus, load, fixed-shunt, generator, branch
    // (MET field) and transformer (VECGRP, CNXA) layouts against the v30 ones.
    let v30 = case(IEEE300);
    let v33 = case("reference/andes300/IEEE300_v33.raw");
    assert_eq!(v33.id.revision, 33);
    assert_eq!(v30.buses.len(), v33.buses.len());
    assert_eq!(v30.fixed_shunts.len(), v33.fixed_shunts.len());
    let (net30, sol30) = solve(&v30, true);
    let (net33, sol33) = solve(&v33, true);
    assert!(sol30.converged && sol33.converged);
    let reference: HashMap<u32, (f64, f64)> = net30
        .buses
        .iter()
        .enumerate()
        .map(|(i, b)| (b.number, (sol30.vm_pu[i], sol30.va_rad[i].to_degrees())))
        .collect();
    let ((dv, _), (da, _)) = max_differences(&net33, &sol33, &reference);
    assert!(dv < 1e-10 && da < 1e-8, "v30 vs v33: dV {dv}, dVA {da}");
}

/// Applies the two data edits of the reference README, section 3, and fixes the setpoint of
/// every unit the RAW shows at a reactive limit to its stored voltage.
fn with_reference_edits(mut case: Case) -> Case {
    // An extra injection of 100 MW - j40.2 Mvar at bus 120 (which has no load): a negative load.
    let template = case.loads[0].clone();
    let bus120 = case.bus(120).unwrap();
    case.loads.push(Load {
        bus: 120,
        id: "ED".into(),
        area: bus120.area,
        zone: bus120.zone,
        p_mw: -100.0,
        q_mvar: 40.2,
        ..template
    });
    let l157 = case.loads.iter_mut().find(|l| l.bus == 157).unwrap();
    assert_eq!(l157.q_mvar, 24.3);
    l157.q_mvar = -24.3;
    let stored: HashMap<u32, f64> = case.buses.iter().map(|b| (b.number, b.vm_pu)).collect();
    let mut n_limited = 0;
    for g in &mut case.generators {
        let at_limit =
            (g.qg_mvar - g.qmax_mvar).abs() < 1e-3 || (g.qg_mvar - g.qmin_mvar).abs() < 1e-3;
        if g.in_service && at_limit {
            g.vs_pu = stored[&g.bus];
            n_limited += 1;
        }
    }
    // The README counts 16; the generator records show QG at QT or QB for 17 units (one of them
    // already has VS equal to its stored VM, so the edit is a no-op there).
    assert_eq!(n_limited, 17);
    case
}

#[test]
fn ieee300_stored_solution_is_reproduced_after_the_two_edits() {
    let case = with_reference_edits(case(IEEE300));
    let stored = stored_voltages(&case);
    let (net, sol) = solve(&case, false);
    assert!(sol.converged);
    let ((dv, bv), (da, ba)) = max_differences(&net, &sol, &stored);
    println!("vs stored VM/VA after the edits: max |dV| = {dv:.2e} pu at bus {bv}, max |dVA| = {da:.2e} deg at bus {ba}");
    // The README reports 6.4e-5 pu and 0.0032 deg for the same diagnostic; the stored values
    // have 7 significant digits.
    assert!(dv < 1e-4, "max |dV| = {dv} at bus {bv}");
    assert!(da < 0.01, "max |dVA| = {da} at bus {ba}");
}

#[test]
fn ieee300_stored_solution_does_not_satisfy_the_file_as_given() {
    // Without the edits the stored solution is far from the file's own solution (the README
    // reports max |dV| = 2.2e-2 pu at bus 116 and 14.7 deg at bus 1201).
    let case = case(IEEE300);
    let stored = stored_voltages(&case);
    let (net, sol) = solve(&case, true);
    let ((dv, bv), (da, ba)) = max_differences(&net, &sol, &stored);
    println!("vs stored VM/VA as given: max |dV| = {dv:.2e} pu at bus {bv}, max |dVA| = {da:.2e} deg at bus {ba}");
    assert!(dv > 0.01 && da > 10.0);
    assert_eq!(ba, 1201);
}

#[test]
fn ieee39_matches_its_stored_solution() {
    let case = case("ieee39/IEEE39bus_v30.raw");
    let stored = stored_voltages(&case);
    let (net, sol) = solve(&case, false);
    assert!(sol.converged);
    let ((dv, bv), (da, ba)) = max_differences(&net, &sol, &stored);
    println!("39-bus vs stored: max |dV| = {dv:.2e} pu at bus {bv}, max |dVA| = {da:.2e} deg at bus {ba}");
    assert!(dv < 1e-4, "max |dV| = {dv} at bus {bv}");
    assert!(da < 0.01, "max |dVA| = {da} at bus {ba}");
}

#[test]
fn ieee39_multiload_stored_solution_predates_its_small_transformer_reactance() {
    // The multi-load 39-bus file feeds buses 504, 507, 508 and 518 through transformers with
    // X = 0.003 pu ("smallX"), but its stored VM/VA do not satisfy that data (0.035 pu off at
    // bus 508). They are the solution of the same file with X = 0.012 pu on those four
    // transformers, which is what the dev-branch "largeX" file has for three of them.
    let mut case = case(IEEE39);
    let stored = stored_voltages(&case);
    let (net, sol) = solve(&case, false);
    assert!(sol.converged);
    let ((dv, bv), _) = max_differences(&net, &sol, &stored);
    assert!(dv > 0.03 && bv == 508, "as given: {dv} at {bv}");
    let mut n = 0;
    for t in &mut case.transformers {
        if [504, 507, 508, 518].contains(&t.buses[1]) {
            assert_eq!(t.impedances[0].x, 0.003);
            t.impedances[0].x = 0.012;
            n += 1;
        }
    }
    assert_eq!(n, 4);
    let (net, sol) = solve(&case, false);
    let ((dv, bv), (da, ba)) = max_differences(&net, &sol, &stored);
    println!("39-bus multi-load with X = 0.012: max |dV| = {dv:.2e} pu at bus {bv}, max |dVA| = {da:.2e} deg at bus {ba}");
    assert!(dv < 1e-4 && da < 0.01, "{dv} at {bv}, {da} at {ba}");
}

#[test]
fn flat_start_reaches_the_same_solution() {
    use sim_core::network::{Network, NetworkOptions};
    use sim_core::powerflow::{PowerFlow, PowerFlowOptions};
    let case = case(IEEE300);
    let net = Network::from_case(&case, &NetworkOptions::default()).unwrap();
    let flat = PowerFlow::new(
        &net,
        PowerFlowOptions {
            enforce_q_limits: true,
            flat_start: true,
            ..Default::default()
        },
    )
    .unwrap()
    .solve();
    assert!(flat.converged);
    let ((dv, _), (da, _)) = max_differences(&net, &flat, &andes_pf());
    assert!(dv < 1e-4 && da < 0.01, "flat start: dV {dv}, dVA {da}");
}
