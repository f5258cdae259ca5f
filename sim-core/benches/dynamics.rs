//! Dynamic-simulation benchmarks: the 10 s, 300-bus run with a three-phase fault at bus 3
//! (1.0 s to 1.1 s) at dt = 1/240 s, and the same for the 39-bus case. Setup (case input,
//! power flow, model initialization) is outside the timed part; `reset` plus the run is inside.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use sim_core::case::dyr::{read_dyr, DyrOptions};
use sim_core::case::raw::read_raw;
use sim_core::dynamics::{DynamicOptions, Event, Simulator};
use sim_core::network::{Network, NetworkOptions};
use sim_core::powerflow::{PowerFlow, PowerFlowOptions};

fn prepared(raw: &str, dyr: &str) -> Simulator {
    let case = read_raw(raw, "case.raw").unwrap();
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
    let dyr = read_dyr(dyr, "case.dyr", DyrOptions::default()).unwrap();
    Simulator::new(&net, &pf, &dyr, DynamicOptions::default()).unwrap()
}

fn fault_run(sim: &mut Simulator, bus: u32) {
    sim.reset().unwrap();
    sim.schedule(&Event::fault(bus, 1.0, 0.1, 0.0, 1e-4))
        .unwrap();
    sim.run(10.0, |s| {
        black_box(s.voltages()[0]);
    })
    .unwrap();
}

fn episode(c: &mut Criterion) {
    let mut g = c.benchmark_group("episode");
    g.sample_size(30);
    let mut sim300 = prepared(
        include_str!("../../data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw"),
        include_str!("../../data/ieee300/IEEE300_dyn_v2.dyr"),
    );
    g.bench_function("ieee300_fault_bus3_10s", |b| {
        b.iter(|| fault_run(&mut sim300, 3))
    });
    g.bench_function("ieee300_reset", |b| b.iter(|| sim300.reset().unwrap()));
    let mut sim39 = prepared(
        include_str!("../../data/ieee39/IEEE39bus_v30.raw"),
        include_str!("../../data/ieee39/IEEE39bus.dyr"),
    );
    g.bench_function("ieee39_fault_bus4_10s", |b| {
        b.iter(|| fault_run(&mut sim39, 4))
    });
    g.finish();
}

criterion_group!(benches, episode);
criterion_main!(benches);
