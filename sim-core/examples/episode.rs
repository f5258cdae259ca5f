//! Runs the 300-bus bus-3 fault episode `N` times (default 1) and prints the time per episode:
//! a fixed workload for profilers (`valgrind --tool=callgrind`, `perf`).
use sim_core::case::dyr::{read_dyr, DyrOptions};
use sim_core::case::raw::read_raw;
use sim_core::dynamics::{DynamicOptions, Event, Simulator};
use sim_core::network::{Network, NetworkOptions};
use sim_core::powerflow::{PowerFlow, PowerFlowOptions};

fn main() {
    let case = read_raw(
        include_str!("../../data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw"),
        "ieee300.raw",
    )
    .unwrap();
    let net = Network::from_case(&case, &NetworkOptions::default()).unwrap();
    let pf = PowerFlow::new(
        &net,
        PowerFlowOptions {
            enforce_q_limits: true,
            ..Default::default()
        },
    )
    .unwrap()
    .solve();
    let dyr = read_dyr(
        include_str!("../../data/ieee300/IEEE300_dyn_v2.dyr"),
        "ieee300.dyr",
        DyrOptions::default(),
    )
    .unwrap();
    let mut sim = Simulator::new(&net, &pf, &dyr, DynamicOptions::default()).unwrap();
    let n: u32 = std::env::args().nth(1).map_or(1, |s| s.parse().expect("N"));
    let t = std::time::Instant::now();
    for _ in 0..n {
        sim.reset().unwrap();
        sim.schedule(&Event::fault(3, 1.0, 0.1, 0.0, 1e-4)).unwrap();
        sim.run(10.0, |s| {
            std::hint::black_box(s.voltages()[0]);
        })
        .unwrap();
    }
    println!("{:?} per episode", t.elapsed() / n);
}
