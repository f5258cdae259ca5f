//! The MPC baseline: it leaves the episode as it found it, decides the same on any
//! environment (any thread) for the same seed, and on a scenario that the threshold rule loses
//! it finds a plan that recovers.

use sim_core::env::{EnvConfig, Environment, EpisodeJudge, FidvrEnv, Mpc, Policy, Threshold};
use sim_core::scenario::FaultScenario;

/// A small search, to keep the test short (the defaults are larger).
fn config() -> EnvConfig {
    let mut c = EnvConfig::builtin("rlgc").unwrap();
    c.operating_points = vec!["pf3".into()];
    c.mpc.candidates = 6;
    c.mpc.iterations = 2;
    c
}

/// One MPC episode: the per-step rewards and actions.
fn mpc_episode(
    env: &mut FidvrEnv,
    config: &EnvConfig,
    sc: &FaultScenario,
) -> (Vec<f64>, Vec<Vec<f64>>) {
    let info = env.info().clone();
    let mut mpc = Mpc::new(&info, config).unwrap();
    env.reset(sc).unwrap();
    mpc.reset(sc);
    let (mut rewards, mut actions) = (Vec::new(), Vec::new());
    let mut a = vec![1.0; info.action_size];
    loop {
        let before = env.observation().to_vec();
        let t = env.simulator().time();
        mpc.act(env, &mut a).unwrap();
        // Deciding leaves the running episode exactly where it was.
        assert_eq!(env.observation(), &before[..]);
        assert_eq!(env.simulator().time(), t);
        let st = env.step(&a);
        rewards.push(st.reward);
        actions.push(a.clone());
        if st.done {
            break;
        }
    }
    assert!(mpc.stats().decisions > 0 && mpc.stats().rollouts > 0);
    (rewards, actions)
}

#[test]
fn mpc_decides_the_same_on_any_environment_and_beats_the_threshold_rule_where_it_fails() {
    let config = config();
    let sc = FaultScenario::by_id("train/pf3/bus5").unwrap();
    let mut fresh = FidvrEnv::new(&config).unwrap();
    let (rewards, actions) = mpc_episode(&mut fresh, &config, &sc);
    // Another environment with another history (a different scenario run first), as a
    // second evaluation thread would have: the same decisions, bit for bit.
    let mut used = FidvrEnv::new(&config).unwrap();
    let other = FaultScenario::by_id("test/pf3/bus87").unwrap();
    mpc_episode(&mut used, &config, &other);
    let (rewards2, actions2) = mpc_episode(&mut used, &config, &sc);
    assert_eq!(actions, actions2);
    assert!(rewards
        .iter()
        .zip(&rewards2)
        .all(|(a, b)| a.to_bits() == b.to_bits()));
    // The threshold rule fails this scenario (reward -26,334: the failure rule fires); MPC recovers
    // it and scores higher.
    let info = fresh.info().clone();
    let mut rule = Threshold::new(&info, config.threshold).unwrap();
    let mut obs = fresh.reset(&sc).unwrap();
    rule.reset(&sc);
    let mut judge = EpisodeJudge::new(&info, &sc);
    let mut a = vec![1.0; info.action_size];
    loop {
        rule.act(&obs, &mut a);
        let st = fresh.step(&a);
        judge.push(&st);
        obs = st.obs;
        if st.done {
            break;
        }
    }
    let threshold = judge.finish();
    assert!(threshold.failed, "the threshold rule loses {}", sc.id);
    let total: f64 = rewards.iter().sum();
    assert!(
        total > threshold.reward,
        "MPC {total} against threshold {}",
        threshold.reward
    );
    assert!(
        *rewards.last().unwrap() > info.reward.failure_reward,
        "MPC's episode did not fail"
    );
}
