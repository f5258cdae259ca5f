//! A policy step (normalization, network, mask) allocates nothing.

#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use es_core::mask::{apply, MaskKind};
use es_core::{LstmPolicy, Normalizer, PolicyShape, PolicyState};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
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
fn a_policy_step_allocates_nothing() {
    let policy = LstmPolicy::new(PolicyShape::PAPER);
    let params = vec![0.01; policy.shape.n_params()];
    let norm = Normalizer::identity(154);
    let obs = vec![0.95; 154];
    let latent = vec![0.1; 16];
    let mut normalized = vec![0.0; 154];
    let mut state = PolicyState::new(&policy.shape);
    let (mut actions, mut criteria) = (vec![0.0; 46], vec![0.0; 5]);
    let volts = vec![0.8; 46];
    let before = ALLOCATIONS.with(Cell::get);
    for k in 0..100 {
        norm.apply(&obs, &mut normalized);
        policy.step(
            &params,
            &normalized,
            &latent,
            &mut state,
            &mut actions,
            &mut criteria,
        );
        apply(
            MaskKind::Trainable,
            &criteria,
            &volts,
            f64::from(k) * 0.1,
            &mut actions,
        );
    }
    assert_eq!(ALLOCATIONS.with(Cell::get) - before, 0);
}
