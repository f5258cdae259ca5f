//! Expands the composite loads of the 300-bus zone-1 case, runs the bus-3 fault and prints the
//! lowest zone-1 voltage over time with the motors' stall count (a quick look at FIDVR).
//! Arguments: `[FmD] [network tolerance]` (defaults: the record's FmD, 1e-6 pu).
use sim_core::case::dyr::{read_dyr, DyrOptions};
use sim_core::case::raw::read_raw;
use sim_core::composite_load::{expand, CompositeOptions};
use sim_core::dynamics::{DynamicOptions, Event, Simulator};
use sim_core::network::{Network, NetworkOptions};
use sim_core::powerflow::{PowerFlow, PowerFlowOptions};

fn main() {
    let case = read_raw(
        include_str!("../../data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw"),
        "ieee300.raw",
    )
    .unwrap();
    let opts = PowerFlowOptions {
        enforce_q_limits: true,
        ..Default::default()
    };
    let net = Network::from_case(&case, &NetworkOptions::default()).unwrap();
    let pf = PowerFlow::new(&net, opts).unwrap().solve();
    let dyr = read_dyr(
        include_str!("../../data/ieee300/IEEE300_dyn_cmld_zone1.dyr"),
        "zone1.dyr",
        DyrOptions::default(),
    )
    .unwrap();
    let fmd: Option<f64> = std::env::args().nth(1).map(|s| s.parse().unwrap());
    let tol: f64 = std::env::args().nth(2).map_or(1e-6, |s| s.parse().unwrap());
    let cc = expand(
        &case,
        &net,
        &pf,
        &dyr,
        &CompositeOptions {
            motor_fraction: fmd,
            ..Default::default()
        },
    )
    .unwrap();
    let net2 = Network::from_case(&cc.case, &NetworkOptions::default()).unwrap();
    let pf2 = PowerFlow::new(&net2, opts).unwrap().solve();
    let mut dv = 0.0f64;
    for b in &case.buses {
        let (i, j) = (
            net.bus_index(b.number).unwrap(),
            net2.bus_index(b.number).unwrap(),
        );
        dv = dv.max((pf.voltages()[i] - pf2.voltages()[j]).norm());
    }
    println!(
        "{} composite loads, expanded PF converged {} in {} it, max dV at original buses {dv:.2e}",
        cc.loads.len(),
        pf2.converged,
        pf2.iterations
    );
    let mut sim = Simulator::with_motors(
        &net2,
        &pf2,
        &dyr,
        DynamicOptions {
            network_tolerance: tol,
            ..Default::default()
        },
        &if std::env::var("NOMOTOR").is_ok() {
            vec![]
        } else {
            cc.motor_specs()
        },
    )
    .unwrap();
    println!(
        "init mismatch {:.2e}, max derivative {:?}",
        sim.init_mismatch(),
        sim.max_derivative()
    );
    let zone1: Vec<usize> = case
        .buses
        .iter()
        .filter(|b| b.zone == 1 && b.base_kv >= 60.0)
        .map(|b| net2.bus_index(b.number).unwrap())
        .collect();
    let t0 = std::time::Instant::now();
    sim.schedule(&Event::fault(3, 1.0, 0.1, 0.0, 1e-4)).unwrap();
    let mut next = 0.0;
    sim.run(10.0, |s| {
        if s.time() >= next - 1e-9 {
            next += 0.5;
            let vmin = zone1
                .iter()
                .map(|&i| s.voltages()[i].norm())
                .fold(9.0, f64::min);
            let stalled = (0..s.n_motors())
                .filter(|&k| s.motor(k).1.stalled[0])
                .count();
            println!(
                "t {:5.2}  min zone-1 V {vmin:.4}  stalled {stalled}",
                s.time()
            );
        }
    })
    .unwrap();
    println!("{:?} wall, {:?}", t0.elapsed(), sim.stats());
}
