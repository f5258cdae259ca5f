//! # es-core: the learning side of fidvr
//!
//! This crate will hold the paper's algorithms as pure library code: the LSTM+FC policy, the
//! fixed and trainable action masks, counter-based seeded perturbations, and ES, ARS, guided ES
//! and meta strategy optimization as `ask`/`tell` state machines (issue 5).
//!
//! Architecture invariant: `es-core` knows the simulator only through the small environment
//! trait that `sim-core` exports; it never reads case files or builds networks. Nothing is
//! implemented here yet; the crate exists so the dependency direction is fixed from the start.
