//! # worker: runs episodes for the coordinator
//!
//! Will rebuild perturbations from (job seed, iteration, direction), run full simulations on all
//! local cores and return antithetic rewards (issue 6). Architecture invariant: it knows
//! `sim-core`, `es-core` and `proto`, but not the coordinator's internals. Nothing is
//! implemented yet.
