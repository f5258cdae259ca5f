//! # es-core: the learning side of fidvr
//!
//! The paper's algorithms as pure library code: the LSTM + FC policy ([`policy`]), observation
//! normalization ([`normalizer`]), the fixed and trainable action masks ([`mask`]),
//! counter-based seeded perturbations ([`noise`]), the ES family as an `ask`/`tell` state
//! machine ([`optimizer`], with the guided subspace in [`subspace`]), and rollouts of a policy
//! on any environment ([`rollout`]), and the one evaluation of a trained policy
//! ([`evaluation`]: the learned-policy adapter, the latent rule, the judged run).
//!
//! Architecture invariant: `es-core` knows the simulator only through
//! `sim_core::env::Environment` and the policy interface `sim_core::env::Policy`; it never reads
//! case files or builds networks.

pub mod cmaes;
pub mod evaluation;
pub mod experiment;
pub mod mask;
pub mod mso;
pub mod noise;
pub mod normalizer;
pub mod optimizer;
pub mod policy;
pub mod rollout;
pub mod subspace;
pub mod train;
pub mod work;

pub use mask::MaskKind;
pub use normalizer::{Normalizer, RunningStat};
pub use optimizer::{Ask, Method, Optimizer, OptimizerConfig, TellReport};
pub use policy::{LstmPolicy, PolicyShape, PolicyState};
