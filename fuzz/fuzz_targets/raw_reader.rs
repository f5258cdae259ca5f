//! Fuzz the RAW and DYR readers and everything downstream of a successful RAW read: any input
//! must give a value or an error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sim_core::case::dyr::{read_dyr, DyrOptions};
use sim_core::case::raw::read_raw;
use sim_core::network::{Network, NetworkOptions};
use sim_core::powerflow::{PowerFlow, PowerFlowOptions};

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let _ = read_dyr(&text, "fuzz.dyr", DyrOptions { skip_unknown: data.first() == Some(&b'1') });
    if let Ok(case) = read_raw(&text, "fuzz.raw") {
        if let Ok(net) = Network::from_case(&case, &NetworkOptions::default()) {
            if let Ok(mut pf) = PowerFlow::new(&net, PowerFlowOptions { max_iterations: 5, ..Default::default() }) {
                let _ = pf.solve();
            }
        }
    }
});
