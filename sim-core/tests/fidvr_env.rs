//! The FIDVR environment against the reference environment's definitions (notes section 2)
//! and the physics it must show.

use std::sync::OnceLock;

use sim_core::env::policy::DEFAULT_UVLS_STAGES;
use sim_core::env::{EnvConfig, Environment, EpisodeEnd, FidvrEnv, NoControl, Policy, Uvls};
use sim_core::scenario::FaultScenario;

/// The 46 action buses of the reference (notes 2.3), as a set.
const ACTION_BUSES: [u32; 46] = [
    20, 17, 5, 61, 73, 59, 76, 44, 14, 38, 10, 526, 15, 6, 71, 319, 108, 1190, 57, 9, 49, 1, 41,
    37, 99, 11, 22, 102, 21, 77, 63, 27, 53, 98, 90, 110, 52, 94, 8, 13, 47, 72, 2, 70, 33, 562,
];

fn env(name: &str) -> FidvrEnv {
    FidvrEnv::new(&EnvConfig::builtin(name).unwrap()).unwrap()
}

fn rlgc() -> &'static std::sync::Mutex<FidvrEnv> {
    static ENV: OnceLock<std::sync::Mutex<FidvrEnv>> = OnceLock::new();
    ENV.get_or_init(|| std::sync::Mutex::new(env("rlgc")))
}

/// The observed buses of the reference: 1-17 (no 18), 19-27, 33-49, 51-55, 57-64, 69-74,
/// 76-81, 84-92, 94, 97-100, 102-105, 107-110, 112-114, 201, 207, 319, 320, 322-324, 526, 528,
/// 531, 552, 562, 609, 1190, 1200.
fn reference_observed() -> Vec<u32> {
    let ranges: [(u32, u32); 24] = [
        (1, 17),
        (19, 27),
        (33, 49),
        (51, 55),
        (57, 64),
        (69, 74),
        (76, 81),
        (84, 92),
        (94, 94),
        (97, 100),
        (102, 105),
        (107, 110),
        (112, 114),
        (201, 201),
        (207, 207),
        (319, 320),
        (322, 324),
        (526, 526),
        (528, 528),
        (531, 531),
        (552, 552),
        (562, 562),
        (609, 609),
        (1190, 1190),
    ];
    let mut v: Vec<u32> = ranges.iter().flat_map(|&(a, b)| a..=b).collect();
    v.push(1200);
    v
}

#[test]
fn observation_and_action_spaces_match_the_reference() {
    let e = rlgc().lock().unwrap_or_else(|e| e.into_inner());
    let info = e.info();
    assert_eq!((info.observation_size, info.action_size), (154, 46));
    let mut observed = info.observed_buses.clone();
    observed.sort_unstable();
    assert_eq!(observed, reference_observed());
    let mut actions = info.action_buses.clone();
    actions.sort_unstable();
    let mut expected = ACTION_BUSES.to_vec();
    expected.sort_unstable();
    assert_eq!(actions, expected);
    assert_eq!(
        info.composite_loads.len(),
        47,
        "46 zone-1 loads and bus 119"
    );
    assert_eq!(info.observation_names[0], "v_1");
    assert!(info.observation_names[108].starts_with("remaining_"));
    assert!(info.observation_names[108].ends_with("_loadBus"));
    // The base-case loads of the reference's table (MW): 20: 595, 17: 561, 562: 50.5.
    let pf1 = &info.action_initial_mw[0].1;
    for (bus, mw) in [(20, 595.0), (17, 561.0), (562, 50.5)] {
        let j = info.action_buses.iter().position(|b| *b == bus).unwrap();
        assert!((pf1[j] - mw).abs() < 1e-6, "bus {bus}: {}", pf1[j]);
    }
    let total: f64 = pf1.iter().sum();
    assert!((total - 5877.0).abs() < 1.0, "total {total} MW");
}

#[test]
fn the_base_case_fault_leaves_zone_one_depressed_without_control() {
    let mut e = rlgc().lock().unwrap_or_else(|e| e.into_inner());
    let sc = FaultScenario::by_id("train/pf1/bus3").unwrap();
    let obs = e.reset(&sc).unwrap();
    assert!(obs[..108].iter().all(|v| *v > 0.9), "pre-fault voltages");
    assert!(obs[108..].iter().all(|f| *f == 1.0));
    let a = vec![1.0; 46];
    let mut lowest_after_2s = f64::INFINITY;
    let last;
    loop {
        let st = e.step(&a);
        let t = st.info.time_s;
        if t > 1.1 + 2.0 - 1e-9 {
            let m = st.obs[..108].iter().copied().fold(f64::INFINITY, f64::min);
            lowest_after_2s = lowest_after_2s.min(m);
        }
        assert!(st.info.shed_mw.iter().all(|s| *s == 0.0));
        if st.done {
            last = Some(st);
            break;
        }
    }
    let st = last.unwrap();
    // Stalled A/C motors hold zone 1 below 0.8 pu for seconds after clearing, and the
    // failure rule (below 0.9 pu 5 s after clearing) ends the episode.
    assert!(lowest_after_2s < 0.8, "{lowest_after_2s}");
    assert_eq!(st.info.end, Some(EpisodeEnd::Failed));
    assert!(st.info.failed);
    assert_eq!(st.reward, -10000.0);
    assert!((st.info.time_s - 6.2).abs() < 1e-9, "{}", st.info.time_s);
    let stalled = (0..e.simulator().n_motors())
        .filter(|&k| e.simulator().motor(k).1.stalled[0])
        .count();
    assert!(stalled >= 10, "{stalled} motors stalled");
}

#[test]
fn reward_terms_follow_the_reference() {
    let mut e = rlgc().lock().unwrap_or_else(|e| e.into_inner());
    let sc = FaultScenario::by_id("train/pf1/bus5").unwrap();
    e.reset(&sc).unwrap();
    let info = e.info().clone();
    let mut a = vec![1.0; 46];
    // Before the fault any request to shed is refused and costs the pre-fault penalty.
    a[0] = 0.0;
    let st = e.step(&a);
    assert_eq!(st.reward, -100.0);
    assert!(st.info.shed_mw.iter().all(|s| *s == 0.0));
    assert_eq!(st.obs[108], 1.0);
    a[0] = 1.0;
    for _ in 1..11 {
        let st = e.step(&a);
        assert_eq!(
            st.reward, 0.0,
            "no deficit before clearing at {}",
            st.info.time_s
        );
    }
    // t = 1.1 s: the fault has cleared. Shed 20 % at the first action bus five times, then
    // ask once more: invalid.
    let p0 = info.action_initial_mw[0].1[0];
    let mut rewards = Vec::new();
    for k in 0..6 {
        a[0] = -1.0;
        let st = e.step(&a);
        let expected_shed = if k < 5 { 0.2 * p0 } else { 0.0 };
        assert!((st.info.shed_mw[0] - expected_shed).abs() < 1e-9, "{k}");
        assert_eq!(st.info.invalid_actions, usize::from(k == 5));
        let remaining = (1.0 - 0.2 * (k + 1).min(5) as f64).max(0.0);
        assert!((st.obs[108] - remaining).abs() < 1e-12, "{}", st.obs[108]);
        // Reward = 30 * deficit sum - 150 * shed pu - 3 * invalid, with the reference's
        // envelope written out by hand (notes 2.4: 0.70 pu until 0.33 s after clearing, 0.80
        // until 0.5 s, 0.90 until 1.5 s): these steps end 0.1 ... 0.6 s after clearing. At
        // 0.5 s exactly the reference's strict inequalities leave the level open; the
        // environment takes the next one.
        let level = [0.70, 0.70, 0.70, 0.80, 0.90, 0.90][k];
        let deficit: f64 = st.obs[..108].iter().map(|v| (v - level).min(0.0)).sum();
        let expected = 30.0 * deficit - 150.0 * expected_shed / 100.0 - 3.0 * (k == 5) as u8 as f64;
        assert!(
            (st.reward - expected).abs() < 1e-9,
            "{k}: {} vs {expected}",
            st.reward
        );
        rewards.push(st.reward);
    }
    assert!(rewards.iter().all(|r| *r < 0.0));
}

#[test]
fn episodes_repeat_bit_for_bit() {
    let mut e = rlgc().lock().unwrap_or_else(|e| e.into_inner());
    let run = |e: &mut FidvrEnv, id: &str| {
        let sc = FaultScenario::by_id(id).unwrap();
        let first = e.reset(&sc).unwrap();
        let mut out: Vec<u64> = first.iter().map(|v| v.to_bits()).collect();
        let mut n_obs = first.len();
        let mut k = 0usize;
        loop {
            // A fixed, varied action sequence.
            let a: Vec<f64> = (0..46)
                .map(|j| ((j * 7 + k * 3) % 11) as f64 / 5.0 - 1.0)
                .collect();
            let st = e.step(&a);
            out.push(st.reward.to_bits());
            out.extend(st.obs.iter().map(|v| v.to_bits()));
            n_obs = n_obs.max(st.obs.len());
            k += 1;
            if st.done {
                break;
            }
        }
        (out, n_obs)
    };
    let first = run(&mut e, "train/pf3/bus12");
    let _other = run(&mut e, "test/pf2/bus160");
    let again = run(&mut e, "train/pf3/bus12");
    assert_eq!(first, again);
}

#[test]
fn test_scenarios_clear_between_grid_points() {
    // The test faults clear at 0.58 s; the step grid is 1/240 s. The simulator lands on it.
    let mut e = rlgc().lock().unwrap_or_else(|e| e.into_inner());
    let sc = FaultScenario::by_id("test/pf1/bus23").unwrap();
    e.reset(&sc).unwrap();
    let a = vec![1.0; 46];
    for _ in 0..5 {
        e.step(&a);
    }
    let mut times = Vec::new();
    let st = e.step_observed(&a, |s| times.push(s.time()));
    assert!((st.info.time_s - 0.6).abs() < 1e-9);
    // 0.5 s to 0.6 s: 24 grid steps, one of them split at 0.58 s into a partial step that
    // ends on the clearing and the rest of the interval: 25 steps in all.
    assert_eq!(times.len(), 25, "{times:?}");
    assert!(
        times.iter().any(|&t| (t - 0.58).abs() < 1e-12),
        "a step ends on the clearing: {times:?}"
    );
    // Every other step ends on the 1/240 s grid.
    let off_grid: Vec<f64> = times
        .iter()
        .copied()
        .filter(|t| ((t * 240.0) - (t * 240.0).round()).abs() > 1e-6)
        .collect();
    assert_eq!(off_grid.len(), 1, "{off_grid:?}");
    assert!(st.obs[..108].iter().all(|v| v.is_finite()));
}

#[test]
fn uvls_sheds_in_stages_and_none_never_sheds() {
    let mut e = rlgc().lock().unwrap_or_else(|e| e.into_inner());
    let info = e.info().clone();
    let mut uvls = Uvls::new(&info, &DEFAULT_UVLS_STAGES).unwrap();
    let sc = FaultScenario::by_id("train/pf1/bus3").unwrap();
    let mut obs = e.reset(&sc).unwrap();
    uvls.reset(&sc);
    let mut a = vec![0.0; 46];
    let mut shed = vec![0.0; 46];
    loop {
        uvls.act(&obs, &mut a);
        let st = e.step(&a);
        for (s, x) in shed.iter_mut().zip(&st.info.shed_mw) {
            *s += x;
        }
        obs = st.obs;
        if st.done {
            break;
        }
    }
    // Buses that stayed depressed shed all three stages (30 % of their load), none more.
    let p0 = &info.action_initial_mw[0].1;
    assert!(shed.iter().zip(p0).all(|(s, p)| *s <= 0.3 * p + 1e-9));
    assert!(shed
        .iter()
        .zip(p0)
        .any(|(s, p)| (*s - 0.3 * p).abs() < 1e-9));
    let mut none = NoControl;
    let mut a = vec![0.0; 46];
    none.act(&obs, &mut a);
    assert!(a.iter().all(|x| *x == 1.0));
}

#[test]
fn bad_scenarios_and_actions_are_reported() {
    let mut e = rlgc().lock().unwrap_or_else(|e| e.into_inner());
    let mut sc = FaultScenario::by_id("train/pf1/bus3").unwrap();
    sc.fault_bus = Some(99_999);
    let err = e.reset(&sc).unwrap_err().to_string();
    assert!(err.contains("bus 99999"), "{err}");
    let mut sc = FaultScenario::by_id("train/pf1/bus3").unwrap();
    sc.operating_point = "pf9".into();
    assert!(e.reset(&sc).is_err());
    // NaN actions shed nothing and count as invalid (after the fault started, where an
    // action of -1 at another bus does shed).
    let sc = FaultScenario::by_id("train/pf1/bus3").unwrap();
    e.reset(&sc).unwrap();
    let mut a = vec![1.0; 46];
    for _ in 0..10 {
        e.step(&a);
    }
    a[3] = f64::NAN;
    a[4] = -1.0;
    let st = e.step(&a);
    assert_eq!(st.info.invalid_actions, 1);
    assert_eq!(st.info.shed_mw[3], 0.0);
    assert!(st.info.shed_mw[4] > 0.0);
    assert_eq!(st.obs[108 + 3], 1.0, "nothing left bus 3");
    assert!(
        (st.obs[108 + 4] - 0.8).abs() < 1e-12,
        "-1 sheds 20 % at bus 4"
    );
}

#[test]
fn the_paper_config_has_a_third_of_the_load_in_motors() {
    let e = env("paper");
    for l in &e.info().composite_loads {
        assert!((l.motor_p_mw - 0.33 * l.load_p_mw).abs() < 1e-9);
        assert_eq!(l.motor.vstall, 0.5);
        assert_eq!(l.motor.tstall, 0.05);
    }
    let r = env("rlgc");
    for l in &r.info().composite_loads {
        assert!((l.motor_p_mw - 0.444 * l.load_p_mw).abs() < 1e-9);
        assert_eq!(l.motor.vstall, 0.45);
    }
}

#[test]
fn a_diverging_simulation_ends_the_episode_as_a_failure() {
    // A step of 0.1 s is far beyond the explicit scheme's stability limit (T''do = 0.03 s):
    // the simulation blows up, and the environment must report it, not panic.
    let mut config = EnvConfig::builtin("rlgc").unwrap();
    config.steps_per_second = 10;
    config.operating_points = vec!["pf1".into()];
    let mut e = FidvrEnv::new(&config).unwrap();
    let sc = FaultScenario::by_id("train/pf1/bus3").unwrap();
    e.reset(&sc).unwrap();
    let a = vec![1.0; 46];
    let mut last = None;
    for _ in 0..100 {
        let st = e.step(&a);
        if st.done {
            last = Some(st);
            break;
        }
    }
    let st = last.expect("the episode ends");
    assert!(st.info.diverged.is_some(), "{:?}", st.info);
    assert!(st.info.failed);
    assert_eq!(st.info.end, Some(EpisodeEnd::Diverged));
    assert_eq!(st.reward, -10000.0);
    assert!(st.obs.iter().all(|v| v.is_finite()));
    // The environment is usable again after a reset.
    let obs = e.reset(&sc).unwrap();
    assert!(obs[..108].iter().all(|v| *v > 0.9));
}

#[test]
fn a_full_length_run_contains_the_reference_episode_bit_for_bit() {
    use sim_core::env::{EpisodeJudge, Threshold};
    let mut e = rlgc().lock().unwrap_or_else(|e| e.into_inner());
    let info = e.info().clone();
    let config = e.config().clone();
    let sc = FaultScenario::by_id("train/pf2/bus12").unwrap();
    let run = |e: &mut FidvrEnv, full: bool| {
        e.set_full_length(full);
        let mut p = Threshold::new(&info, config.threshold).unwrap();
        let mut obs = e.reset(&sc).unwrap();
        p.reset(&sc);
        let mut a = vec![1.0; 46];
        let mut judge = EpisodeJudge::new(&info, &sc);
        let mut steps = Vec::new();
        loop {
            p.act(&obs, &mut a);
            let st = e.step(&a);
            judge.push(&st);
            steps.push(st.clone());
            obs = st.obs;
            if st.done {
                break;
            }
        }
        e.set_full_length(false);
        (steps, judge.finish())
    };
    let (reference, ref_outcome) = run(&mut e, false);
    let (full, outcome) = run(&mut e, true);
    // The reference episode ends early (stop or failure rule at 6.2 s); the full run goes on
    // to 10 s and its first steps are the same steps, bit for bit, but for `done` on the
    // step where the rule fires.
    assert!(reference.len() < full.len() && full.len() == 100);
    let n = reference.len();
    let last = reference.last().unwrap();
    assert!(last.done && last.info.end.is_some());
    assert!(!full[n - 1].done && full[n - 1].info.end == last.info.end);
    let same = full[..n].iter().zip(&reference).all(|(f, r)| {
        f.obs == r.obs && f.reward.to_bits() == r.reward.to_bits() && f.info == r.info
    });
    assert!(
        same,
        "the full run's prefix differs from the reference episode"
    );
    let reward: f64 = reference.iter().map(|s| s.reward).sum();
    assert_eq!(outcome.reward.to_bits(), reward.to_bits());
    assert_eq!(
        (outcome.steps, outcome.end),
        (reference.len(), last.info.end)
    );
    assert_eq!(ref_outcome.reward.to_bits(), reward.to_bits());
    // The reference run cannot judge the sustained window; the full run can, by its own
    // definition: the lowest observed voltage at the control steps from 6.1 s to 10 s.
    assert_eq!(ref_outcome.failed_sustained, None);
    let lowest = full
        .iter()
        .filter(|s| s.info.time_s >= 6.1 - 1e-9)
        .flat_map(|s| s.obs[..108].iter().copied())
        .fold(f64::INFINITY, f64::min);
    assert_eq!(outcome.min_voltage_sustained_pu, Some(lowest));
    assert_eq!(outcome.failed_sustained, Some(lowest < 0.90));
    let shed: f64 = full.iter().flat_map(|s| s.info.shed_mw.iter()).sum();
    assert!((outcome.shed_full_mw - shed).abs() < 1e-9);
    // Network solutions short of the tolerance: the steps' counts add up to the outcome's
    // and to the simulator's own counter over the run (this scenario stalls motors, so
    // there are some).
    let unconverged: usize = full
        .iter()
        .map(|s| s.info.unconverged_network_solutions)
        .sum();
    assert!(unconverged > 0);
    assert_eq!(outcome.unconverged_network_solutions, unconverged);
    // (A reset restores the counter of the operating point's snapshot.)
    e.reset(&sc).unwrap();
    let at_reset = e.simulator().stats().unconverged_network_solutions;
    run(&mut e, true);
    assert_eq!(
        e.simulator().stats().unconverged_network_solutions - at_reset,
        unconverged
    );
}

/// The bits of every bus voltage after each of the next `n` integration steps.
fn voltage_trace(e: &mut FidvrEnv, n: usize) -> Vec<(u64, u64)> {
    let mut v = Vec::new();
    for _ in 0..n {
        e.step_simulation_only().unwrap();
        v.extend(
            e.simulator()
                .voltages()
                .iter()
                .map(|c| (c.re.to_bits(), c.im.to_bits())),
        );
    }
    v
}

#[test]
fn a_restored_snapshot_repeats_the_same_steps_bit_for_bit() {
    let mut e = rlgc().lock().unwrap_or_else(|e| e.into_inner());
    let sc = FaultScenario::by_id("train/pf2/bus12").unwrap();
    // A plan that sheds at a few buses now and then (deterministic).
    let plan = |k: usize, j: usize| if (k + j).is_multiple_of(7) { -0.6 } else { 1.0 };
    let other = |k: usize, j: usize| {
        if (k * 3 + j).is_multiple_of(5) {
            -1.0
        } else {
            1.0
        }
    };
    let run = |e: &mut FidvrEnv, a: &dyn Fn(usize, usize) -> f64, n: usize| {
        let mut out = Vec::new();
        for k in 0..n {
            let act: Vec<f64> = (0..46).map(|j| a(k, j)).collect();
            let st = e.step(&act);
            let done = st.done;
            out.push(st);
            if done {
                break;
            }
        }
        out
    };
    let same = |a: &[sim_core::env::Step], b: &[sim_core::env::Step]| {
        a.len() == b.len()
            && a.iter().zip(b).all(|(x, y)| {
                x.obs
                    .iter()
                    .zip(&y.obs)
                    .all(|(p, q)| p.to_bits() == q.to_bits())
                    && x.reward.to_bits() == y.reward.to_bits()
                    && x.info == y.info
                    && x.done == y.done
            })
    };
    e.set_full_length(false);
    e.reset(&sc).unwrap();
    // 1. At t = 1.0 s, just before the fault is applied: the excursion crosses the fault and
    //    its clearing (two refactorizations) and sheds; the restore must undo all of it.
    run(&mut e, &|_, _| 1.0, 10);
    let at_fault = e.snapshot();
    let obs_at_fault = e.observation().to_vec();
    let first = run(&mut e, &plan, 30);
    assert_ne!(e.observation(), &obs_at_fault[..]);
    e.restore(&at_fault).unwrap();
    assert_eq!(e.observation(), &obs_at_fault[..]);
    let again = run(&mut e, &plan, 30);
    assert!(same(&first, &again), "restore at 1.0 s");
    // The same after a different excursion (other buses shed, further in time).
    e.restore(&at_fault).unwrap();
    run(&mut e, &other, 40);
    e.restore(&at_fault).unwrap();
    let third = run(&mut e, &plan, 30);
    assert!(same(&first, &third), "restore after another excursion");
    // 2. In the middle of the fault (1.05 s, between control steps): the snapshot's factors
    //    hold the fault.
    e.reset(&sc).unwrap();
    run(&mut e, &|_, _| 1.0, 10);
    for _ in 0..12 {
        e.step_simulation_only().unwrap();
    }
    let mid = e.snapshot();
    let a = voltage_trace(&mut e, 60);
    e.restore(&mid).unwrap();
    let b = voltage_trace(&mut e, 60);
    assert!(a == b, "restore in the middle of the fault");
}

/// The test fault at bus 320 makes the network factorization pivot afresh (the reset's pivots
/// turn too small), and the clearing is refactored on those new pivots. A restore across that
/// must still give the snapshot's bits: back into the fault after its clearing (faer's own
/// factors of the faulted matrix, not a refactorization of it), back before the fault (the
/// reset's pivots, not the fault's), and forward past the clearing from the reset's pivots
/// (the fault's pivots chosen again), from pivots an equal fault chose again, and in a later
/// episode.
#[test]
fn a_restore_across_fresh_pivots_repeats_the_same_steps_bit_for_bit() {
    let mut e = rlgc().lock().unwrap_or_else(|e| e.into_inner());
    let keep = vec![1.0; 46];
    e.set_full_length(false);
    for id in ["test/pf1/bus320", "test/pf3/bus320"] {
        let sc = FaultScenario::by_id(id).unwrap();
        let to_fault = |e: &mut FidvrEnv| {
            e.reset(&sc).unwrap();
            // To the fault's start (0.5 s), where the pivots are still the reset's.
            for _ in 0..5 {
                e.step(&keep);
            }
            assert!(e.simulator().on_reset_pivots(), "{id}");
        };
        to_fault(&mut e);
        let before_fault = e.snapshot();
        // Into the fault, which needs fresh pivots.
        let into_fault = voltage_trace(&mut e, 6);
        assert!(
            !e.simulator().on_reset_pivots(),
            "{id}: the fault pivots afresh (otherwise this test tests nothing)"
        );
        let in_fault = e.snapshot();
        // Past the clearing (0.5 s + 5 cycles), refactored on the fault's pivots.
        let past_clearing = voltage_trace(&mut e, 34);
        let after_clearing = e.snapshot();
        let after = voltage_trace(&mut e, 60);
        let factorizations = e.simulator().stats().factorizations;
        let from_fault = [past_clearing.clone(), after.clone()].concat();
        e.restore(&in_fault).unwrap();
        assert!(!e.simulator().on_reset_pivots());
        assert!(
            voltage_trace(&mut e, 94) == from_fault,
            "{id}: restored in the fault"
        );
        assert_eq!(e.simulator().stats().factorizations, factorizations);
        e.restore(&before_fault).unwrap();
        assert!(
            e.simulator().on_reset_pivots(),
            "{id}: back on the reset's pivots"
        );
        assert!(
            voltage_trace(&mut e, 6) == into_fault,
            "{id}: restored before the fault"
        );
        assert!(
            voltage_trace(&mut e, 94) == from_fault,
            "{id}: on, past the clearing"
        );
        // Forward past the clearing from the reset's pivots: the fault's are chosen again.
        e.restore(&before_fault).unwrap();
        e.restore(&after_clearing).unwrap();
        assert!(!e.simulator().on_reset_pivots());
        assert!(
            voltage_trace(&mut e, 60) == after,
            "{id}: after the clearing, from the reset's pivots"
        );
        // Through the fault again (its pivots chosen by another factorization of the same
        // matrix), then forward past the clearing.
        e.restore(&before_fault).unwrap();
        assert!(
            voltage_trace(&mut e, 40) == [into_fault.clone(), past_clearing].concat(),
            "{id}"
        );
        e.restore(&after_clearing).unwrap();
        assert!(
            voltage_trace(&mut e, 60) == after,
            "{id}: after the clearing, from equal pivots"
        );
        // A later episode, then back into the first one.
        to_fault(&mut e);
        assert!(
            voltage_trace(&mut e, 6) == into_fault,
            "{id}: a new episode"
        );
        e.restore(&after_clearing).unwrap();
        assert!(
            voltage_trace(&mut e, 60) == after,
            "{id}: after the clearing, in a new episode"
        );
        // And a restore that needs no new factors leaves the ones in force.
        let again = e.snapshot();
        let end = voltage_trace(&mut e, 10);
        e.restore(&again).unwrap();
        assert!(
            voltage_trace(&mut e, 10) == end,
            "{id}: restored without an event between"
        );
    }
}

/// Before its fault an episode is its operating point's pristine run (nothing is shed before a
/// fault), and until it sheds it is its scenario's run with nothing shed, so an environment
/// copies those control steps from the episodes that took them first. Every output is the
/// bits of the simulated steps: compared against `step_observed`, which never copies, over
/// faults before, at and after the recorded steps, a scenario without a fault, control steps
/// off the recorded ones, and shedding requested before the fault (ignored) and after it.
#[test]
fn steps_copied_from_the_pristine_run_are_the_simulated_steps_bit_for_bit() {
    let mut config = EnvConfig::builtin("rlgc").unwrap();
    config.operating_points = vec!["pf1".into(), "pf2".into()];
    let mut warm = FidvrEnv::new(&config).unwrap();
    let mut cold = FidvrEnv::new(&config).unwrap();
    // Asks to shed at step 3 (before every fault here: refused, penalized) and from step
    // `from` on.
    let plan = |k: usize, j: usize, from: usize| {
        if (k == 3 || k >= from) && (k + j).is_multiple_of(5) {
            -0.8
        } else {
            1.0
        }
    };
    // `lead` integration steps of `step_simulation_only` first: the control steps then start
    // off the recorded ones.
    let run = |e: &mut FidvrEnv, sc: &FaultScenario, lead: usize, from: usize, copy: bool| {
        let first = e.reset(sc).unwrap();
        for _ in 0..lead {
            e.step_simulation_only().unwrap();
        }
        let mut out = vec![first];
        let mut steps = Vec::new();
        for k in 0.. {
            let act: Vec<f64> = (0..46).map(|j| plan(k, j, from)).collect();
            let st = if copy {
                e.step(&act)
            } else {
                e.step_observed(&act, |_| {})
            };
            let done = st.done;
            out.push(st.obs.clone());
            steps.push(st);
            if done {
                break;
            }
        }
        (out, steps, e.simulator().stats())
    };
    let bits = |v: &[Vec<f64>]| -> Vec<u64> { v.iter().flatten().map(|x| x.to_bits()).collect() };
    // (scenario, lead, first shedding step, copied steps expected), in order:
    // - bus 3 records pf1's first ten steps and its fault's step (1.0 s, nothing shed); run
    //   again it copies all eleven; shedding from the fault's step on, only the ten;
    // - the test fault at 0.5 s copies five and records its steps at 0.5, 0.6 and 0.7 s;
    //   run again it copies eight;
    // - the fault-free run copies ten and records the eleventh; bus 12 (fault at 1.0 s)
    //   copies ten but not the eleventh, which its fault changes;
    // - bus 3 three integration steps off the control steps copies nothing; a whole control
    //   step off, its step from 1.0 s is the recorded one and is copied;
    // - a fault of 0.45 s copies pf1's ten and records its steps at 1.0, 1.1 and 1.2 s; run
    //   again it copies them too, with the fault's factors in force (the next step is
    //   simulated on those factors);
    // - the test fault at bus 320 needs fresh pivots when it is applied, so its steps are
    //   not kept (copying them would give other bits): five copied each time;
    // - pf2's first episode starts off the control steps and records nothing, the next
    //   records the prefix, the third copies ten.
    let episodes = [
        ("train/pf1/bus3", 0, 11, 0),
        ("train/pf1/bus3", 0, 11, 11),
        ("train/pf1/bus3", 0, 10, 10),
        ("test/pf1/bus160", 0, 11, 5),
        ("test/pf1/bus160", 0, 11, 8),
        ("pf1/no-fault", 0, 11, 10),
        ("train/pf1/bus12", 0, 11, 10),
        ("train/pf1/bus3", 3, 11, 0),
        ("train/pf1/bus3", 24, 11, 1),
        ("long/pf1/bus3", 0, 13, 10),
        ("long/pf1/bus3", 0, 13, 13),
        ("test/pf1/bus320", 0, 11, 5),
        ("test/pf1/bus320", 0, 11, 5),
        ("train/pf2/bus12", 3, 11, 0),
        ("train/pf2/bus3", 0, 11, 0),
        ("train/pf2/bus23", 0, 11, 10),
    ];
    // `long/pf1/bus3`: bus 3 faulted from 1.0 s for 0.45 s.
    let scenario = |id: &str| match id.strip_prefix("long/") {
        Some(rest) => FaultScenario {
            id: id.to_string(),
            fault_duration_s: 0.45,
            ..FaultScenario::by_id(&format!("train/{rest}")).unwrap()
        },
        None => FaultScenario::by_id(id).unwrap(),
    };
    for (id, lead, from, want) in episodes {
        let sc = scenario(id);
        let before = warm.copied_steps();
        let (a_obs, a_steps, a_stats) = run(&mut warm, &sc, lead, from, true);
        assert_eq!(
            warm.copied_steps() - before,
            want,
            "{id} (lead {lead}): copied steps"
        );
        let (b_obs, b_steps, b_stats) = run(&mut cold, &sc, lead, from, false);
        assert!(bits(&a_obs) == bits(&b_obs), "{id}: observations");
        assert_eq!(a_steps.len(), b_steps.len(), "{id}: episode length");
        for (x, y) in a_steps.iter().zip(&b_steps) {
            assert_eq!(x.reward.to_bits(), y.reward.to_bits(), "{id}: reward");
            assert_eq!((x.done, &x.info), (y.done, &y.info), "{id}: step info");
        }
        assert_eq!(a_stats, b_stats, "{id}: simulator counters");
    }
    assert_eq!(cold.copied_steps(), 0);
}
