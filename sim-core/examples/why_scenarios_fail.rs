//! Evidence for the scenarios that fail under the best baseline: runs every training and
//! test scenario under the `threshold` policy to the end of the run and, for each one that
//! fails the reference rule or the sustained check, prints the observed buses below the
//! failure level at the end, the A/C motors still stalled then (with the load left at their
//! bus), and the observed voltages of the same buses at rest (the operating point without a
//! fault), and the machines off synchronous speed at the end (lost synchronism).
//!
//! `cargo run --release -p sim-core --example why_scenarios_fail [rlgc|paper]`

use sim_core::env::{EnvConfig, EnvInfo, Environment, EpisodeJudge, FidvrEnv, Policy, Threshold};
use sim_core::scenario::{FaultScenario, ScenarioSet};

fn main() {
    let name = std::env::args().nth(1).unwrap_or_else(|| "rlgc".into());
    let config = EnvConfig::builtin(&name).expect("rlgc or paper");
    let mut env = FidvrEnv::new(&config).expect("the environment");
    let info = env.info().clone();
    let level = info.reward.failure_level_pu;
    let mut at_rest = std::collections::HashMap::new();
    for op in &config.operating_points {
        let obs = env.reset(&FaultScenario::no_fault(op).unwrap()).unwrap();
        let below: Vec<String> = below(&info, &obs, level);
        println!(
            "{op} at rest: lowest observed {:.3} pu; below {level} pu: {}",
            obs[..info.observed_buses.len()]
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min),
            if below.is_empty() {
                "none".into()
            } else {
                below.join(", ")
            }
        );
        at_rest.insert(op.clone(), obs);
    }
    env.set_full_length(true);
    let mut policy = Threshold::new(&info, config.threshold).unwrap();
    for set in [ScenarioSet::Train, ScenarioSet::Test] {
        let mut failing = 0;
        for sc in set.scenarios() {
            let mut obs = env.reset(&sc).unwrap();
            policy.reset(&sc);
            let mut judge = EpisodeJudge::new(&info, &sc);
            let mut a = vec![1.0; info.action_size];
            loop {
                policy.act(&obs, &mut a);
                let st = env.step(&a);
                judge.push(&st);
                obs = st.obs.clone();
                if st.done {
                    break;
                }
            }
            let o = judge.finish();
            if !(o.failed || o.failed_sustained == Some(true)) {
                continue;
            }
            failing += 1;
            let sim = env.simulator();
            let net = sim.network();
            let stalled: Vec<String> = (0..sim.n_motors())
                .filter_map(|k| {
                    let (bus, s) = sim.motor(k);
                    s.stalled.iter().any(|&x| x).then(|| {
                        let number = net.buses[bus].number;
                        // The load bus is 2000000 + the high-voltage bus.
                        let hv = number - 2_000_000;
                        let left = info
                            .action_buses
                            .iter()
                            .position(|&b| b == hv)
                            .map_or("not an action bus".into(), |j| {
                                format!("{:.0} % left", 100.0 * obs[info.observed_buses.len() + j])
                            });
                        format!("{hv} ({left})")
                    })
                })
                .collect();
            // Machines far off synchronous speed at the end have lost synchronism.
            let slipping: Vec<String> = sim
                .machine_names()
                .enumerate()
                .filter_map(|(k, name)| {
                    let w = sim.machine_speed_angle(k).0;
                    ((w - 1.0).abs() > 5e-3).then(|| format!("{name} ({w:.3} pu)"))
                })
                .collect();
            let rest = &at_rest[&sc.operating_point];
            let end_below = below(&info, &obs, level);
            let rest_below = below(&info, rest, level);
            println!(
                "{}: reference {}, sustained {}; lowest observed from 5 s after clearing {:.3} pu; at 10 s below {level} pu: {}; at rest below: {}; {} motors stalled at 10 s: {}; machines off synchronous speed by more than 0.005 pu at 10 s: {}",
                sc.id,
                if o.failed { "fails" } else { "passes" },
                if o.failed_sustained == Some(true) { "fails" } else { "passes" },
                o.min_voltage_sustained_pu.unwrap_or(f64::NAN),
                if end_below.is_empty() { "none".into() } else { end_below.join(", ") },
                if rest_below.is_empty() { "none".into() } else { rest_below.join(", ") },
                stalled.len(),
                stalled.join(", "),
                if slipping.is_empty() { "none".into() } else { slipping.join(", ") }
            );
        }
        println!(
            "{}: {failing} scenarios fail one of the two rules under threshold",
            set.name()
        );
    }
}

/// The observed buses below `level`, as `bus (voltage)`, lowest first.
fn below(info: &EnvInfo, obs: &[f64], level: f64) -> Vec<String> {
    let mut v: Vec<(f64, u32)> = info
        .observed_buses
        .iter()
        .zip(obs)
        .filter(|(_, &v)| v < level)
        .map(|(&b, &v)| (v, b))
        .collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    v.iter().map(|(v, b)| format!("{b} ({v:.3})")).collect()
}
