//! Setting up a simulation: loads split by the static load model, A/C motors taking over
//! loads, machines with their controls initialized to an equilibrium of the power flow.

use num_complex::Complex64 as C64;

use super::events::EventQueue;
use super::frequency::TrackedBuses;
use super::loads::{Loads, MotorUnit};
use super::machines::{Machine, Machines};
use super::network::{Iteration, NetworkMatrix, Solve};
use super::units::{Exciter, Governor, MachineModel};
use super::{ids_match, DynamicError, DynamicOptions, InitWarning, RunStats, Simulator};
use crate::case::dyr::{AcMotor as AcMotorData, DynamicData};
use crate::models::ac_motor::AcMotor;
use crate::network::{Network, YBus};
use crate::powerflow::PowerFlowSolution;
use crate::sparse_lu::{PartialSolve, SparseLu};

/// A single-phase A/C motor (motor D) that takes over one load of the network: the load's
/// power-flow `P` is the motor's initial demand; the motor draws `P tan(acos CompPF)` of
/// reactive power, and a constant admittance at the bus takes whatever differs from the
/// load's `Q` (the shunt compensation the reference simulator adds; zero for the composite
/// loads, which are built to match).
#[derive(Debug, Clone, PartialEq)]
pub struct MotorSpec {
    /// Index in `Case::loads` of the load the motor replaces.
    pub load: usize,
    /// Motor parameters.
    pub data: AcMotorData,
}

/// The ACMTBLU1 records of `dyr` as motors, each taking over the load of its bus and
/// identifier in `case` (for [`Simulator::with_motors`]).
///
/// # Errors
/// A record whose load is not in the case.
pub fn acmtblu1_motors(
    case: &crate::case::Case,
    dyr: &DynamicData,
) -> Result<Vec<MotorSpec>, DynamicError> {
    let mut out: Vec<MotorSpec> = Vec::new();
    for r in &dyr.records {
        let crate::case::dyr::DynModel::Acmtblu1(data) = &r.model else {
            continue;
        };
        let err = |message: String| DynamicError::Model {
            file: dyr.source.clone(),
            line: r.line,
            model: "ACMTBLU1".into(),
            bus: r.bus,
            id: r.id.clone(),
            message,
        };
        let load = case
            .loads
            .iter()
            .position(|l| l.bus == r.bus && ids_match(&l.id, &r.id))
            .ok_or_else(|| err("no load with this bus and identifier in the case".into()))?;
        if out.iter().any(|m| m.load == load) {
            return Err(err("a second motor for the same load".into()));
        }
        out.push(MotorSpec {
            load,
            data: data.clone(),
        });
    }
    Ok(out)
}

impl Simulator {
    /// Sets up a simulation of `net` from the solved power flow `pf` with the dynamic data
    /// `dyr`. Every model is initialized so that all derivatives vanish; the network solution
    /// with the initial states reproduces the power-flow voltages (see
    /// [`Simulator::init_mismatch`]).
    ///
    /// # Errors
    /// An unconverged power flow, or model data that cannot be used.
    pub fn new(
        net: &Network,
        pf: &PowerFlowSolution,
        dyr: &DynamicData,
        options: DynamicOptions,
    ) -> Result<Simulator, DynamicError> {
        Simulator::with_motors(net, pf, dyr, options, &[])
    }

    /// As [`Simulator::new`], with A/C motors taking over some of the loads (the composite
    /// loads of the FIDVR environment, or ACMTBLU1 records). Each motor's stall admittance
    /// joins the matrix; the difference between it and the motor's actual current is injected,
    /// so stalls, restarts, trips and shedding never refactorize.
    ///
    /// # Errors
    /// As [`Simulator::new`]; a motor whose load does not exist or whose data are unusable.
    pub fn with_motors(
        net: &Network,
        pf: &PowerFlowSolution,
        dyr: &DynamicData,
        options: DynamicOptions,
        motor_specs: &[MotorSpec],
    ) -> Result<Simulator, DynamicError> {
        if !pf.converged {
            return Err(DynamicError::PowerFlowNotConverged);
        }
        let n = net.n_buses();
        let sbase = net.sbase_mva;
        let f_hz = net.base_frequency_hz;
        let v0 = pf.voltages();
        let ybus = YBus::new(net);
        let mut extra = vec![C64::new(0.0, 0.0); n];
        let mut warnings = Vec::new();

        // Loads: the constant-power and constant-current parts of the power flow, at the solved
        // voltage, split by the static load model; the impedance part joins the matrix (the
        // constant-admittance part of the RAW load already is in the Y-bus).
        options
            .static_load
            .validate()
            .map_err(|m| DynamicError::Event { t: 0.0, message: m })?;
        let zip = options.static_load;
        let mut load_y = vec![C64::new(0.0, 0.0); n];
        let mut load_i = vec![C64::new(0.0, 0.0); n];
        let mut load_p = vec![C64::new(0.0, 0.0); n];
        let mut motors = Vec::with_capacity(motor_specs.len());
        for spec in motor_specs {
            let err = |message: String| DynamicError::Model {
                file: dyr.source.clone(),
                line: 0,
                model: "motor D".into(),
                bus: net
                    .loads
                    .iter()
                    .find(|l| l.case_index == spec.load)
                    .map_or(0, |l| net.buses[l.bus].number),
                id: String::new(),
                message,
            };
            let l = net
                .loads
                .iter()
                .find(|l| l.case_index == spec.load)
                .ok_or_else(|| err(format!("no in-service load {} in the case", spec.load)))?;
            let v = v0[l.bus].norm();
            let s = (l.s_pu + l.i_pu * v + l.y_pu * (v * v)) * sbase;
            let model = AcMotor::new(&spec.data, v).map_err(err)?;
            let mva = model.mva_base(s.re);
            if !(mva > 0.0) {
                return Err(err(format!(
                    "the motor load must draw power, got {} MW",
                    s.re
                )));
            }
            let q_motor = s.re * spec.data.comp_pf.acos().tan();
            let q_rest = s.im - q_motor;
            if q_rest.abs() > 1e-9 * mva.max(1.0) {
                extra[l.bus] += C64::new(0.0, -q_rest / sbase) / (v * v);
            }
            let ratio = mva / sbase;
            let y_stall = model.stall_admittance() * ratio;
            extra[l.bus] += y_stall;
            let state = model.initial_state(v);
            motors.push(MotorUnit {
                bus: l.bus,
                lags: model.lag_factors(options.dt),
                model,
                ratio,
                y_stall,
                state0: state.clone(),
                state,
                freq_phasor: v0[l.bus],
                freq: 1.0,
            });
        }
        for l in &net.loads {
            if motor_specs.iter().any(|m| m.load == l.case_index) {
                continue;
            }
            let vm = v0[l.bus].norm();
            let s = l.s_pu + l.i_pu * vm;
            let part = |k: usize| C64::new(s.re * zip.p[k], s.im * zip.q[k]);
            let y = part(0).conj() / (vm * vm);
            extra[l.bus] += y;
            load_y[l.bus] += y + l.y_pu.conj();
            load_i[l.bus] += part(1) / vm;
            load_p[l.bus] += part(2);
        }
        let rhs_loads: Vec<usize> = (0..n)
            .filter(|&i| load_i[i] != C64::new(0.0, 0.0) || load_p[i] != C64::new(0.0, 0.0))
            .collect();

        let model_err = |rec: &crate::case::dyr::DynRecord, message: String| DynamicError::Model {
            file: dyr.source.clone(),
            line: rec.line,
            model: rec.model.name().to_string(),
            bus: rec.bus,
            id: rec.id.clone(),
            message,
        };
        let mut machines = Vec::new();
        let mut x = Vec::new();
        for (k, g) in net.gens.iter().enumerate() {
            let number = net.buses[g.bus].number;
            let case_id = &g.id;
            let recs: Vec<&crate::case::dyr::DynRecord> = dyr
                .records
                .iter()
                .filter(|r| r.bus == number && ids_match(&r.id, case_id))
                .collect();
            let name = format!("{number}_{}", case_id.trim());
            let s_sys = C64::new(pf.gen_p_pu[k], pf.gen_q_pu[k]);
            let v = v0[g.bus];
            let ratio = g.mbase_mva / sbase;
            let i_mach = (s_sys / v).conj() / ratio;
            let gen_rec = recs.iter().find_map(|r| {
                MachineModel::from_record(r, g.zsource_pu, f_hz, options.genrou_form)
                    .map(|m| (r, m))
            });
            let Some((gen_rec, model)) = gen_rec else {
                // No machine model: keep the unit as a constant negative admittance.
                let y = -s_sys.conj() / v.norm_sqr();
                extra[g.bus] += y;
                warnings.push(InitWarning {
                    unit: name,
                    model: "none".into(),
                    parameter: String::new(),
                    message:
                        "no machine model in the DYR data: held as a constant (negative) admittance"
                            .into(),
                    violation: None,
                });
                continue;
            };
            // A second machine model for the same unit would be ignored (the first wins). A
            // repeat of the same record changes nothing (a shipped GridPACK file repeats some),
            // so it is only noted; a different one would silently change the results, so it is
            // refused, like a second exciter or governor.
            let is_machine = |r: &crate::case::dyr::DynRecord| {
                MachineModel::from_record(r, g.zsource_pu, f_hz, options.genrou_form).is_some()
            };
            for other in recs
                .iter()
                .filter(|r| r.line != gen_rec.line && is_machine(r))
            {
                if other.model != gen_rec.model {
                    return Err(model_err(
                        other,
                        format!(
                            "a second machine model for the same machine, other than the {} record of line {}",
                            gen_rec.model.name(),
                            gen_rec.line
                        ),
                    ));
                }
                warnings.push(InitWarning {
                    unit: name.clone(),
                    model: other.model.name().into(),
                    parameter: String::new(),
                    message: format!(
                        "line {}: a repeat of the machine record of line {}, ignored",
                        other.line, gen_rec.line
                    ),
                    violation: None,
                });
            }
            let mut model = model.map_err(|e| model_err(gen_rec, e))?;
            let x_gen = x.len();
            let (xs, efd0, pm0) = model.initialize(v, i_mach);
            x.extend_from_slice(&xs);
            let ifd0 = model.electrical(&xs, v).xadifd;
            let y_norton = ratio / model.z();
            extra[g.bus] += y_norton;

            let x_exc = x.len();
            let mut exciter = None;
            for r in &recs {
                let Some(e) = Exciter::from_record(r) else {
                    continue;
                };
                if !model.has_field() {
                    return Err(model_err(
                        r,
                        format!(
                            "an exciter needs a machine with a field, not {}",
                            gen_rec.model.name()
                        ),
                    ));
                }
                if exciter.is_some() {
                    return Err(model_err(r, "a second exciter for the same machine".into()));
                }
                let mut e = e.map_err(|m| model_err(r, m))?;
                let (xs, issue) = e.initialize(v.norm(), efd0, ifd0, options.relax_violated_limits);
                if let Some(issue) = issue {
                    warnings.push(InitWarning::from_issue(&name, issue));
                }
                x.extend_from_slice(&xs);
                exciter = Some(e);
            }
            let x_gov = x.len();
            let mut governor = None;
            for r in &recs {
                let Some(gv) = Governor::from_record(r) else {
                    continue;
                };
                if governor.is_some() {
                    return Err(model_err(
                        r,
                        "a second governor for the same machine".into(),
                    ));
                }
                let mut gv = gv.map_err(|m| model_err(r, m))?;
                let (xs, issue) = gv.initialize(pm0, options.relax_violated_limits);
                if let Some(issue) = issue {
                    warnings.push(InitWarning::from_issue(&name, issue));
                }
                x.extend_from_slice(&xs);
                governor = Some(gv);
            }
            machines.push(Machine {
                index: machines.len(),
                name,
                bus: g.bus,
                number,
                id: case_id.trim().to_string(),
                model,
                exciter,
                governor,
                x_gen,
                x_exc,
                x_gov,
                x_end: x.len(),
                y_norton,
                efd0,
                pm0,
                in_service: true,
            });
        }

        // Records that drive nothing here: load models (simulated by the FIDVR environment),
        // data kept without a model, and device models whose unit is not in service.
        for r in &dyr.records {
            let used = machines
                .iter()
                .any(|m: &Machine| m.number == r.bus && ids_match(&m.id, &r.id));
            let motor_here = || {
                motors
                    .iter()
                    .any(|m: &MotorUnit| net.buses[m.bus].number == r.bus)
            };
            if matches!(r.model, crate::case::dyr::DynModel::Acmtblu1(_)) && motor_here() {
                continue;
            }
            let (model, why) = match &r.model {
                crate::case::dyr::DynModel::Cmldblu2(_) | crate::case::dyr::DynModel::Acmtblu1(_) => {
                    (r.model.name(), "load models are not part of the plain dynamic simulation; their load is constant impedance")
                }
                crate::case::dyr::DynModel::Unmodelled { name, .. } => (name.as_str(), "this model is not simulated"),
                _ if !used => (r.model.name(), "no in-service machine with this bus and identifier"),
                _ => continue,
            };
            warnings.push(InitWarning {
                unit: format!("{}_{}", r.bus, r.id),
                model: model.to_string(),
                parameter: String::new(),
                message: format!("{}:{}: ignored: {why}", dyr.source, r.line),
                violation: None,
            });
        }

        let mut base_values = ybus.values().to_vec();
        for (i, y) in extra.iter().enumerate() {
            base_values[ybus.diag_pos()[i]] += *y;
        }
        let lu = SparseLu::new(n, ybus.col_ptr(), ybus.row_idx()).map_err(|e| {
            DynamicError::Network {
                t: 0.0,
                message: e.to_string(),
            }
        })?;
        let n_x = x.len();
        // Every bus can be shed at most once in the slot list.
        let n_slots_max = motors.len() + rhs_loads.len() + n;
        let base_source = std::sync::Arc::new(base_values.clone());
        let mut sim = Simulator {
            net: net.clone(),
            options,
            matrix: NetworkMatrix {
                values: base_values.clone(),
                base_values,
                ybus,
                lu,
                // Room for simultaneous faults and trips, so applying an event does not
                // allocate.
                faults: Vec::with_capacity(8),
                tripped_branches: Vec::with_capacity(8),
                zdiag: vec![C64::new(f64::NAN, 0.0); n],
                zdiag_base: vec![C64::new(f64::NAN, 0.0); n],
                zcol: vec![C64::new(0.0, 0.0); n],
                matrix_epoch: 0,
                epochs: 0,
                // Set by the first factorization.
                pivot_source: std::sync::Arc::default(),
                factors_pivoted: false,
                base_source,
            },
            machines: Machines {
                sources: vec![(C64::new(0.0, 0.0), C64::new(0.0, 0.0), 0.0); machines.len()],
                units: machines,
                fixed_limits: Vec::new(),
                moving_limits: Vec::new(),
            },
            loads: Loads {
                y: load_y,
                i: load_i,
                p: load_p,
                rhs_buses: rhs_loads,
                factor: vec![1.0; n],
                shed_buses: Vec::with_capacity(n),
                motors,
                breakpoint_pu: options.static_load.breakpoint_pu,
            },
            x_start: x.clone(),
            x,
            f0: vec![0.0; n_x],
            f1: vec![0.0; n_x],
            x1: vec![0.0; n_x],
            v_start: v0.clone(),
            v: v0.clone(),
            queue: EventQueue::default(),
            step: 0,
            offset: 0.0,
            stats: RunStats::default(),
            warnings,
            init_mismatch: 0.0,
            tracked: TrackedBuses::default(),
            iteration: Iteration {
                rhs: vec![C64::new(0.0, 0.0); n],
                rhs_base: vec![C64::new(0.0, 0.0); n],
                pattern_rows: Vec::with_capacity(n),
                inj_a: vec![C64::new(0.0, 0.0); n_slots_max],
                inj_b: vec![C64::new(0.0, 0.0); n_slots_max],
                slot_z: vec![C64::new(0.0, 0.0); n_slots_max],
                v_step: v0.clone(),
                v_prev: v0.clone(),
                h_prev: options.dt,
                history: false,
                injections_current: false,
                partial_solve: PartialSolve::new(n),
            },
            resolve_pending: false,
            // Construction solves from the power-flow voltages much as a reset does, but not
            // necessarily to the same bits: only a reset starts a run that can be resumed.
            scheduled_only: false,
        };
        sim.set_partial_pattern();
        sim.machines.collect_limits();
        sim.factor_initial()?;
        let x0 = std::mem::take(&mut sim.x);
        sim.solve_network(&x0, Solve::Full);
        // The driving points of the event-free matrix, kept for resets.
        sim.matrix.zdiag_base.copy_from_slice(&sim.matrix.zdiag);
        sim.x = x0;
        sim.init_mismatch = sim
            .v
            .iter()
            .zip(&v0)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, f64::max);
        Ok(sim)
    }
}
