//! The composite-load expansion keeps the power flow, and the motors start in equilibrium.

mod common;

use common::{case, data, solve, IEEE300};
use sim_core::case::dyr::{read_dyr_file, DyrOptions};
use sim_core::composite_load::{expand, CompositeOptions, LOAD_BUS_BASE, LOW_BUS_BASE};
use sim_core::dynamics::{DynamicOptions, Simulator};

#[test]
fn expansion_keeps_the_power_flow_and_the_sweep_voltages() {
    let base = case(IEEE300);
    let (net, pf) = solve(&base, true);
    let dyr = read_dyr_file(
        &data("ieee300/IEEE300_dyn_cmld_zone1.dyr"),
        DyrOptions::default(),
    )
    .unwrap();
    let cc = expand(&base, &net, &pf, &dyr, &CompositeOptions::default()).unwrap();
    assert_eq!(cc.loads.len(), 47);
    assert_eq!(cc.case.buses.len(), base.buses.len() + 94);
    assert_eq!(cc.case.loads.len(), base.loads.len() - 47 + 94);
    let (net2, pf2) = solve(&cc.case, true);
    assert!(pf2.converged);
    let v = pf.voltages();
    let v2 = pf2.voltages();
    let mut worst = 0.0f64;
    for b in &base.buses {
        let (i, j) = (
            net.bus_index(b.number).unwrap(),
            net2.bus_index(b.number).unwrap(),
        );
        worst = worst.max((v[i] - v2[j]).norm());
    }
    assert!(worst < 1e-8, "original buses moved by {worst:.2e} pu");
    for l in &cc.loads {
        assert_eq!(l.low_bus, LOW_BUS_BASE + l.bus);
        assert_eq!(l.load_bus, LOAD_BUS_BASE + l.bus);
        let lo = v2[net2.bus_index(l.low_bus).unwrap()].norm();
        let ld = v2[net2.bus_index(l.load_bus).unwrap()].norm();
        assert!(
            (lo - l.v_low_pu).abs() < 1e-8,
            "{}: {lo} vs {}",
            l.bus,
            l.v_low_pu
        );
        assert!(
            (ld - l.v_load_pu).abs() < 1e-8,
            "{}: {ld} vs {}",
            l.bus,
            l.v_load_pu
        );
        // The reference's initialization: low side near mid-band unless the tap is at a
        // limit, load bus at or above 0.95 pu.
        assert!(ld >= 0.95 - 1e-9, "{}: load bus at {ld}", l.bus);
        assert!((0.9..=1.1).contains(&l.tap));
        if l.tap > 0.9 && l.tap < 1.1 {
            assert!((lo - 1.0325).abs() < 0.004, "{}: low side at {lo}", l.bus);
        }
        assert!((l.motor_p_mw - 0.444 * l.load_p_mw).abs() < 1e-9);
        assert!(l.load_p_mw < l.p_mw, "feeder losses come out of the load");
    }
    // Bus 20 (595 MW): MVA base 595 / 1.25 = 476 MVA.
    let l20 = cc.loads.iter().find(|l| l.bus == 20).unwrap();
    assert!((l20.mva_base - 476.0).abs() < 1e-9);

    // The dynamic initialization reproduces the power flow with the motors connected.
    let sim = Simulator::with_motors(
        &net2,
        &pf2,
        &dyr,
        DynamicOptions::default(),
        &cc.motor_specs(),
    )
    .unwrap();
    assert_eq!(sim.n_motors(), 47);
    assert!(sim.init_mismatch() < 1e-9, "{:.2e}", sim.init_mismatch());
    for k in 0..47 {
        let (bus, st) = sim.motor(k);
        assert!(!st.stalled[0] && !st.stalled[1]);
        let l = cc
            .loads
            .iter()
            .find(|l| net2.bus_index(l.load_bus) == Some(bus))
            .unwrap();
        let s = sim.motor_power_mva(k);
        assert!(
            (s.re - l.motor_p_mw).abs() < 1e-6,
            "{} vs {}",
            s.re,
            l.motor_p_mw
        );
        assert!((s.im - l.motor_q_mvar).abs() < 1e-4);
    }
}

#[test]
fn a_record_without_its_load_is_an_error_naming_it() {
    let mut base = case(IEEE300);
    let (net, pf) = solve(&base, true);
    let dyr = read_dyr_file(
        &data("ieee300/IEEE300_dyn_cmld_zone1.dyr"),
        DyrOptions::default(),
    )
    .unwrap();
    base.loads.retain(|l| l.bus != 20);
    let e = expand(&base, &net, &pf, &dyr, &CompositeOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("bus 20") && e.contains("no load"), "{e}");
    assert!(e.contains("IEEE300_dyn_cmld_zone1.dyr:"), "{e}");
}
