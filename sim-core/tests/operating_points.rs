//! The paper's four operating points, built two ways: by scaling the base case
//! ([`OperatingPoint`]) and from the shipped scaled RAW files. All must converge; how the two
//! compare per bus is printed (run with `--nocapture`) and pinned, their total loads checked.

mod common;

use std::collections::HashMap;

use common::*;
use sim_core::scenario::{OperatingPoint, ScaleRule, Scope};

const SHIPPED: [(&str, &str); 3] = [
    (
        "pf2",
        "ieee300/hadrec/baseCases/IEEE300Bus_modified_noHVDC_v2_scalepercent_20.raw",
    ),
    (
        "pf3",
        "ieee300/hadrec/baseCases/IEEE300Bus_modified_noHVDC_v2_scalepercent_35.raw",
    ),
    (
        "pf4",
        "ieee300/hadrec/baseCases/IEEE300Bus_modified_noHVDC_v2_zone1scalepercent_15.raw",
    ),
];

#[test]
fn all_four_operating_points_converge_both_ways() {
    let base = case(IEEE300);
    for k in 1..=4 {
        let op = OperatingPoint::paper(k);
        let scaled = op.build(&base).unwrap();
        for q in [false, true] {
            let (net, sol) = solve(&scaled, q);
            assert!(
                sol.converged,
                "{} (Q limits {q}) did not converge: {:?}",
                op.name, sol.failure
            );
            let tot = sim_core::powerflow::report::totals(&net, &sol);
            println!(
                "{} scaled, Q limits {q:5}: {} iterations, load {:.1} MW, generation {:.1} MW, min V {:.4} at {}",
                op.name, sol.iterations, tot.load_mw, tot.gen_mw, tot.min_vm.0, tot.min_vm.1
            );
        }
    }
    for (name, file) in SHIPPED {
        let shipped = case(file);
        for q in [false, true] {
            let (net, sol) = solve(&shipped, q);
            assert!(
                sol.converged,
                "{file} (Q limits {q}) did not converge: {:?}",
                sol.failure
            );
            let tot = sim_core::powerflow::report::totals(&net, &sol);
            println!(
                "{name} shipped, Q limits {q:5}: {} iterations, load {:.1} MW, generation {:.1} MW, min V {:.4} at {}",
                sol.iterations, tot.load_mw, tot.gen_mw, tot.min_vm.0, tot.min_vm.1
            );
        }
    }
}

#[test]
fn scaled_and_shipped_operating_points_compare() {
    let base = case(IEEE300);
    for (name, file) in SHIPPED {
        let op = OperatingPoint::by_name(name).unwrap();
        let scaled = op.build(&base).unwrap();
        let shipped = case(file);
        println!(
            "{name}: scaled load {:.1} MW / gen {:.1} MW; shipped load {:.1} MW / gen {:.1} MW",
            scaled.total_load_mw(),
            scaled.total_generation_mw(),
            shipped.total_load_mw(),
            shipped.total_generation_mw()
        );
        for q in [false, true] {
            let (net_s, sol_s) = solve(&scaled, q);
            let (net_f, sol_f) = solve(&shipped, q);
            let reference: HashMap<u32, (f64, f64)> = net_f
                .buses
                .iter()
                .enumerate()
                .map(|(i, b)| (b.number, (sol_f.vm_pu[i], sol_f.va_rad[i].to_degrees())))
                .collect();
            let ((dv, bv), (da, ba)) = max_differences(&net_s, &sol_s, &reference);
            let rms = (net_s
                .buses
                .iter()
                .enumerate()
                .map(|(i, b)| (sol_s.vm_pu[i] - reference[&b.number].0).powi(2))
                .sum::<f64>()
                / net_s.n_buses() as f64)
                .sqrt();
            println!(
                "{name} scaled vs shipped, Q limits {q:5}: max |dV| {dv:.4} pu at bus {bv} (rms {rms:.4}), max |dVA| {da:.2} deg at bus {ba}"
            );
            // Regression pins (measured 0.0161 / 0.0438 / 0.0603 pu max, 0.0042 / 0.0105 /
            // 0.0053 pu rms): the two builds differ by their dispatch (see the README), so
            // there is no independent value to hold them to, only how far they were apart
            // when the difference was explained. A change in scaling shows up here.
            let (max_pin, rms_pin) = match name {
                "pf2" => (0.017, 0.0045),
                "pf3" => (0.045, 0.011),
                _ => (0.061, 0.0055),
            };
            assert!(dv < max_pin && rms < rms_pin, "{name}: {dv} {rms}");
        }
        // What is independent: both scale the same loads by the paper's factors, so the
        // totals agree to the files' rounding (0.01 %), except pf4, whose file scales zone 1 by
        // 1.5151 instead of 1.5 and leaves five loads out (0.2 % of the total).
        let (a, b) = (scaled.total_load_mw(), shipped.total_load_mw());
        let tolerance = if name == "pf4" { 3e-3 } else { 1e-4 };
        assert!(
            ((a - b) / b).abs() < tolerance,
            "{name}: scaled load {a} MW against shipped {b} MW"
        );
    }
}

#[test]
fn scaling_reproduces_the_shipped_files_given_their_generation_factors() {
    // The shipped files scale positive generation by 1.21 / 1.36 / 1.1451 (a little more than the
    // load, to cover losses) instead of the paper's 1.2 / 1.35 / 1.15. With those factors the
    // scaling mechanism rebuilds the shipped operating points; what remains is rounding in the
    // shipped files (3 decimals on MW) and their one-off edits: the zone-1 file scales its loads
    // by 1.5151 (adding 15 % of the system load to zone 1), except five loads it leaves (nearly)
    // as they are.
    let base = case(IEEE300);
    for ((name, file), factor) in SHIPPED.iter().zip([1.21, 1.36, 1.1451]) {
        let mut op = OperatingPoint::by_name(name).unwrap();
        op.generation[0].factor = factor;
        if *name == "pf4" {
            op.load[0].factor = 1.5151;
            for (bus, shipped_mw, base_mw) in [
                (70, 56.0, 56.0),
                (113, 27.0, 26.2),
                (526, 146.0, 145.3),
                (528, 28.1, 28.1),
                (562, 50.5, 50.5),
            ] {
                op.load.push(ScaleRule {
                    scope: Scope::Buses(vec![bus]),
                    factor: shipped_mw / base_mw / 1.5151,
                });
            }
        }
        op.reactive_limits = sim_core::scenario::ReactiveLimits::Keep;
        let scaled = op.build(&base).unwrap();
        let (net_s, sol_s) = solve(&scaled, false);
        let (net_f, sol_f) = solve(&case(file), false);
        assert!(sol_s.converged && sol_f.converged);
        let reference: HashMap<u32, (f64, f64)> = net_f
            .buses
            .iter()
            .enumerate()
            .map(|(i, b)| (b.number, (sol_f.vm_pu[i], sol_f.va_rad[i].to_degrees())))
            .collect();
        let ((dv, bv), (da, ba)) = max_differences(&net_s, &sol_s, &reference);
        println!("{name} with generation x{factor}: max |dV| {dv:.2e} pu at bus {bv}, max |dVA| {da:.3} deg at bus {ba}");
        // pf4 keeps a residual at bus 526, whose load the shipped file rewrites as
        // 146.0 MW - j40.0 Mvar (from 145.3 - j34.9): P and Q not in one ratio.
        let (tol_v, tol_a) = if *name == "pf4" {
            (0.02, 0.2)
        } else {
            (1e-4, 0.01)
        };
        assert!(
            dv < tol_v && da < tol_a,
            "{name}: {dv} at {bv}, {da} at {ba}"
        );
    }
}

#[test]
fn every_scenario_fault_bus_is_in_the_300_bus_network() {
    use sim_core::scenario::ScenarioSet;
    let case = case(IEEE300);
    for set in [ScenarioSet::Train, ScenarioSet::Test] {
        for s in set.scenarios() {
            let bus = s.fault_bus.expect("every paper scenario has a fault");
            assert!(case.bus(bus).is_some(), "{}: bus {bus} missing", s.id);
            assert!(OperatingPoint::by_name(&s.operating_point).is_some());
        }
    }
}
