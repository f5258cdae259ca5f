//! Fuzz the RAW reader and everything downstream of a successful read: any input must give a
//! `Case` or a `CaseError`, and a case must give a network or a `NetworkError`, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sim_core::case::raw::read_raw;
use sim_core::network::{Network, NetworkOptions};
use sim_core::powerflow::{PowerFlow, PowerFlowOptions};

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(case) = read_raw(&text, "fuzz.raw") {
        if let Ok(net) = Network::from_case(&case, &NetworkOptions::default()) {
            if let Ok(mut pf) = PowerFlow::new(&net, PowerFlowOptions { max_iterations: 5, ..Default::default() }) {
                let _ = pf.solve();
            }
        }
    }
});
