//! Every shipped case/dynamic-data pair initializes to an equilibrium (all derivatives zero,
//! the network solution reproducing the power flow) and, after a temporary fault, returns
//! close to its pre-fault operating point.

mod common;

use common::*;
use sim_core::case::dyr::{read_dyr_file, DyrOptions};
use sim_core::dynamics::{DynamicOptions, Event, Simulator};

fn prepared(raw: &str, dyr: &str) -> Simulator {
    let case = case(raw);
    let (net, pf) = solve(&case, true);
    assert!(pf.converged, "{raw}");
    let dyr_data = read_dyr_file(&data(dyr), DyrOptions::default()).unwrap();
    Simulator::new(
        &net,
        &pf,
        &dyr_data,
        DynamicOptions {
            relax_violated_limits: true,
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| panic!("{raw} + {dyr}: {e}"))
}

fn check(raw: &str, dyr: &str, fault_bus: u32) {
    let mut sim = prepared(raw, dyr);
    let (d, unit) = sim.max_derivative();
    println!(
        "{raw} + {dyr}: init mismatch {:.1e} pu, largest initial derivative {d:.1e} ({unit})",
        sim.init_mismatch()
    );
    for w in sim.warnings().iter().filter(|w| w.model != "CMLDBLU2") {
        println!("  {} {} {}: {}", w.unit, w.model, w.parameter, w.message);
    }
    assert!(
        sim.init_mismatch() < 1e-8,
        "init mismatch {}",
        sim.init_mismatch()
    );
    // The power flow converges to 1e-8 pu, so its voltages carry errors of about 1e-10 pu; a
    // high-gain exciter (KA / TA up to 1e4 per s) turns that into derivatives of about 1e-6.
    assert!(d < 1e-5, "derivative {d} at {unit}");
    // A flat second stays put; then a fault must be survived without divergence.
    let v0: Vec<f64> = sim.voltages().iter().map(|v| v.norm()).collect();
    sim.run(1.0, |_| {}).unwrap();
    let drift = sim
        .voltages()
        .iter()
        .zip(&v0)
        .map(|(v, a)| (v.norm() - a).abs())
        .fold(0.0, f64::max);
    assert!(drift < 1e-6, "{raw}: flat drift {drift}");
    sim.schedule(&Event::fault(fault_bus, 1.0, 0.1, 0.0, 1e-4))
        .unwrap();
    sim.run(10.0, |_| {}).unwrap();
    // The fault was temporary and nothing tripped, so the system returns towards its
    // pre-fault operating point (the independent value: the power-flow voltages).
    let back = sim
        .voltages()
        .iter()
        .zip(&v0)
        .map(|(v, a)| (v.norm() - a).abs())
        .fold(0.0, f64::max);
    let speed = (0..sim.n_machines())
        .map(|k| (sim.machine_speed_angle(k).0 - 1.0).abs())
        .fold(0.0, f64::max);
    println!("  8.9 s after clearing: max |V - V0| {back:.2e} pu, max |speed - 1| {speed:.2e} pu");
    assert!(
        back < BACK_PU,
        "{raw}: voltages {back} pu from the pre-fault point"
    );
    assert!(
        speed < SPEED_PU,
        "{raw}: a machine {speed} pu off synchronous speed"
    );
}

/// How close to the pre-fault state a case is 8.9 s after clearing: the swings are damped but
/// not gone (the 39-bus cases' inter-area mode), so not to round-off. Measured worst cases:
/// 1.06e-2 pu of voltage and 1.81e-3 pu of speed (39-bus with GENSAL/ESST1A); the bounds
/// leave about a factor of two, so a model that damps worse or settles elsewhere fails.
const BACK_PU: f64 = 0.02;
const SPEED_PU: f64 = 3e-3;

#[test]
fn ieee39_genrou_ieeet1_ieeeg1_ieesgo_gast_tgov1_gencls() {
    check("ieee39/IEEE39bus_v30.raw", "ieee39/IEEE39bus.dyr", 4);
}

#[test]
fn ieee39_multiload_with_ac_motor_records() {
    check(IEEE39, "ieee39/IEEE39bus_3AC.dyr", 4);
}

#[test]
fn ieee39_gensal_esst1a() {
    check(
        IEEE39,
        "ieee39/hadrec/IEEE39_rllib/IEEE39bus_3AC_gridpack.dyr",
        4,
    );
}

#[test]
fn ieee39_gensal_exdc1() {
    check(
        IEEE39,
        "ieee39/hadrec/IEEE39/IEEE39bus_3AC_exdc1_gridpack.dyr",
        4,
    );
}

#[test]
fn ieee300_composite_load_data() {
    check(IEEE300, "ieee300/IEEE300_dyn_cmld_zone1.dyr", 3);
}

#[test]
fn ieee39_acmtblu1_motors_start_in_equilibrium_and_stall_after_a_close_fault() {
    use sim_core::dynamics::acmtblu1_motors;
    let case = case(IEEE39);
    let (net, pf) = solve(&case, true);
    let dyr = read_dyr_file(&data("ieee39/IEEE39bus_3AC.dyr"), DyrOptions::default()).unwrap();
    let motors = acmtblu1_motors(&case, &dyr).unwrap();
    assert_eq!(motors.len(), 3, "504, 507 and 518 (508 is commented out)");
    let mut sim = Simulator::with_motors(
        &net,
        &pf,
        &dyr,
        DynamicOptions {
            network_tolerance: 1e-6,
            ..Default::default()
        },
        &motors,
    )
    .unwrap();
    assert!(sim.init_mismatch() < 1e-9, "{:.2e}", sim.init_mismatch());
    // Load 504 '2' is 200 MW + j73.6: the motor draws 200 MW at power factor 0.98.
    let s = sim.motor_power_mva(0);
    assert!((s.re - 200.0).abs() < 1e-6 && (s.im - 200.0 * 0.98f64.acos().tan()).abs() < 1e-6);
    sim.schedule(&Event::fault(4, 0.5, 0.08, 0.0, 1e-4))
        .unwrap();
    sim.run(3.0, |_| {}).unwrap();
    let stalled = (0..3).filter(|&k| sim.motor(k).1.stalled[0]).count();
    assert!(
        stalled >= 1,
        "a bolted fault at bus 4 stalls the motor behind it"
    );
}

/// A unit with two machine records is refused, naming the second one's line: the first used to
/// win silently, which changes the results without a word (a second exciter or governor was
/// already an error).
#[test]
fn a_second_machine_model_for_one_unit_is_refused() {
    let case = case("ieee39/IEEE39bus_v30.raw");
    let (net, pf) = solve(&case, true);
    let text = std::fs::read_to_string(data("ieee39/IEEE39bus.dyr")).unwrap();
    // The first machine record again, at the end of the file, with another inertia: refused.
    // (An identical repeat is only a warning: a shipped GridPACK file has some, see
    // `ieee39_gensal_exdc1`.)
    let first = text
        .split_inclusive('/')
        .find(|r| r.contains("'GENROU'"))
        .unwrap()
        .trim_start();
    let changed = first.replacen("3.7970", "9.7970", 1);
    assert_ne!(changed, first);
    let doubled = format!("{text}\n{changed}\n");
    let line = doubled[..doubled.rfind(&changed).unwrap()].lines().count() + 1;
    let dyr =
        sim_core::case::dyr::read_dyr(&doubled, "doubled.dyr", DyrOptions::default()).unwrap();
    let err = Simulator::new(&net, &pf, &dyr, DynamicOptions::default())
        .expect_err("refused")
        .to_string();
    assert!(
        err.contains("a second machine model for the same machine"),
        "{err}"
    );
    assert!(
        err.contains(&format!("doubled.dyr:{line}")) || err.contains(&format!("line {line}")),
        "{err}"
    );
}
