//! # coordinator: the training service's state holder
//!
//! Will own jobs, the policy parameters, per-scenario latents, the guided-ES subspace, task
//! leases and checkpoints (issue 6). Architecture invariant: it knows `sim-core`, `es-core` and
//! `proto`, but not the worker's internals. Nothing is implemented yet.
