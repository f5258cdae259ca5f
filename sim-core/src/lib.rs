//! # sim-core: the fidvr power-system simulator
//!
//! Reads PSS/E cases, builds the per-unit network, and solves the power flow. Later stages add
//! dynamic models, the integrator and the FIDVR environment on the same network types.
//!
//! Architecture invariants: no async, no threads, no network and no learning code here; parsers
//! take text plus a source name; a solve never panics on bad data (it returns an error or an
//! unconverged result).
//!
//! ```
//! use sim_core::case::raw::read_raw;
//! use sim_core::network::{Network, NetworkOptions};
//! use sim_core::powerflow::{self, PowerFlowOptions};
//!
//! let raw = "0, 100.0, 30
//! two-bus example
//!
//!  1,'SLACK', 230.0, 3, 0, 0, 1, 1, 1.0, 0.0, 1
//!  2,'LOAD',  230.0, 1, 0, 0, 1, 1, 1.0, 0.0, 1
//! 0 / end of bus data
//!  2,'1', 1, 1, 1, 50.0, 10.0
//! 0 / end of load data
//!  1,'1', 0.0, 0.0, 999, -999, 1.02
//! 0 / end of generator data
//!  1, 2,'1', 0.01, 0.1, 0.02
//! 0 / end of branch data
//! ";
//! let case = read_raw(raw, "two-bus.raw").unwrap();
//! let net = Network::from_case(&case, &NetworkOptions::default()).unwrap();
//! let sol = powerflow::solve(&net, PowerFlowOptions::default()).unwrap();
//! assert!(sol.converged);
//! assert!(sol.vm_pu[1] < 1.02);
//! ```

#![warn(missing_docs)]

pub mod case;
pub mod composite_load;
pub mod dynamics;
pub mod env;
pub mod error;
pub mod loadability;
pub mod models;
pub mod network;
pub mod powerflow;
pub mod scenario;
pub mod sparse_lu;

pub use error::CaseError;
