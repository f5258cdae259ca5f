//! A simulation step allocates nothing: a counting global allocator watches 2 s of a 300-bus run
//! that includes a fault (an event and two refactorizations on stored pivots).

// A global allocator is the one place that needs `unsafe`: it forwards to the system allocator
// and only counts.
#![allow(unsafe_code)]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use common::*;
use sim_core::case::dyr::{read_dyr_file, DyrOptions};
use sim_core::dynamics::{DynamicOptions, Event, Simulator};

struct Counting;

thread_local! {
    // Per thread: the tests run in parallel, and each counts only its own allocations.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // `try_with`: the thread-local may already be gone while a thread shuts down.
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn stepping_allocates_nothing() {
    let case = case(IEEE300);
    let (net, pf) = solve(&case, true);
    let dyr = read_dyr_file(&data("ieee300/IEEE300_dyn_v2.dyr"), DyrOptions::default()).unwrap();
    let mut sim = Simulator::new(&net, &pf, &dyr, DynamicOptions::default()).unwrap();
    sim.schedule(&Event::fault(3, 0.5, 0.1, 0.0, 1e-4)).unwrap();
    // Warm up: the first steps may size lazily grown buffers.
    for _ in 0..12 {
        sim.step().unwrap();
    }
    let before = allocations();
    for _ in 0..468 {
        sim.step().unwrap();
    }
    let n = allocations() - before;
    assert_eq!(n, 0, "{n} allocations in 468 steps through a fault");
    assert_eq!(sim.stats().factorizations, 3);
}

#[test]
fn stepping_with_motors_and_shedding_allocates_nothing() {
    use sim_core::composite_load::{expand, CompositeOptions};
    let case = case(IEEE300);
    let (net, pf) = solve(&case, true);
    let dyr = read_dyr_file(
        &data("ieee300/IEEE300_dyn_cmld_zone1.dyr"),
        DyrOptions::default(),
    )
    .unwrap();
    let cc = expand(&case, &net, &pf, &dyr, &CompositeOptions::default()).unwrap();
    let (net2, pf2) = solve(&cc.case, true);
    let options = DynamicOptions {
        network_tolerance: 1e-4,
        ..Default::default()
    };
    let mut sim = Simulator::with_motors(&net2, &pf2, &dyr, options, &cc.motor_specs()).unwrap();
    // A fault clearing between grid points: partial steps too.
    sim.schedule(&Event::fault(3, 0.5, 0.08, 0.0, 1e-4))
        .unwrap();
    for _ in 0..12 {
        sim.step().unwrap();
    }
    let load_buses: Vec<usize> = cc
        .loads
        .iter()
        .map(|l| net2.bus_index(l.load_bus).unwrap())
        .collect();
    let before = allocations();
    for k in 0..480 {
        if k % 24 == 0 && k > 200 {
            for (j, &b) in load_buses.iter().enumerate() {
                let f = sim.load_fraction(b);
                if j % 3 == 0 {
                    sim.set_load_fraction(b, (f - 0.2).max(0.0));
                }
            }
        }
        sim.step().unwrap();
    }
    let n = allocations() - before;
    assert_eq!(
        n, 0,
        "{n} allocations in 480 steps with motors and shedding"
    );
    assert_eq!(sim.n_motors(), 47);
}
