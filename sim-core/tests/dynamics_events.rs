//! Switching events and load models on the 300-bus case: what each must do, and that the
//! matrix is refactorized only when the topology changes.

mod common;

use common::*;
use sim_core::case::dyr::{read_dyr_file, DyrOptions};
use sim_core::dynamics::{DynamicOptions, Event, EventKind, Simulator, StaticLoadModel};

fn sim(options: DynamicOptions) -> (Simulator, sim_core::network::Network) {
    let case = case(IEEE300);
    let (net, pf) = solve(&case, true);
    let dyr = read_dyr_file(&data("ieee300/IEEE300_dyn_v2.dyr"), DyrOptions::default()).unwrap();
    let s = Simulator::new(
        &net,
        &pf,
        &dyr,
        DynamicOptions {
            relax_violated_limits: true,
            ..options
        },
    )
    .unwrap();
    (s, net)
}

fn vm(s: &Simulator, net: &sim_core::network::Network, bus: u32) -> f64 {
    s.voltages()[net.bus_index(bus).unwrap()].norm()
}

#[test]
fn shedding_load_is_a_right_hand_side_change() {
    let (mut s, net) = sim(DynamicOptions::default());
    let v_before = vm(&s, &net, 5);
    s.schedule(&[Event {
        t: 0.5,
        kind: EventKind::ScaleLoad {
            bus: 5,
            factor: 0.8,
        },
    }])
    .unwrap();
    s.run(1.0, |_| {}).unwrap();
    let st = s.stats();
    assert_eq!(st.factorizations, 1, "shedding must not refactorize");
    assert!(st.extra_network_iterations > 0);
    assert!(
        vm(&s, &net, 5) > v_before + 1e-3,
        "shedding 20 % at bus 5 raises its voltage"
    );
    // Restoring the load half a second later brings the system back to its initial
    // equilibrium (the independent value: the power-flow voltage), once the swing has died.
    let mut r = sim(DynamicOptions::default()).0;
    r.schedule(&[
        Event {
            t: 0.5,
            kind: EventKind::ScaleLoad {
                bus: 5,
                factor: 0.8,
            },
        },
        Event {
            t: 1.0,
            kind: EventKind::ScaleLoad {
                bus: 5,
                factor: 1.0,
            },
        },
    ])
    .unwrap();
    r.run(1.0, |_| {}).unwrap();
    let at_restore = vm(&r, &net, 5);
    assert!(at_restore > v_before + 1e-3, "shed for 0.5 s: {at_restore}");
    r.run(10.0, |_| {}).unwrap();
    let back = (vm(&r, &net, 5) - v_before).abs();
    println!("bus 5: {v_before:.6} pu before, {at_restore:.6} shed, {back:.1e} off 9 s after the restore");
    // Measured 3.1e-7 pu: what is left of the damped swing 9 s on.
    assert!(
        back < 1e-5,
        "bus 5 still {back} pu from its initial voltage"
    );
}

#[test]
fn tripping_a_generator_lowers_the_frequency() {
    let (mut s, _) = sim(DynamicOptions::default());
    s.schedule(&[Event {
        t: 0.5,
        kind: EventKind::TripGenerator {
            bus: 10010,
            id: "1".into(),
        },
    }])
    .unwrap();
    s.run(3.0, |_| {}).unwrap();
    assert_eq!(s.stats().factorizations, 2);
    let k = s.machine_index(10055, "1").unwrap();
    let (w, _) = s.machine_speed_angle(k);
    // Losing 1930 MW of 23000 MW: the system decelerates.
    assert!(w < 1.0 - 1e-4, "swing unit speed {w}");
}

#[test]
fn tripping_a_branch_changes_the_flows_and_can_be_checked() {
    let (mut s, net) = sim(DynamicOptions::default());
    let v0 = vm(&s, &net, 2);
    s.schedule(&[Event {
        t: 0.5,
        kind: EventKind::TripBranch {
            from: 2,
            to: 6,
            ckt: "1".into(),
        },
    }])
    .unwrap();
    s.run(1.0, |_| {}).unwrap();
    assert_eq!(s.stats().factorizations, 2);
    assert!((vm(&s, &net, 2) - v0).abs() > 1e-4);
    let err = s
        .schedule(&[Event {
            t: 2.0,
            kind: EventKind::TripBranch {
                from: 2,
                to: 3,
                ckt: "9".into(),
            },
        }])
        .unwrap_err();
    assert!(err.to_string().contains("no branch 2-3 ckt 9"), "{err}");
}

#[test]
fn zip_loads_start_in_equilibrium_and_ride_through_a_fault() {
    let zip = StaticLoadModel {
        p: [0.2, 0.3, 0.5],
        q: [0.5, 0.0, 0.5],
        breakpoint_pu: 0.7,
    };
    let (mut s, net) = sim(DynamicOptions {
        static_load: zip,
        ..Default::default()
    });
    assert!(s.init_mismatch() < 1e-8, "{}", s.init_mismatch());
    let (d, unit) = s.max_derivative();
    assert!(d < 1e-5, "{d} at {unit}");
    let v0 = vm(&s, &net, 23);
    s.run(0.5, |_| {}).unwrap();
    assert!((vm(&s, &net, 23) - v0).abs() < 1e-7);
    s.schedule(&Event::fault(3, 1.0, 0.1, 0.0, 1e-4)).unwrap();
    s.run(4.0, |_| {}).unwrap();
    assert!(vm(&s, &net, 23) > 0.9);
    assert!(s.stats().extra_network_iterations > 0);
    let bad = StaticLoadModel {
        p: [0.5, 0.6, 0.0],
        ..zip
    };
    let case = case(IEEE300);
    let (net, pf) = solve(&case, true);
    let dyr = read_dyr_file(&data("ieee300/IEEE300_dyn_v2.dyr"), DyrOptions::default()).unwrap();
    assert!(Simulator::new(
        &net,
        &pf,
        &dyr,
        DynamicOptions {
            static_load: bad,
            ..Default::default()
        }
    )
    .is_err());
}

#[test]
fn reset_reproduces_a_run_bit_for_bit() {
    let (mut s, _) = sim(DynamicOptions::default());
    let trace = |s: &mut Simulator| {
        s.schedule(&Event::fault(3, 1.0, 0.1, 0.0, 1e-4)).unwrap();
        let mut out = Vec::new();
        s.run(2.0, |s| {
            out.extend(s.voltages().iter().map(|v| v.re.to_bits()))
        })
        .unwrap();
        out
    };
    let a = trace(&mut s);
    s.reset().unwrap();
    let b = trace(&mut s);
    assert!(a == b, "a reset episode must repeat the same bits");
}

#[test]
fn bus_frequency_follows_the_machines() {
    let (mut s, _) = sim(DynamicOptions::default());
    s.track_bus_frequency(&[5, 10055]).unwrap();
    s.run(0.5, |_| {}).unwrap();
    assert!(
        (s.bus_frequency(0) - 1.0).abs() < 1e-9,
        "flat: {}",
        s.bus_frequency(0)
    );
    s.schedule(&[Event {
        t: 0.5,
        kind: EventKind::TripGenerator {
            bus: 10010,
            id: "1".into(),
        },
    }])
    .unwrap();
    s.run(3.0, |_| {}).unwrap();
    let k = s.machine_index(10055, "1").unwrap();
    let (w, _) = s.machine_speed_angle(k);
    let f = s.bus_frequency(1);
    assert!(f < 1.0 - 1e-4, "{f}");
    // The swing unit's terminal follows its rotor closely.
    assert!((f - w).abs() < 2e-4, "bus {f} vs rotor {w}");
    assert!(s.track_bus_frequency(&[424242]).is_err());
}

#[test]
fn an_unstable_integration_is_reported_not_a_panic() {
    // A 0.1 s step is far beyond the explicit scheme's stability limit for these models (T''do
    // of 0.03 s): the run must end in a Diverged error naming the time, not in NaNs or a panic.
    let (mut s, _) = sim(DynamicOptions {
        dt: 0.1,
        ..Default::default()
    });
    s.schedule(&Event::fault(3, 1.0, 0.1, 0.0, 1e-4)).unwrap();
    let err = s.run(10.0, |_| {}).unwrap_err();
    assert!(
        matches!(err, sim_core::dynamics::DynamicError::Diverged { .. }),
        "{err}"
    );
    assert!(
        err.to_string().starts_with("simulation diverged at t = "),
        "{err}"
    );
}

#[test]
fn the_initial_rate_of_change_of_frequency_after_a_trip_follows_the_swing_equation() {
    use sim_core::case::dyr::DynModel;
    let case = case(IEEE300);
    let (net, pf) = solve(&case, true);
    let dyr = read_dyr_file(&data("ieee300/IEEE300_dyn_v2.dyr"), DyrOptions::default()).unwrap();
    let mut s = Simulator::new(
        &net,
        &pf,
        &dyr,
        DynamicOptions {
            relax_violated_limits: true,
            ..Default::default()
        },
    )
    .unwrap();
    // Stored energy H S (MW s) of every machine but the tripped one, from the data.
    let trip = (10010u32, "1");
    let mut weights = Vec::new();
    let mut lost_mw = 0.0;
    for (k, name) in s
        .machine_names()
        .map(str::to_string)
        .collect::<Vec<_>>()
        .iter()
        .enumerate()
    {
        let (bus, id) = name.split_once('_').unwrap();
        let bus: u32 = bus.parse().unwrap();
        let g = net
            .gens
            .iter()
            .position(|g| net.buses[g.bus].number == bus && g.id.trim() == id)
            .unwrap();
        if (bus, id) == trip {
            lost_mw = pf.gen_p_pu[g] * net.sbase_mva;
            continue;
        }
        let h = dyr
            .records
            .iter()
            .find_map(|r| match &r.model {
                DynModel::Genrou(d) if r.bus == bus && r.id.trim() == id => Some(d.h),
                DynModel::Gencls(d) if r.bus == bus && r.id.trim() == id => Some(d.h),
                _ => None,
            })
            .unwrap();
        weights.push((k, h * net.gens[g].mbase_mva));
    }
    let total_hs: f64 = weights.iter().map(|w| w.1).sum();
    let coi = |s: &Simulator| {
        weights
            .iter()
            .map(|&(k, hs)| hs * s.machine_speed_angle(k).0)
            .sum::<f64>()
            / total_hs
    };
    s.schedule(&[Event {
        t: 0.5,
        kind: EventKind::TripGenerator {
            bus: trip.0,
            id: trip.1.into(),
        },
    }])
    .unwrap();
    // The loads are constant impedances in this simulation: each draws P0 (V / V0)^2.
    let v_pf = pf.voltages();
    let load_mw = |s: &Simulator| {
        net.loads
            .iter()
            .map(|l| {
                let v0 = v_pf[l.bus].norm();
                let g = (l.s_pu.re + l.i_pu.re * v0) / (v0 * v0) + l.y_pu.re;
                g * s.voltages()[l.bus].norm_sqr() * net.sbase_mva
            })
            .sum::<f64>()
    };
    s.run(0.5, |_| {}).unwrap();
    let (w0, p0) = (coi(&s), load_mw(&s));
    // The mean deficit over the window: the lost output less what the loads shed by the
    // voltage dip the trip causes (governors need seconds; the 50 ms window is before them).
    let (mut relief, mut samples) = (0.0, 0);
    s.run(0.55, |s| {
        relief += p0 - load_mw(s);
        samples += 1;
    })
    .unwrap();
    let relief = relief / samples as f64;
    let rocof = (coi(&s) - w0) / 0.05;
    // The swing equation summed over the remaining machines: 2 (sum H S) d w / dt = -deficit.
    let swing = -(lost_mw - relief) / (2.0 * total_hs);
    println!("lost {lost_mw:.1} MW, load relief {relief:.1} MW, sum H S {total_hs:.0} MW s: ROCOF {rocof:.5} pu/s, swing equation {swing:.5} pu/s");
    // Measured 5 % apart (-0.00444 against -0.00469 pu/s): the network losses also fall with
    // the dip, which this balance leaves out. 15 % still tells a wrong inertia, base or sign.
    assert!(rocof < 0.0);
    assert!(
        (rocof / swing - 1.0).abs() < 0.15,
        "ROCOF {rocof} against -(P lost - relief)/(2 sum H S) = {swing}"
    );
}

/// The bus voltages' bits.
fn voltages(s: &Simulator) -> Vec<(u64, u64)> {
    s.voltages()
        .iter()
        .map(|v| (v.re.to_bits(), v.im.to_bits()))
        .collect()
}

/// `n` integration steps.
fn steps(s: &mut Simulator, n: usize) {
    for _ in 0..n {
        s.step().unwrap();
    }
}

/// A pristine run (nothing applied since the reset) can be continued from another pristine
/// run's snapshot, bit for bit, as long as its own schedule leaves the way there alone; every
/// other case is refused and changes nothing.
#[test]
fn a_pristine_run_resumes_from_another_pristine_run() {
    let (mut s, _) = sim(DynamicOptions::default());
    let dt = DynamicOptions::default().dt;
    // The recording run: a fault at 1.0 s, a snapshot at 0.5 s (120 steps).
    s.reset().unwrap();
    s.schedule(&Event::fault(3, 1.0, 0.1, 0.0, 1e-4)).unwrap();
    steps(&mut s, 120);
    assert!(s.is_pristine());
    let at_half = s.snapshot();
    // What a run with another fault (bus 5 at 0.6 s) does from 0.5 s to 0.8 s when it steps
    // all the way itself.
    let other_fault = Event::fault(5, 0.6, 0.05, 0.0, 1e-4);
    s.reset().unwrap();
    s.schedule(&other_fault).unwrap();
    steps(&mut s, 120);
    let stats_there = s.stats();
    steps(&mut s, 72);
    let (stepped, stepped_stats) = (voltages(&s), s.stats());
    // The same run, resumed at 0.5 s from the recording.
    s.reset().unwrap();
    s.schedule(&other_fault).unwrap();
    steps(&mut s, 24);
    assert!(s.resume_pristine(&at_half));
    assert_eq!(s.time().to_bits(), (120.0 * dt).to_bits());
    assert_eq!(s.stats(), stats_there);
    steps(&mut s, 72);
    assert!(
        voltages(&s) == stepped,
        "resumed run differs from the stepped one"
    );
    assert_eq!(s.stats(), stepped_stats);
    // Refused: a fault of this run before 0.5 s (it would have cut the way there).
    s.reset().unwrap();
    s.schedule(&Event::fault(5, 0.3, 0.05, 0.0, 1e-4)).unwrap();
    let before = voltages(&s);
    assert!(!s.resume_pristine(&at_half));
    assert!(
        voltages(&s) == before && s.time() == 0.0,
        "a refusal changes nothing"
    );
    // Refused: this run had load shed.
    s.reset().unwrap();
    s.set_load_fraction(10, 0.9);
    assert!(!s.is_pristine() && !s.resume_pristine(&at_half));
    // Refused: this run is already past the snapshot's time.
    s.reset().unwrap();
    steps(&mut s, 130);
    assert!(!s.resume_pristine(&at_half));
    // Refused: a snapshot taken after an event was applied.
    s.reset().unwrap();
    s.schedule(&Event::fault(3, 0.2, 0.1, 0.0, 1e-4)).unwrap();
    steps(&mut s, 120);
    let disturbed = s.snapshot();
    assert!(!disturbed.is_pristine());
    s.reset().unwrap();
    assert!(!s.resume_pristine(&disturbed));
    // Refused: a run estimating the frequency at other buses (the estimates are states).
    s.track_bus_frequency(&[5]).unwrap();
    s.reset().unwrap();
    steps(&mut s, 120);
    let tracking_5 = s.snapshot();
    s.track_bus_frequency(&[10055]).unwrap();
    s.reset().unwrap();
    steps(&mut s, 24);
    assert!(!s.resume_pristine(&tracking_5));
    // Tracking started during a run: no longer pristine (its estimates started late).
    steps(&mut s, 10);
    s.track_bus_frequency(&[5]).unwrap();
    assert!(!s.is_pristine());
    s.track_bus_frequency(&[]).unwrap();
    // Refused: a snapshot after a partial step that ends on a pending event (off the grid).
    s.reset().unwrap();
    s.schedule(&Event::fault(3, 0.5 * dt, 0.1, 0.0, 1e-4))
        .unwrap();
    s.step().unwrap();
    let off_grid = s.snapshot();
    assert!(!off_grid.is_pristine());
    s.reset().unwrap();
    assert!(!s.resume_pristine(&off_grid));
}

/// A run with the same schedule and nothing else acting on it resumes from another such run's
/// snapshot across its events (the factors are refactored for the fault in force), bit for
/// bit; another schedule, shed load or a later start is refused and changes nothing.
#[test]
fn a_run_resumes_from_another_run_of_the_same_schedule() {
    let (mut s, _) = sim(DynamicOptions::default());
    let fault = Event::fault(3, 1.0, 0.1, 0.0, 1e-4);
    // The recording run, snapshots in the fault (1.05 s) and after its clearing (1.2 s).
    s.reset().unwrap();
    s.schedule(&fault).unwrap();
    steps(&mut s, 252);
    let in_fault = s.snapshot();
    steps(&mut s, 6);
    let still_in_fault = voltages(&s);
    steps(&mut s, 30);
    let after = s.snapshot();
    steps(&mut s, 48);
    let (stepped, stepped_stats) = (voltages(&s), s.stats());
    assert!(!after.is_pristine());
    // Resumed before the fault from the snapshot in it, then from the one after clearing.
    s.reset().unwrap();
    s.schedule(&fault).unwrap();
    steps(&mut s, 100);
    assert!(s.is_scheduled_only() && !s.resume_pristine(&in_fault));
    assert!(s.resume_scheduled(&in_fault).unwrap());
    // Stepping on in the fault uses the factors the resume refactored.
    steps(&mut s, 6);
    assert!(
        voltages(&s) == still_in_fault,
        "stepping on after a resume in the fault"
    );
    assert!(s.resume_scheduled(&after).unwrap());
    steps(&mut s, 48);
    assert!(
        voltages(&s) == stepped,
        "resumed run differs from the stepped one"
    );
    assert_eq!(s.stats(), stepped_stats);
    // Refused: another schedule (the fault elsewhere), shed load, a later start.
    let refused = |s: &mut Simulator, snap| {
        let (before, t) = (voltages(s), s.time());
        assert!(!s.resume_scheduled(snap).unwrap());
        assert!(
            voltages(s) == before && s.time() == t,
            "a refusal changes nothing"
        );
    };
    s.reset().unwrap();
    s.schedule(&Event::fault(5, 1.0, 0.1, 0.0, 1e-4)).unwrap();
    refused(&mut s, &after);
    s.reset().unwrap();
    s.schedule(&fault).unwrap();
    s.set_load_fraction(10, 0.9);
    refused(&mut s, &after);
    s.reset().unwrap();
    s.schedule(&fault).unwrap();
    steps(&mut s, 300);
    refused(&mut s, &after);
    // Refused: a snapshot of a run that shed, and one tracking other buses.
    s.reset().unwrap();
    s.schedule(&fault).unwrap();
    s.set_load_fraction(10, 0.9);
    steps(&mut s, 288);
    let shed = s.snapshot();
    s.reset().unwrap();
    s.schedule(&fault).unwrap();
    refused(&mut s, &shed);
    s.track_bus_frequency(&[5]).unwrap();
    s.reset().unwrap();
    s.schedule(&fault).unwrap();
    steps(&mut s, 288);
    let tracking_5 = s.snapshot();
    s.track_bus_frequency(&[]).unwrap();
    s.reset().unwrap();
    s.schedule(&fault).unwrap();
    refused(&mut s, &tracking_5);
}
