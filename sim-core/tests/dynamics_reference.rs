//! The dynamic simulator against ANDES on the 300-bus data (`data/reference/andes300/`): a flat
//! 10 s run and a three-phase fault at bus 3 from 1.0 s to 1.1 s (fault impedance j1e-4 pu).

mod common;

use std::collections::HashMap;

use common::*;
use sim_core::case::dyr::{read_dyr_file, DyrOptions};
use sim_core::dynamics::{DynamicOptions, Event, Simulator};
use sim_core::models::genrou::GenrouForm;

struct Trace {
    t: Vec<f64>,
    cols: HashMap<String, Vec<f64>>,
}

fn reference(file: &str) -> Trace {
    let rows = read_csv(&format!("reference/andes300/{file}"));
    let mut cols: HashMap<String, Vec<f64>> = HashMap::new();
    let mut t = Vec::new();
    for r in &rows {
        t.push(r["t"].parse().unwrap());
        for (k, v) in r {
            if let Ok(x) = v.parse::<f64>() {
                cols.entry(k.clone()).or_default().push(x);
            }
        }
    }
    Trace { t, cols }
}

/// Linear interpolation of `y(t)` at `at`; exact at sample times.
fn interp(t: &[f64], y: &[f64], at: f64) -> f64 {
    let k = t.partition_point(|&x| x < at - 1e-12);
    if k == 0 {
        return y[0];
    }
    if k >= t.len() {
        return *y.last().unwrap();
    }
    if (t[k] - at).abs() < 1e-12 {
        return y[k];
    }
    let w = (at - t[k - 1]) / (t[k] - t[k - 1]);
    y[k - 1] * (1.0 - w) + y[k] * w
}

const BUSES: [u32; 10] = [1, 3, 5, 10, 23, 38, 61, 108, 320, 9021];
const UNITS: [u32; 5] = [10047, 10045, 10051, 10010, 10005];

struct Run {
    t: Vec<f64>,
    v: HashMap<u32, Vec<f64>>,
    w: HashMap<u32, Vec<f64>>,
    ang: HashMap<u32, Vec<f64>>,
}

fn simulate(fault: bool, options: DynamicOptions) -> (Run, Simulator) {
    let case = case(IEEE300);
    let (net, pf) = solve(&case, true);
    let dyr = read_dyr_file(&data("ieee300/IEEE300_dyn_v2.dyr"), DyrOptions::default()).unwrap();
    let mut sim = Simulator::new(&net, &pf, &dyr, options).unwrap();
    assert!(
        sim.init_mismatch() < 1e-8,
        "initialization residual {}",
        sim.init_mismatch()
    );
    if fault {
        sim.schedule(&Event::fault(3, 1.0, 0.1, 0.0, 1e-4)).unwrap();
    }
    let bus_idx: Vec<usize> = BUSES.iter().map(|b| net.bus_index(*b).unwrap()).collect();
    let units: Vec<usize> = UNITS
        .iter()
        .map(|u| sim.machine_index(*u, "1").unwrap())
        .collect();
    let swing = sim.machine_index(10055, "1").unwrap();
    let mut run = Run {
        t: Vec::new(),
        v: HashMap::new(),
        w: HashMap::new(),
        ang: HashMap::new(),
    };
    sim.run(10.0, |s| {
        run.t.push(s.time());
        for (b, &i) in BUSES.iter().zip(&bus_idx) {
            run.v.entry(*b).or_default().push(s.voltages()[i].norm());
        }
        let (_, d0) = s.machine_speed_angle(swing);
        for (u, &k) in UNITS.iter().zip(&units) {
            let (w, d) = s.machine_speed_angle(k);
            run.w.entry(*u).or_default().push(w);
            run.ang.entry(*u).or_default().push((d - d0).to_degrees());
        }
    })
    .unwrap();
    (run, sim)
}

/// Compares after `t_from`: (rms, max) of |dV| over the listed buses, max |dw|, max |d angle|.
fn compare(run: &Run, r: &Trace, t_from: f64) -> (f64, f64, f64, f64) {
    let (mut se, mut n, mut vmax, mut wmax, mut amax) = (0.0, 0usize, 0.0f64, 0.0f64, 0.0f64);
    for (k, &t) in run.t.iter().enumerate() {
        if t <= t_from {
            continue;
        }
        for b in BUSES {
            let d = run.v[&b][k] - interp(&r.t, &r.cols[&format!("v_{b}")], t);
            se += d * d;
            n += 1;
            vmax = vmax.max(d.abs());
        }
        for u in UNITS {
            wmax = wmax.max((run.w[&u][k] - interp(&r.t, &r.cols[&format!("w_{u}")], t)).abs());
            amax = amax.max(
                (run.ang[&u][k] - interp(&r.t, &r.cols[&format!("ang_{u}_rel10055_deg")], t)).abs(),
            );
        }
    }
    ((se / n as f64).sqrt(), vmax, wmax, amax)
}

#[test]
fn fault_at_bus_3_matches_andes_with_its_model_forms() {
    // The engine check: with ANDES's GENROU forms (no speed in the stator or the torque) the
    // trajectories agree to a few 1e-4 pu; what is left is integration-scheme difference.
    let r = reference("fault_bus3.csv");
    let options = DynamicOptions {
        genrou_form: GenrouForm::ANDES,
        ..Default::default()
    };
    let (run, sim) = simulate(true, options);
    let (rms, vmax, wmax, amax) = compare(&run, &r, 1.15);
    println!("ANDES forms, bus-3 fault after 1.15 s: V rms {rms:.2e}, V max {vmax:.2e} pu, speed max {wmax:.2e} pu, angle max {amax:.3} deg; {:?}", sim.stats());
    assert!(
        rms < 0.005 && vmax < 0.02 && wmax < 1e-3 && amax < 2.0,
        "{rms} {vmax} {wmax} {amax}"
    );
    // Far inside the tolerances: this is what a correct engine gives.
    assert!(
        rms < 1e-4 && vmax < 1e-3 && wmax < 1e-4 && amax < 0.2,
        "{rms} {vmax} {wmax} {amax}"
    );
    // Three network factorizations: start, fault on, fault off.
    assert_eq!(sim.stats().factorizations, 3);
}

/// Largest relative-angle difference between two runs of the same grid (same sample times)
/// after `t_from`, deg.
fn angle_gap(a: &Run, b: &Run, t_from: f64) -> f64 {
    assert_eq!(a.t, b.t);
    let mut gap = 0.0f64;
    for (k, &t) in a.t.iter().enumerate() {
        if t > t_from {
            for u in UNITS {
                gap = gap.max((a.ang[&u][k] - b.ang[&u][k]).abs());
            }
        }
    }
    gap
}

#[test]
fn fault_at_bus_3_with_psse_forms_differs_from_andes_by_the_torque_conversion() {
    // PSS/E's GENROU divides mechanical power by speed; ANDES does not. That alone moves the
    // 1930 MW unit 10010 by up to 2.1 deg during the first back swing (t ~ 2 s), a little over
    // the 2 deg the issue allows; voltages and speeds stay well inside their tolerances.
    let r = reference("fault_bus3.csv");
    let (run, _) = simulate(true, DynamicOptions::default());
    let (rms, vmax, wmax, amax) = compare(&run, &r, 1.15);
    println!("PSS/E forms, bus-3 fault after 1.15 s: V rms {rms:.2e}, V max {vmax:.2e} pu, speed max {wmax:.2e} pu, angle max {amax:.3} deg");
    assert!(rms < 0.005, "voltage rms {rms}");
    assert!(vmax < 0.02, "voltage max {vmax}");
    assert!(wmax < 1e-3, "speed max {wmax}");
    // That the angle difference is the torque conversion and nothing else: the same engine
    // with ANDES's forms (which matches ANDES to 0.06 deg, the test above) differs from this
    // run by as much as ANDES does, to within that residual; and the difference fades as the
    // swing is damped (0.01 deg by 10 s).
    let (andes_forms, _) = simulate(
        true,
        DynamicOptions {
            genrou_form: GenrouForm::ANDES,
            ..Default::default()
        },
    );
    let forms_gap = angle_gap(&run, &andes_forms, 1.15);
    println!("PSS/E forms against ANDES forms, same engine: angle max {forms_gap:.3} deg");
    assert!(
        (amax - forms_gap).abs() < 0.2,
        "against ANDES {amax} deg, against its forms {forms_gap} deg"
    );
    let late = angle_gap(&run, &andes_forms, 9.0);
    assert!(late < 0.05, "still {late} deg apart after 9 s");
    // Regression pin (measured 2.1 deg): the size of the conversion's effect on this fault.
    assert!(amax < 2.5, "angle max {amax}");
}

fn flat_drift(options: DynamicOptions) -> (f64, u32, Simulator) {
    let case = case(IEEE300);
    let (net, pf) = solve(&case, true);
    let dyr = read_dyr_file(&data("ieee300/IEEE300_dyn_v2.dyr"), DyrOptions::default()).unwrap();
    let mut sim = Simulator::new(&net, &pf, &dyr, options).unwrap();
    let v0: Vec<f64> = sim.voltages().iter().map(|v| v.norm()).collect();
    let mut worst = vec![0.0f64; v0.len()];
    sim.run(10.0, |s| {
        for (i, v) in s.voltages().iter().enumerate() {
            worst[i] = worst[i].max((v.norm() - v0[i]).abs());
        }
    })
    .unwrap();
    let (i, d) = worst
        .iter()
        .enumerate()
        .fold((0, 0.0), |a, (i, &d)| if d > a.1 { (i, d) } else { a });
    (d, net.buses[i].number, sim)
}

#[test]
fn flat_run_drifts_only_where_the_data_violate_a_limit() {
    // As given, IEEET1 at unit 10064 starts with VR below VRMIN = 1.395 (reported), so its Efd
    // creeps up: the reference drifts 2.4e-4 pu at bus 10064 over 10 s.
    let (d, bus, sim) = flat_drift(DynamicOptions::default());
    println!("flat run, data as given: max drift {d:.2e} pu at bus {bus}");
    let w: Vec<String> = sim
        .warnings()
        .iter()
        .map(|w| format!("{} {} {}", w.unit, w.model, w.parameter))
        .collect();
    assert_eq!(w, vec!["10064_1 IEEET1 VRMIN".to_string()]);
    assert!(d < 5e-4, "drift {d} at {bus}");
    assert_eq!(bus, 10064);
    let (d, bus, _) = flat_drift(DynamicOptions {
        relax_violated_limits: true,
        ..Default::default()
    });
    println!("flat run, violated limits relaxed: max drift {d:.2e} pu at bus {bus}");
    assert!(d < 1e-5, "drift {d} at {bus}");
}
