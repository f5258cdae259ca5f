//! Runs FIDVR episodes with no control and with UVLS on a few scenarios and prints rewards,
//! ends and wall time per episode (a fixed workload for profilers too).
use sim_core::env::{EnvConfig, Environment, FidvrEnv, NoControl, Policy, Uvls};
use sim_core::scenario::FaultScenario;

fn main() {
    let name = std::env::args().nth(1).unwrap_or_else(|| "rlgc".into());
    let ids: Vec<String> = std::env::args().skip(2).collect();
    let ids = if ids.is_empty() {
        vec!["train/pf1/bus3".to_string()]
    } else {
        ids
    };
    let t = std::time::Instant::now();
    let mut env = FidvrEnv::new(&EnvConfig::builtin(&name).unwrap()).unwrap();
    println!(
        "built in {:?}: obs {} act {}",
        t.elapsed(),
        env.observation_size(),
        env.action_size()
    );
    let info = env.info().clone();
    let mut uvls = Uvls::new(&info, &sim_core::env::policy::DEFAULT_UVLS_STAGES).unwrap();
    for id in &ids {
        let sc = FaultScenario::by_id(id).unwrap();
        for (pname, policy) in [
            ("none", &mut NoControl as &mut dyn Policy),
            ("uvls", &mut uvls),
        ] {
            let t = std::time::Instant::now();
            let mut obs = env.reset(&sc).unwrap();
            policy.reset(&sc);
            let mut a = vec![1.0; env.action_size()];
            let mut total = 0.0;
            let mut shed = 0.0;
            loop {
                policy.act(&obs, &mut a);
                let st = env.step(&a);
                total += st.reward;
                shed += st.info.shed_mw.iter().sum::<f64>();
                obs = st.obs;
                if st.done {
                    let vmin = obs[..info.observed_buses.len()]
                        .iter()
                        .copied()
                        .fold(9.0, f64::min);
                    println!(
                        "{id} {pname}: reward {total:.1}, end {:?} at {:.1} s, shed {shed:.0} MW, min V {vmin:.3}, {:?}, {:?}",
                        st.info.end, st.info.time_s, t.elapsed(), env.simulator().stats()
                    );
                    let sim = env.simulator();
                    let stalled = (0..sim.n_motors())
                        .filter(|&k| sim.motor(k).1.stalled[0])
                        .count();
                    println!("  {stalled} motors stalled at the end");
                    break;
                }
            }
        }
    }
}
