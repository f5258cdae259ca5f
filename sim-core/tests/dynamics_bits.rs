//! Regression pins, not fidelity checks: a digest of every bit the simulator and the FIDVR
//! environment put out over a set of runs that exercise every model and event kind. The
//! expected digests were recorded with the simulator before its dynamics module was split and
//! its machine models were evaluated across units (issue 19); a refactoring that is meant to
//! change no result must leave them unchanged. A change that alters results on purpose
//! updates them, and says in its commit how far the results moved (against the ANDES
//! references and the FIDVR outcomes).
//!
//! The digests cover IEEE-754 bit patterns, so they hold on any x86-64 machine with the same
//! Rust toolchain's code generation of `f64` arithmetic (no FMA contraction: Rust never
//! contracts) and the same `libm` (`sin_cos`, `exp`, `powf`).

mod common;

use common::*;
use num_complex::Complex64 as C64;
use sim_core::case::dyr::{read_dyr, DyrOptions};
use sim_core::dynamics::{acmtblu1_motors, DynamicOptions, Event, EventKind, Simulator};
use sim_core::env::policy::DEFAULT_UVLS_STAGES;
use sim_core::env::{EnvConfig, Environment, FidvrEnv, Policy, Threshold, Uvls};
use sim_core::network::BranchKind;
use sim_core::scenario::ScenarioSet;

/// FNV-1a over 64-bit words.
#[derive(Debug)]
struct Digest(u64);

impl Digest {
    fn new() -> Self {
        Digest(0xcbf2_9ce4_8422_2325)
    }

    fn word(&mut self, w: u64) {
        for b in w.to_le_bytes() {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }

    fn f(&mut self, x: f64) {
        self.word(x.to_bits());
    }

    fn c(&mut self, z: C64) {
        self.f(z.re);
        self.f(z.im);
    }
}

/// Everything observable of a simulator after a step.
fn absorb(d: &mut Digest, sim: &Simulator, tracked: usize) {
    d.f(sim.time());
    sim.voltages().iter().for_each(|&v| d.c(v));
    for k in 0..sim.n_machines() {
        let (w, delta) = sim.machine_speed_angle(k);
        let (efd, pm) = sim.machine_efd_pm(k);
        [w, delta, efd, pm].into_iter().for_each(|x| d.f(x));
    }
    for k in 0..tracked {
        d.f(sim.bus_frequency(k));
    }
    for k in 0..sim.n_motors() {
        let (_, s) = sim.motor(k);
        [s.vm, s.stall_timer, s.theta[0], s.theta[1], s.kuv, s.fth[0]]
            .into_iter()
            .for_each(|x| d.f(x));
        d.word(u64::from(s.stalled[0]) | u64::from(s.stalled[1]) << 1);
        d.c(sim.motor_power_mva(k));
    }
    let st = sim.stats();
    d.word(st.network_solves as u64);
    d.word(st.extra_network_iterations as u64);
}

fn simulator(raw: &str, dyr_text: &str, with_motors: bool) -> Simulator {
    let case = case(raw);
    let (net, pf) = solve(&case, true);
    let dyr = read_dyr(dyr_text, "pinned.dyr", DyrOptions::default()).unwrap();
    let motors = if with_motors {
        acmtblu1_motors(&case, &dyr).unwrap()
    } else {
        Vec::new()
    };
    Simulator::with_motors(
        &net,
        &pf,
        &dyr,
        DynamicOptions {
            relax_violated_limits: true,
            ..Default::default()
        },
        &motors,
    )
    .unwrap()
}

/// Runs `events` to `t_end` and digests every step, then resets and checks the rerun.
fn run(mut sim: Simulator, events: &[Event], track: &[u32], t_end: f64) -> u64 {
    sim.track_bus_frequency(track).unwrap();
    let mut once = || {
        sim.reset().unwrap();
        sim.schedule(events).unwrap();
        let mut d = Digest::new();
        sim.run(t_end, |s| absorb(&mut d, s, track.len())).unwrap();
        d.0
    };
    let first = once();
    assert_eq!(first, once(), "a reset run repeats bit for bit");
    first
}

fn text(rel: &str) -> String {
    std::fs::read_to_string(data(rel)).unwrap()
}

/// The 39-bus dynamic data with two exciters swapped for the models no shipped file uses
/// (SEXS at bus 34, EXST1 at bus 35).
fn ieee39_every_exciter() -> String {
    // Text after a record's `/` on its line is a comment.
    let base: String = text("ieee39/IEEE39bus.dyr")
        .lines()
        .map(|l| match l.find('/') {
            Some(k) => format!("{}/\n", &l[..k]),
            None => format!("{l}\n"),
        })
        .collect();
    let mut records: Vec<String> = base
        .split('/')
        .map(|r| r.trim().to_string())
        .filter(|r| !r.is_empty() && !r.starts_with("34 'IEEET1'") && !r.starts_with("35 'IEEET1'"))
        .collect();
    records.push("34 'SEXS' 1 0.1 10.0 100.0 0.05 0.0 5.0".into());
    records.push("35 'EXST1' 1 0.02 0.2 -0.2 1.0 10.0 200.0 0.02 5.0 -5.0 0.05 0.0 1.0".into());
    records.join(" /\n") + " /\n"
}

/// A fault that clears between grid points, a line trip, a generator trip and load changes.
fn ieee39_events(sim: &Simulator) -> Vec<Event> {
    let net = sim.network();
    let line = net
        .branches
        .iter()
        .find(|b| matches!(b.kind, BranchKind::Line(_)) && net.buses[b.from].number == 16)
        .unwrap();
    let (from, to) = (net.buses[line.from].number, net.buses[line.to].number);
    let mut events = Event::fault(4, 0.5, 0.0833, 0.0, 1e-3).to_vec();
    events.extend([
        Event {
            t: 1.2,
            kind: EventKind::TripBranch {
                from,
                to,
                ckt: line.ckt.clone(),
            },
        },
        Event {
            t: 1.6,
            kind: EventKind::TripGenerator {
                bus: 32,
                id: "1".into(),
            },
        },
        Event {
            t: 2.0,
            kind: EventKind::ScaleLoad {
                bus: 4,
                factor: 0.8,
            },
        },
    ]);
    events
}

#[test]
fn ieee39_every_machine_exciter_and_governor_model() {
    let dyrs = [
        (
            "IEEE39bus.dyr + SEXS + EXST1",
            "ieee39/IEEE39bus_v30.raw",
            ieee39_every_exciter(),
            0xd16d53303a52eee3u64,
        ),
        (
            "GENSAL + ESST1A",
            IEEE39,
            text("ieee39/hadrec/IEEE39_rllib/IEEE39bus_3AC_gridpack.dyr"),
            0x05ecbb63beb3dcd2,
        ),
        (
            "GENSAL + EXDC1",
            IEEE39,
            text("ieee39/hadrec/IEEE39/IEEE39bus_3AC_exdc1_gridpack.dyr"),
            0x08039350911cd831,
        ),
    ];
    let mut got = Vec::new();
    for (name, raw, dyr, expected) in &dyrs {
        let sim = simulator(raw, dyr, false);
        // The substituted exciters drive their machines (neither is set aside).
        let ignored: Vec<_> = sim
            .warnings()
            .iter()
            .filter(|w| w.model == "SEXS" || w.model == "EXST1")
            .filter(|w| w.message.contains("ignored"))
            .collect();
        assert!(ignored.is_empty(), "{name}: {ignored:?}");
        let events = ieee39_events(&sim);
        let d = run(sim, &events, &[4, 16, 39], 4.0);
        println!("{name}: {d:#018x}");
        got.push((name, d, *expected));
    }
    for (name, d, expected) in got {
        assert_eq!(d, expected, "{name}: digest changed");
    }
}

#[test]
fn ieee39_acmtblu1_motors() {
    let sim = simulator(IEEE39, &text("ieee39/IEEE39bus_3AC.dyr"), true);
    let events = Event::fault(4, 0.5, 0.1, 0.0, 1e-3);
    let d = run(sim, &events, &[4], 4.0);
    println!("ACMTBLU1: {d:#018x}");
    assert_eq!(d, 0x8260d46df4a1a2e9, "digest changed");
}

#[test]
fn ieee300_bus3_fault() {
    let sim = simulator(IEEE300, &text("ieee300/IEEE300_dyn_v2.dyr"), false);
    let events = Event::fault(3, 1.0, 0.1, 0.0, 1e-4);
    let d = run(sim, &events, &[3, 7, 526], 5.0);
    println!("300-bus: {d:#018x}");
    assert_eq!(d, 0xa824041229812d22, "digest changed");
}

/// The FIDVR environment with composite loads: observations, rewards and shedding of four
/// scenarios under UVLS and the threshold policy, full length.
#[test]
fn fidvr_episodes_under_uvls_and_threshold() {
    let config = EnvConfig::builtin("rlgc").unwrap();
    let mut env = FidvrEnv::new(&config).unwrap();
    env.set_full_length(true);
    let info = env.info().clone();
    let mut uvls = Uvls::new(&info, &DEFAULT_UVLS_STAGES).unwrap();
    let mut threshold = Threshold::new(&info, config.threshold).unwrap();
    let train = ScenarioSet::Train.scenarios();
    let test = ScenarioSet::Test.scenarios();
    let scenarios = [&train[0], &train[20], &test[5], &test[100]];
    let mut d = Digest::new();
    for scenario in scenarios {
        for policy in [&mut uvls as &mut dyn Policy, &mut threshold] {
            let mut obs = env.reset(scenario).unwrap();
            policy.reset(scenario);
            let mut action = vec![0.0; info.action_size];
            loop {
                policy.act(&obs, &mut action);
                let step = env.step(&action);
                step.obs.iter().for_each(|&x| d.f(x));
                d.f(step.reward);
                step.info.shed_mw.iter().for_each(|&x| d.f(x));
                absorb(&mut d, env.simulator(), 0);
                obs = step.obs;
                if step.done {
                    break;
                }
            }
        }
    }
    println!("FIDVR: {:#018x}", d.0);
    assert_eq!(d.0, 0x7a821d81f9d93beb, "digest changed");
}

/// The digest sees a one-ulp change (so the pins above are not vacuous).
#[test]
fn the_digest_sees_one_ulp() {
    let mut a = Digest::new();
    let mut b = Digest::new();
    a.f(1.0);
    b.f(f64::from_bits(1.0f64.to_bits() + 1));
    assert_ne!(a.0, b.0);
}
