//! FIDVR environment benchmarks on the 300-bus case with its 47 composite loads (dt = 1/240 s,
//! `rlgc` config): a full 10 s run of the bus-3 fault with no control (the simulator driven
//! straight through, since the environment ends a failing episode at 6.2 s), the same episode
//! through the environment API (100 control steps or until it ends; with the steps before the
//! fault copied from the pristine run, and all simulated), a reset of a prepared
//! scenario, and saving and restoring a running episode (after clearing, motors stalled: the
//! common case of receding-horizon control; and with a refactorization, the snapshot taken
//! before the fault was applied).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use sim_core::env::{EnvConfig, Environment, FidvrEnv};
use sim_core::scenario::FaultScenario;

fn fidvr(c: &mut Criterion) {
    let mut g = c.benchmark_group("fidvr");
    g.sample_size(20);
    let config = EnvConfig::builtin("rlgc").unwrap();
    let mut env = FidvrEnv::new(&config).unwrap();
    let scenario = FaultScenario::by_id("train/pf1/bus3").unwrap();
    let no_shedding = vec![1.0; env.action_size()];
    g.bench_function("ieee300_cmld_fault_bus3_10s_no_control", |b| {
        b.iter(|| {
            env.reset(&scenario).unwrap();
            // Past the environment's failure rule: 100 control steps of plain simulation.
            while env.simulator().time() < 10.0 - 1e-9 {
                env.step_simulation_only().unwrap();
            }
            black_box(env.simulator().voltages()[0]);
        })
    });
    // After the first episode, the ten control steps before the fault are copied from the
    // operating point's pristine run.
    g.bench_function("ieee300_cmld_episode_env_api", |b| {
        b.iter(|| {
            env.reset(&scenario).unwrap();
            loop {
                let st = env.step(&no_shedding);
                if st.done {
                    break black_box(st.reward);
                }
            }
        })
    });
    // The same episode with every step simulated (an observer sees each integration step,
    // so nothing is copied).
    g.bench_function("ieee300_cmld_episode_env_api_all_simulated", |b| {
        b.iter(|| {
            env.reset(&scenario).unwrap();
            loop {
                let st = env.step_observed(&no_shedding, |_| {});
                if st.done {
                    break black_box(st.reward);
                }
            }
        })
    });
    // A snapshot at 2.0 s, after clearing, and one excursion of 0.1 s from it: a restore
    // copies the states (no factorization, same epoch).
    env.reset(&scenario).unwrap();
    for _ in 0..20 {
        env.step(&no_shedding);
    }
    let mut snap = env.snapshot();
    g.bench_function("ieee300_cmld_save", |b| {
        b.iter(|| {
            env.save(&mut snap);
            black_box(snap.steps_taken())
        })
    });
    env.step(&no_shedding);
    g.bench_function("ieee300_cmld_restore", |b| {
        b.iter(|| {
            env.restore(&snap).unwrap();
            black_box(env.observation()[0])
        })
    });
    // A snapshot at 1.0 s, the fault not yet applied, restored after the fault and its
    // clearing: one numeric refactorization.
    env.reset(&scenario).unwrap();
    for _ in 0..10 {
        env.step(&no_shedding);
    }
    let before_fault = env.snapshot();
    env.step(&no_shedding);
    env.step(&no_shedding);
    let after_clearing = env.snapshot();
    g.bench_function("ieee300_cmld_restore_across_an_event", |b| {
        b.iter(|| {
            env.restore(&before_fault).unwrap();
            // Back to the factors of the cleared network for the next round.
            env.restore(&after_clearing).unwrap();
        })
    });
    g.bench_function("ieee300_cmld_reset", |b| {
        b.iter(|| black_box(env.reset(&scenario).unwrap()))
    });
    g.bench_function("ieee300_cmld_build_4_operating_points", |b| {
        b.iter(|| black_box(FidvrEnv::new(&config).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, fidvr);
criterion_main!(benches);
