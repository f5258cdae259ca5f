//! A simulation step allocates nothing: a counting global allocator watches 2 s of a 300-bus run
//! that includes a fault (an event and two refactorizations on stored pivots).

// A global allocator is the one place that needs `unsafe`: it forwards to the system allocator
// and only counts.
#![allow(unsafe_code)]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use common::*;
use sim_core::case::dyr::{read_dyr_file, DyrOptions};
use sim_core::dynamics::{DynamicOptions, Event, Simulator};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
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
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for _ in 0..468 {
        sim.step().unwrap();
    }
    let n = ALLOCATIONS.load(Ordering::Relaxed) - before;
    assert_eq!(n, 0, "{n} allocations in 468 steps through a fault");
    assert_eq!(sim.stats().factorizations, 3);
}
