//! # proto: the fidvr wire contract
//!
//! The `.proto` files, the generated tonic/prost code and the conversions between wire and domain
//! types will live here (issue 6). Architecture invariant: this is the only crate that knows
//! protobuf; simulator and learning state derive no wire format, and `proto` depends on none of
//! the other fidvr crates. Nothing is implemented yet.
