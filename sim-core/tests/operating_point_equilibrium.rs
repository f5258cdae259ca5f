//! Every operating point the FIDVR environment builds starts at rest: with its composite loads
//! and motors in place and no fault, nothing moves; and the composite-load expansion keeps
//! each load's power at its high-voltage bus.

use num_complex::Complex64 as C64;
use sim_core::case::dyr::read_dyr;
use sim_core::case::raw::read_raw;
use sim_core::dynamics::Simulator;
use sim_core::env::{
    dynamic_options, prepare_operating_case, EnvConfig, Environment, FidvrEnv, InitialLimits,
    DEFAULT_DYR, DEFAULT_RAW,
};
use sim_core::scenario::{FaultScenario, OperatingPoint};

/// The drift bounds the environment promises (the issue's: 1e-4 pu of voltage, 1e-5 pu of
/// speed); at equilibrium the residual drift is round-off and the network tolerance's effect,
/// orders of magnitude below.
const MAX_VOLTAGE_DRIFT_PU: f64 = 1e-4;
const MAX_SPEED_DRIFT_PU: f64 = 1e-5;

/// Largest change from t = 0 of an observed voltage and of a machine speed over a 10 s run
/// without fault or control, sampled at every integration step.
fn drift(env: &mut FidvrEnv, op: &str) -> (f64, f64) {
    env.set_full_length(true);
    let sc = FaultScenario::no_fault(op).unwrap();
    let obs = env.reset(&sc).unwrap();
    let n_v = env.info().observed_buses.len();
    let v0: Vec<f64> = obs[..n_v].to_vec();
    let observed: Vec<usize> = env
        .info()
        .observed_buses
        .iter()
        .map(|b| env.simulator().network().bus_index(*b).unwrap())
        .collect();
    let sim = env.simulator();
    let w0: Vec<f64> = (0..sim.n_machines())
        .map(|k| sim.machine_speed_angle(k).0)
        .collect();
    let (mut dv, mut dw) = (0.0f64, 0.0f64);
    let no_shedding = vec![1.0; env.action_size()];
    loop {
        let st = env.step_observed(&no_shedding, |s| {
            for (&i, &v) in observed.iter().zip(&v0) {
                dv = dv.max((s.voltages()[i].norm() - v).abs());
            }
            for (k, &w) in w0.iter().enumerate() {
                dw = dw.max((s.machine_speed_angle(k).0 - w).abs());
            }
        });
        assert!(st.info.diverged.is_none(), "{op}: {:?}", st.info.diverged);
        if st.done {
            assert!((st.info.time_s - 10.0).abs() < 1e-9, "the whole 10 s");
            break;
        }
    }
    (dv, dw)
}

#[test]
fn every_operating_point_is_an_equilibrium_with_its_composite_loads() {
    let config = EnvConfig::builtin("rlgc").unwrap();
    assert_eq!(config.initial_limits, InitialLimits::Relax, "the default");
    let mut env = FidvrEnv::new(&config).unwrap();
    for op in ["pf1", "pf2", "pf3", "pf4"] {
        let (dv, dw) = drift(&mut env, op);
        println!("{op}: observed voltage drift {dv:.2e} pu, speed drift {dw:.2e} pu");
        assert!(
            dv <= MAX_VOLTAGE_DRIFT_PU,
            "{op}: voltage drift {dv:.2e} pu"
        );
        assert!(dw <= MAX_SPEED_DRIFT_PU, "{op}: speed drift {dw:.2e} pu");
    }
    // What was relaxed is reported with the amounts: at pf2 the condenser 10021 needs a
    // regulator output of about 43 against the DYR's VRMAX 6.812 (its record).
    let v = &env.info().initial_limit_violations;
    let c = v
        .iter()
        .find(|x| x.operating_point == "pf2" && x.unit == "10021_1")
        .expect("10021 at pf2");
    assert_eq!(
        (c.model.as_str(), c.parameter.as_str()),
        ("IEEET1", "VRMAX")
    );
    assert_eq!(c.given, 6.812);
    assert!(c.relaxed && (40.0..46.0).contains(&c.initial), "{c:?}");
    let summary = env.info().initial_limit_summary().unwrap();
    assert!(summary.contains("pf2 10021_1 IEEET1 VRMAX"), "{summary}");
}

#[test]
fn keeping_the_violated_limits_lets_pf3_collapse_without_a_fault() {
    // The same run with the limits as given: the condensers' field voltage runs down from
    // t = 0 and bus 526 (observed, 0.91 pu at rest) collapses (the issue measured 0.53 pu).
    let mut config = EnvConfig::builtin("rlgc").unwrap();
    config.initial_limits = InitialLimits::Keep;
    config.operating_points = vec!["pf3".into()];
    let mut env = FidvrEnv::new(&config).unwrap();
    assert!(env
        .info()
        .initial_limit_violations
        .iter()
        .all(|x| !x.relaxed));
    let k = env
        .info()
        .observed_buses
        .iter()
        .position(|&b| b == 526)
        .unwrap();
    env.set_full_length(true);
    let mut obs = env.reset(&FaultScenario::no_fault("pf3").unwrap()).unwrap();
    let start = obs[k];
    let mut lowest = start;
    loop {
        let st = env.step(&vec![1.0; env.action_size()]);
        obs = st.obs;
        lowest = lowest.min(obs[k]);
        if st.done {
            break;
        }
    }
    assert!(start > 0.9, "{start}");
    assert!(lowest < 0.7, "bus 526 only fell to {lowest:.3} pu");
}

/// Power into the branch between buses `a` and `b` at `a`'s end, pu.
fn flow_into(sim: &Simulator, a: u32, b: u32) -> C64 {
    let net = sim.network();
    let (ia, ib) = (net.bus_index(a).unwrap(), net.bus_index(b).unwrap());
    let v = sim.voltages();
    let br = net
        .branches
        .iter()
        .find(|br| (br.from, br.to) == (ia, ib) || (br.from, br.to) == (ib, ia))
        .expect("the substation transformer");
    if br.from == ia {
        v[ia] * (br.y[0] * v[ia] + br.y[1] * v[ib]).conj()
    } else {
        v[ia] * (br.y[2] * v[ib] + br.y[3] * v[ia]).conj()
    }
}

#[test]
fn the_composite_loads_draw_the_original_power_at_every_operating_point() {
    let config = EnvConfig::builtin("rlgc").unwrap();
    let base = read_raw(DEFAULT_RAW, "ieee300.raw").unwrap();
    let dyr = read_dyr(DEFAULT_DYR, "zone1.dyr", Default::default()).unwrap();
    for k in 1..=4 {
        let op = OperatingPoint::paper(k);
        let oc = prepare_operating_case(&base, &dyr, &config, &op).unwrap();
        let sim = Simulator::with_motors(
            &oc.network,
            &oc.power_flow,
            &dyr,
            dynamic_options(&config),
            &oc.composite.motor_specs(),
        )
        .unwrap();
        let sbase = oc.case.id.sbase_mva;
        let mut worst = 0.0f64;
        for l in &oc.composite.loads {
            // The original load of the scaled case (constant power in the power flow: these
            // records have no current or admittance parts, checked here).
            let orig = oc
                .case
                .loads
                .iter()
                .find(|x| x.bus == l.bus && x.id.trim() == l.load_id)
                .unwrap();
            assert_eq!(
                (orig.ip_mw, orig.iq_mvar, orig.yp_mw, orig.yq_mvar),
                (0.0, 0.0, 0.0, 0.0)
            );
            let want = C64::new(orig.p_mw, orig.q_mvar) / sbase;
            // What the expanded load draws at t = 0 of the dynamic simulation, motors in.
            let got = flow_into(&sim, l.bus, l.low_bus);
            worst = worst.max((got - want).norm());
        }
        println!("{}: worst |S - S0| = {worst:.2e} pu", op.name);
        assert!(
            worst < 1e-6,
            "{}: a composite load draws {worst:.2e} pu off",
            op.name
        );
    }
}
