//! A fixed FIDVR workload for profilers: the base-case bus-3 fault with the 47 composite loads,
//! no control, 10 s, `N` times (default 10). Prints the time per episode.
use sim_core::env::{EnvConfig, Environment, FidvrEnv};
use sim_core::scenario::FaultScenario;

fn main() {
    let n: u32 = std::env::args()
        .nth(1)
        .map_or(10, |s| s.parse().expect("N"));
    let mut config = EnvConfig::builtin("rlgc").unwrap();
    config.operating_points = vec!["pf1".into()];
    let mut env = FidvrEnv::new(&config).unwrap();
    let scenario = FaultScenario::by_id("train/pf1/bus3").unwrap();
    let t = std::time::Instant::now();
    for _ in 0..n {
        env.reset(&scenario).unwrap();
        while env.simulator().time() < 10.0 - 1e-9 {
            env.step_simulation_only().unwrap();
        }
    }
    println!(
        "{:?} per episode, {:?}",
        t.elapsed() / n,
        env.simulator().stats()
    );
}
