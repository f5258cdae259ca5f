//! Time-domain simulation: machines with exciters and governors on the network, faults and
//! switching events, a fixed-step partitioned integrator.
//!
//! # Scheme
//! Partitioned and explicit, like PSS/E and GridPACK: device states are integrated by Heun's
//! method (modified Euler, second order), and at every stage the network `Y V = I` is solved
//! with one sparse LU that changes only at events. Every generator model here is a voltage
//! behind a constant impedance (GENROU with `X''q = X''d`, GENCLS), so its admittance sits in
//! the matrix and its internal voltage enters the right-hand side as a Norton current: with
//! constant-impedance loads the network is linear in the states and each stage needs exactly
//! one forward/back substitution. A/C motors, load scaling and constant-current/power loads
//! enter the right-hand side as injections and are iterated, so they never refactorize. Events
//! fall on step boundaries (an event between grid points ends a partial step there); after an
//! event the network is re-solved with the states frozen. ARCHITECTURE.md records why this
//! scheme was chosen over an implicit simultaneous one.

use num_complex::Complex64 as C64;
use serde::Serialize;

mod snapshot;
mod units;

pub use snapshot::SimSnapshot;

use crate::case::dyr::{AcMotor as AcMotorData, DynamicData};
use crate::models::ac_motor::{AcMotor, AcMotorState, LagFactors};
use crate::models::genrou::{Electrical, GenrouForm};
use crate::network::{BranchKind, Network, YBus};
use crate::powerflow::PowerFlowSolution;
use crate::sparse_lu::{PartialSolve, SparseLu};
use units::{Exciter, Governor, MachineModel};

/// Most right-hand-side iterations of one network solution. Near voltage collapse a running
/// motor on the steep part of its curve can keep the iteration from converging at all; past
/// this many iterations the last iterate is used and the solution is counted as unconverged
/// (`RunStats::unconverged_network_solutions`).
const MAX_NETWORK_ITERATIONS: usize = 20;

/// Iterations without progress (the error not falling by a tenth) before giving up on a
/// network solution.
const MAX_STALLED_ITERATIONS: usize = 4;

/// Time constant of the bus-frequency measurement filter, s.
pub const BUS_FREQUENCY_FILTER_S: f64 = 0.02;

/// Simulation settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicOptions {
    /// Integration step, s (events between grid points get a partial step).
    pub dt: f64,
    /// Move exciter and governor limits that the initial condition violates to the initial
    /// value (default: keep the data as given and report the violation; the FIDVR environment
    /// relaxes them unless its config says otherwise).
    pub relax_violated_limits: bool,
    /// GENROU model forms.
    pub genrou_form: GenrouForm,
    /// Convergence of the right-hand-side iteration (motors, ZIP loads, shed impedance
    /// loads): the largest voltage error the last injections still cause at their own bus, pu
    /// (default 1e-6).
    pub network_tolerance: f64,
    /// How the static loads of the power flow behave in the simulation.
    pub static_load: StaticLoadModel,
}

/// The voltage dependence of static loads in the simulation: fractions of the power-flow load
/// (its constant-power and constant-current parts at the solved voltage) that act as constant
/// impedance, constant current and constant power. The constant-admittance part of a RAW load
/// always stays an impedance. Constant impedance (the default, as in the reference simulator)
/// lives in the network matrix; the other parts are injections iterated with the network
/// solution, and below `breakpoint_pu` they turn into impedances (PSS/E's PQBRAK idea), so a
/// fault cannot make the iteration run away.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StaticLoadModel {
    /// Active power fractions `[Z, I, P]`, summing to 1.
    pub p: [f64; 3],
    /// Reactive power fractions `[Z, I, P]`, summing to 1.
    pub q: [f64; 3],
    /// Below this voltage, pu, constant-current and constant-power parts behave as impedances.
    pub breakpoint_pu: f64,
}

impl StaticLoadModel {
    /// All constant impedance.
    pub const CONSTANT_IMPEDANCE: StaticLoadModel = StaticLoadModel {
        p: [1.0, 0.0, 0.0],
        q: [1.0, 0.0, 0.0],
        breakpoint_pu: 0.7,
    };

    fn validate(&self) -> Result<(), String> {
        for (name, f) in [("p", self.p), ("q", self.q)] {
            if f.iter().any(|x| !(0.0..=1.0).contains(x))
                || (f.iter().sum::<f64>() - 1.0).abs() > 1e-9
            {
                return Err(format!(
                    "static load {name} fractions must be in [0, 1] and sum to 1, got {f:?}"
                ));
            }
        }
        if !(self.breakpoint_pu > 0.0 && self.breakpoint_pu <= 1.0) {
            return Err(format!(
                "the static load breakpoint must be in (0, 1] pu, got {}",
                self.breakpoint_pu
            ));
        }
        Ok(())
    }
}

impl Default for DynamicOptions {
    fn default() -> Self {
        DynamicOptions {
            dt: 1.0 / 240.0,
            relax_violated_limits: false,
            genrou_form: GenrouForm::PSSE,
            network_tolerance: 1e-6,
            static_load: StaticLoadModel::CONSTANT_IMPEDANCE,
        }
    }
}

/// What an event does.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// Apply a three-phase fault with impedance `r + jx` (pu, system base) at a bus.
    FaultOn {
        /// Bus number.
        bus: u32,
        /// Fault resistance, pu.
        r: f64,
        /// Fault reactance, pu.
        x: f64,
    },
    /// Clear the fault at a bus.
    FaultOff {
        /// Bus number.
        bus: u32,
    },
    /// Open a branch (line or two-winding transformer) between two buses.
    TripBranch {
        /// From bus.
        from: u32,
        /// To bus.
        to: u32,
        /// Circuit identifier.
        ckt: String,
    },
    /// Disconnect a generator.
    TripGenerator {
        /// Bus number.
        bus: u32,
        /// Machine identifier.
        id: String,
    },
    /// Multiply the load at a bus by a factor of its initial value (0.8 sheds 20 %).
    ScaleLoad {
        /// Bus number.
        bus: u32,
        /// New fraction of the initial load.
        factor: f64,
    },
}

/// An event at a time.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Event {
    /// Time, s.
    pub t: f64,
    /// What happens.
    pub kind: EventKind,
}

impl Event {
    /// A fault at `bus` from `start` for `duration` seconds: the on and off events.
    pub fn fault(bus: u32, start: f64, duration: f64, r: f64, x: f64) -> [Event; 2] {
        [
            Event {
                t: start,
                kind: EventKind::FaultOn { bus, r, x },
            },
            Event {
                t: start + duration,
                kind: EventKind::FaultOff { bus },
            },
        ]
    }
}

/// Why a simulation could not be set up or continued.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DynamicError {
    /// The power flow handed over did not converge.
    #[error("the power flow did not converge; dynamics need a solved operating point")]
    PowerFlowNotConverged,
    /// A model's data are unusable.
    #[error("{file}:{line}: {model} at bus {bus} '{id}': {message}")]
    Model {
        /// DYR file.
        file: String,
        /// Line.
        line: usize,
        /// Model name.
        model: String,
        /// Bus.
        bus: u32,
        /// Identifier.
        id: String,
        /// Problem.
        message: String,
    },
    /// An event refers to something absent or does not fall on a step.
    #[error("event at t = {t} s: {message}")]
    Event {
        /// Time.
        t: f64,
        /// Problem.
        message: String,
    },
    /// The network matrix could not be factorized.
    #[error("network matrix at t = {t} s: {message}")]
    Network {
        /// Time.
        t: f64,
        /// Problem.
        message: String,
    },
    /// The simulation diverged (a state or voltage became non-finite or unbounded).
    #[error("simulation diverged at t = {t:.4} s ({what})")]
    Diverged {
        /// Time.
        t: f64,
        /// Where.
        what: String,
    },
}

/// A warning raised at initialization: a limit violated by the initial condition, a unit
/// without a model.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InitWarning {
    /// The unit, `<bus>_<id>`.
    pub unit: String,
    /// Model.
    pub model: String,
    /// Parameter.
    pub parameter: String,
    /// Text.
    pub message: String,
    /// For a limit the initial condition violates: the initial value, the limit as given,
    /// and whether it was moved to the initial value.
    pub violation: Option<LimitViolation>,
}

/// A controller limit that the initial condition violates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LimitViolation {
    /// Initial value of the limited signal.
    pub initial: f64,
    /// The limit in the data.
    pub given: f64,
    /// Moved to the initial value ([`DynamicOptions::relax_violated_limits`]).
    pub relaxed: bool,
}

impl InitWarning {
    fn from_issue(unit: &str, issue: crate::models::InitIssue) -> InitWarning {
        InitWarning {
            unit: unit.to_string(),
            model: issue.model.into(),
            parameter: issue.parameter.into(),
            message: issue.message,
            violation: Some(LimitViolation {
                initial: issue.initial,
                given: issue.given,
                relaxed: issue.relaxed,
            }),
        }
    }
}

#[derive(Debug, Clone)]
struct Machine {
    /// Position in `Simulator::machines`.
    index: usize,
    name: String,
    bus: usize,
    number: u32,
    id: String,
    model: MachineModel,
    exciter: Option<Exciter>,
    governor: Option<Governor>,
    /// Offsets of the machine, exciter and governor states in the state vector.
    x_gen: usize,
    x_exc: usize,
    x_gov: usize,
    /// One past the machine's last state (its states are `x_gen..x_end`).
    x_end: usize,
    /// Norton admittance, system base.
    y_norton: C64,
    efd0: f64,
    pm0: f64,
    in_service: bool,
}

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

#[derive(Debug, Clone)]
struct MotorUnit {
    bus: usize,
    model: AcMotor,
    /// Motor base over system base.
    ratio: f64,
    /// Stall admittance on the system base: the part that lives in the matrix.
    y_stall: C64,
    state: AcMotorState,
    state0: AcMotorState,
    /// Lag factors for a full step.
    lags: LagFactors,
    /// Bus-frequency estimate: the bus voltage at the last step and the filtered frequency, pu.
    freq_phasor: C64,
    freq: f64,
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

/// Counters reported after a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RunStats {
    /// Integration steps.
    pub steps: usize,
    /// Network solves (forward/back substitutions).
    pub network_solves: usize,
    /// Numeric factorizations of the network matrix (the first one included).
    pub factorizations: usize,
    /// Right-hand-side iterations beyond the first solve (load scaling, motors).
    pub extra_network_iterations: usize,
    /// Network solutions whose iteration did not reach the tolerance in the allowed number
    /// of iterations (the last iterate is used).
    pub unconverged_network_solutions: usize,
}

/// A prepared dynamic simulation.
#[derive(Debug)]
pub struct Simulator {
    net: Network,
    options: DynamicOptions,
    ybus: YBus,
    /// Matrix values without events (Y-bus, loads as impedances, machine admittances).
    base_values: Vec<C64>,
    values: Vec<C64>,
    lu: SparseLu<C64>,
    machines: Vec<Machine>,
    /// Limited control states with constant limits (state index, lower, upper), and the
    /// machines whose exciter limits move with the operating point.
    fixed_limits: Vec<(usize, f64, f64)>,
    moving_limits: Vec<usize>,
    /// Per bus: the load admittance placed in the matrix, and the load factor now in force.
    load_y: Vec<C64>,
    /// Per bus: constant-current load (S at 1 pu) and constant-power load, pu.
    load_i: Vec<C64>,
    load_p: Vec<C64>,
    /// Buses with constant-current or constant-power load.
    rhs_loads: Vec<usize>,
    load_factor: Vec<f64>,
    faults: Vec<(usize, C64)>,
    tripped_branches: Vec<usize>,
    x: Vec<f64>,
    x_start: Vec<f64>,
    /// The power-flow voltages: the first guess of every episode's first network iteration.
    v_start: Vec<C64>,
    f0: Vec<f64>,
    f1: Vec<f64>,
    x1: Vec<f64>,
    v: Vec<C64>,
    rhs: Vec<C64>,
    events: Vec<Event>,
    next_event: usize,
    step: usize,
    stats: RunStats,
    warnings: Vec<InitWarning>,
    init_mismatch: f64,
    /// Bus-frequency estimates: tracked bus indices, their voltages at the last step, filtered
    /// frequency (pu).
    freq_buses: Vec<usize>,
    freq_phasor: Vec<C64>,
    freq: Vec<f64>,
    /// Per machine: internal source voltage, rotation and saturation factor for the states of the last network
    /// solve (every derivative evaluation follows a network solve at the same states).
    sources: Vec<(C64, C64, f64)>,
    motors: Vec<MotorUnit>,
    /// Buses whose static load is partly shed (their impedance share goes back through the
    /// right-hand side).
    shed_buses: Vec<usize>,
    /// Generator Norton currents of the present solve (zero but at machine buses).
    rhs_base: Vec<C64>,
    /// The rows of the partial pattern, sorted (see [`Simulator::set_partial_pattern`]).
    pattern_rows: Vec<usize>,
    /// Injection buffers of the iteration (one entry per voltage-dependent slot) and the
    /// driving-point impedances of the slots' buses.
    inj_a: Vec<C64>,
    inj_b: Vec<C64>,
    slot_z: Vec<C64>,
    /// `|Z_ii|` per bus for the present factors (NaN: not computed), its values for the
    /// event-free matrix, and a scratch column.
    zdiag: Vec<C64>,
    zdiag_base: Vec<C64>,
    zcol: Vec<C64>,
    /// Voltages at the injection buses at the start of the present step and of the previous
    /// one, and the previous step's length: the first guess of the network iteration is
    /// extrapolated from them.
    v_step: Vec<C64>,
    v_prev: Vec<C64>,
    h_prev: f64,
    history: bool,
    /// Time past the last step-grid point, s: non-zero only after a partial step that ended on
    /// an event between grid points.
    offset: f64,
    /// The load fractions changed since the last network solution.
    resolve_pending: bool,
    /// `inj_a` holds the injections at the voltages in `v` (the last iteration converged or
    /// was taken as it is).
    injections_current: bool,
    /// Names the factors in force: a fresh value at every factorization (from `epochs`), so
    /// a snapshot restore knows whether it must refactor.
    matrix_epoch: u64,
    epochs: u64,
    /// The workspace of the network iteration's partial solves, completed at its end.
    partial_solve: PartialSolve<C64>,
}

/// What a network solution is for.
#[derive(Debug, Clone, Copy)]
enum Solve<'a> {
    /// A complete solution (start, events, resets).
    Full,
    /// The intermediate stage of a step: only what the derivatives read, with the rotor
    /// rotations turned from those of the last solution's states `x0`.
    Intermediate { x0: &'a [f64] },
    /// The end of a step, right after its intermediate stage: complete, and the iteration
    /// starts from the intermediate stage's injections.
    EndOfStep,
}

fn ids_match(a: &str, b: &str) -> bool {
    a.trim().eq_ignore_ascii_case(b.trim())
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
        let mut sim = Simulator {
            net: net.clone(),
            options,
            values: base_values.clone(),
            base_values,
            ybus,
            lu,
            machines,
            fixed_limits: Vec::new(),
            moving_limits: Vec::new(),
            load_y,
            load_i,
            load_p,
            rhs_loads,
            load_factor: vec![1.0; n],
            // Room for simultaneous faults and trips, so applying an event does not allocate.
            faults: Vec::with_capacity(8),
            tripped_branches: Vec::with_capacity(8),
            x_start: x.clone(),
            x,
            f0: vec![0.0; n_x],
            f1: vec![0.0; n_x],
            x1: vec![0.0; n_x],
            v_start: v0.clone(),
            v: v0.clone(),
            rhs: vec![C64::new(0.0, 0.0); n],
            events: Vec::new(),
            next_event: 0,
            step: 0,
            stats: RunStats::default(),
            warnings,
            init_mismatch: 0.0,
            freq_buses: Vec::new(),
            freq_phasor: Vec::new(),
            freq: Vec::new(),
            sources: Vec::new(),
            shed_buses: Vec::with_capacity(n),
            rhs_base: vec![C64::new(0.0, 0.0); n],
            pattern_rows: Vec::with_capacity(n),
            inj_a: vec![C64::new(0.0, 0.0); n_slots_max],
            inj_b: vec![C64::new(0.0, 0.0); n_slots_max],
            slot_z: vec![C64::new(0.0, 0.0); n_slots_max],
            zdiag: vec![C64::new(f64::NAN, 0.0); n],
            zdiag_base: vec![C64::new(f64::NAN, 0.0); n],
            zcol: vec![C64::new(0.0, 0.0); n],
            v_step: v0.clone(),
            v_prev: v0.clone(),
            h_prev: options.dt,
            history: false,
            motors,
            offset: 0.0,
            resolve_pending: false,
            injections_current: false,
            matrix_epoch: 0,
            epochs: 0,
            partial_solve: PartialSolve::new(n),
        };
        sim.sources = vec![(C64::new(0.0, 0.0), C64::new(0.0, 0.0), 0.0); sim.machines.len()];
        sim.set_partial_pattern();
        sim.collect_limits();
        sim.factor_initial()?;
        let x0 = std::mem::take(&mut sim.x);
        sim.solve_network(&x0, Solve::Full);
        // The driving points of the event-free matrix, kept for resets.
        sim.zdiag_base.copy_from_slice(&sim.zdiag);
        sim.x = x0;
        sim.init_mismatch = sim
            .v
            .iter()
            .zip(&v0)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, f64::max);
        Ok(sim)
    }

    /// Largest difference between the power-flow voltages and the network solution with the
    /// initial states, pu: the initialization residual.
    pub fn init_mismatch(&self) -> f64 {
        self.init_mismatch
    }

    /// The largest state derivative at the current states, with the unit it belongs to: at
    /// initialization every derivative should vanish, so this names any model whose
    /// initialization is off.
    pub fn max_derivative(&self) -> (f64, String) {
        let mut dx = vec![0.0; self.x.len()];
        self.derivatives(&self.x, &mut dx);
        let (k, d) =
            dx.iter().enumerate().fold(
                (0, 0.0f64),
                |a, (k, d)| if d.abs() > a.1 { (k, d.abs()) } else { a },
            );
        let unit = self
            .machines
            .iter()
            .rev()
            .find(|m| m.x_gen <= k)
            .map_or_else(String::new, |m| {
                let (part, start) = if k >= m.x_gov {
                    ("governor", m.x_gov)
                } else if k >= m.x_exc {
                    ("exciter", m.x_exc)
                } else {
                    ("machine", m.x_gen)
                };
                format!("{} {part} state {}", m.name, k - start)
            });
        (d, unit)
    }

    /// Initialization warnings.
    pub fn warnings(&self) -> &[InitWarning] {
        &self.warnings
    }

    /// The network.
    pub fn network(&self) -> &Network {
        &self.net
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.step as f64 * self.options.dt + self.offset
    }

    /// Counters.
    pub fn stats(&self) -> RunStats {
        self.stats
    }

    /// Bus voltages at the current time (network bus order), pu.
    pub fn voltages(&self) -> &[C64] {
        &self.v
    }

    /// Machine names `<bus>_<id>`, in machine order.
    pub fn machine_names(&self) -> impl Iterator<Item = &str> {
        self.machines.iter().map(|m| m.name.as_str())
    }

    /// Number of machines with a dynamic model.
    pub fn n_machines(&self) -> usize {
        self.machines.len()
    }

    /// Index of the machine at bus number `bus` with identifier `id`.
    pub fn machine_index(&self, bus: u32, id: &str) -> Option<usize> {
        self.machines
            .iter()
            .position(|m| m.number == bus && ids_match(&m.id, id))
    }

    /// Speed (pu, 1 = synchronous) and rotor angle (rad) of machine `k`.
    pub fn machine_speed_angle(&self, k: usize) -> (f64, f64) {
        let m = &self.machines[k];
        let (dw, delta) = m.model.speed_angle(&self.x[m.x_gen..]);
        (1.0 + dw, delta)
    }

    /// Field voltage and mechanical power (machine base) of machine `k` now.
    pub fn machine_efd_pm(&self, k: usize) -> (f64, f64) {
        let m = &self.machines[k];
        let (efd, pm, _) = self.controls(m, &self.x);
        (efd, pm)
    }

    /// Field voltage, mechanical power and electrical quantities of a machine at states `x`.
    #[inline(always)]
    fn controls(&self, m: &Machine, x: &[f64]) -> (f64, f64, Electrical) {
        let v = self.v[m.bus];
        let xg = &x[m.x_gen..m.x_gen + m.model.n_states()];
        let (e, rot, sat) = self.sources[m.index];
        let el = m.model.electrical_with(xg, v, e, rot, sat);
        let (dw, _) = m.model.speed_angle(xg);
        let efd = match &m.exciter {
            Some(e) => e.efd(&x[m.x_exc..m.x_gov], v.norm_sqr().sqrt(), el.xadifd),
            None => m.efd0,
        };
        let pm = match &m.governor {
            Some(g) => g.pm(&x[m.x_gov..m.x_gov + g.n_states()], dw),
            None => m.pm0,
        };
        (efd, pm, el)
    }

    /// Schedules events at any time from now on (one between grid points gets a partial step
    /// that ends on it).
    ///
    /// # Errors
    /// An event before the current time, at a non-finite time, or naming something absent.
    pub fn schedule(&mut self, events: &[Event]) -> Result<(), DynamicError> {
        for e in events {
            if !(e.t.is_finite() && e.t >= self.time() - 1e-12) {
                return Err(DynamicError::Event {
                    t: e.t,
                    message: format!("events must come at or after t = {}", self.time()),
                });
            }
            self.check_event(e)?;
            self.events.push(e.clone());
        }
        self.events[self.next_event..].sort_by(|a, b| a.t.total_cmp(&b.t));
        Ok(())
    }

    fn check_event(&self, e: &Event) -> Result<(), DynamicError> {
        let err = |m: String| DynamicError::Event { t: e.t, message: m };
        match &e.kind {
            EventKind::FaultOn { bus, r, x } => {
                self.net
                    .bus_index(*bus)
                    .ok_or_else(|| err(format!("bus {bus} is not in the network")))?;
                if r * r + x * x == 0.0 {
                    return Err(err(
                        "a fault needs a non-zero impedance (use e.g. x = 1e-6)".into(),
                    ));
                }
            }
            EventKind::FaultOff { bus } | EventKind::ScaleLoad { bus, .. } => {
                self.net
                    .bus_index(*bus)
                    .ok_or_else(|| err(format!("bus {bus} is not in the network")))?;
            }
            EventKind::TripBranch { from, to, ckt } => {
                self.find_branch(*from, *to, ckt)
                    .ok_or_else(|| err(format!("no branch {from}-{to} ckt {ckt}")))?;
            }
            EventKind::TripGenerator { bus, id } => {
                self.machine_index(*bus, id)
                    .ok_or_else(|| err(format!("no machine {bus} '{id}' with a dynamic model")))?;
            }
        }
        Ok(())
    }

    fn find_branch(&self, from: u32, to: u32, ckt: &str) -> Option<usize> {
        let (f, t) = (self.net.bus_index(from)?, self.net.bus_index(to)?);
        self.net.branches.iter().position(|b| {
            ((b.from == f && b.to == t) || (b.from == t && b.to == f))
                && ids_match(&b.ckt, ckt)
                && matches!(b.kind, BranchKind::Line(_) | BranchKind::Transformer(_))
        })
    }

    /// Applies the events due at the current time; refactorizes if the matrix changed.
    fn apply_due_events(&mut self) -> Result<bool, DynamicError> {
        let now = self.time();
        let mut matrix_changed = false;
        let mut any = false;
        while self.next_event < self.events.len() && self.events[self.next_event].t <= now + 1e-9 {
            let e = self.events[self.next_event].clone();
            self.next_event += 1;
            any = true;
            match e.kind {
                EventKind::FaultOn { bus, r, x } => {
                    let i = self.net.bus_index(bus).expect("checked");
                    self.faults.retain(|f| f.0 != i);
                    self.faults.push((i, C64::new(1.0, 0.0) / C64::new(r, x)));
                    matrix_changed = true;
                }
                EventKind::FaultOff { bus } => {
                    let i = self.net.bus_index(bus).expect("checked");
                    self.faults.retain(|f| f.0 != i);
                    matrix_changed = true;
                }
                EventKind::TripBranch { from, to, ckt } => {
                    let k = self.find_branch(from, to, &ckt).expect("checked");
                    if !self.tripped_branches.contains(&k) {
                        self.tripped_branches.push(k);
                        matrix_changed = true;
                    }
                }
                EventKind::TripGenerator { bus, id } => {
                    let k = self.machine_index(bus, &id).expect("checked");
                    if self.machines[k].in_service {
                        self.machines[k].in_service = false;
                        matrix_changed = true;
                    }
                }
                EventKind::ScaleLoad { bus, factor } => {
                    let i = self.net.bus_index(bus).expect("checked");
                    self.set_load_fraction(i, factor);
                }
            }
        }
        if matrix_changed {
            self.refactor(now)?;
        }
        Ok(any)
    }

    /// Chooses the pivots afresh on the event-free matrix, then refactors with them, so the
    /// factors at the start of every episode are the same bits whatever happened before.
    fn factor_initial(&mut self) -> Result<(), DynamicError> {
        self.lu
            .factor_with_pivoting(&self.base_values)
            .map_err(|e| DynamicError::Network {
                t: 0.0,
                message: e.to_string(),
            })?;
        self.refactor(0.0)
    }

    fn refactor(&mut self, t: f64) -> Result<(), DynamicError> {
        self.values.copy_from_slice(&self.base_values);
        let diag = self.ybus.diag_pos();
        for &(i, y) in &self.faults {
            self.values[diag[i]] += y;
        }
        for &k in &self.tripped_branches {
            let pos = self.ybus.branch_positions(k);
            let y = self.net.branches[k].y;
            for q in 0..4 {
                self.values[pos[q]] -= y[q];
            }
        }
        for m in &self.machines {
            if !m.in_service {
                self.values[diag[m.bus]] -= m.y_norton;
            }
        }
        self.lu
            .factor(&self.values)
            .map_err(|e| DynamicError::Network {
                t,
                message: e.to_string(),
            })?;
        self.stats.factorizations += 1;
        self.epochs += 1;
        self.matrix_epoch = self.epochs;
        self.zdiag
            .iter_mut()
            .for_each(|z| *z = C64::new(f64::NAN, 0.0));
        Ok(())
    }

    /// Nonzeros of the network factors (strictly lower L, strictly upper U).
    pub fn network_factor_nnz(&self) -> (usize, usize) {
        self.lu.factor_nnz()
    }

    /// Whether the network solution needs the right-hand-side iteration (anything whose
    /// current depends on the voltage and is not in the matrix).
    fn iterates(&self) -> bool {
        !self.shed_buses.is_empty() || !self.rhs_loads.is_empty() || !self.motors.is_empty()
    }

    /// `Z_ii`, the driving-point impedance of bus `i` with the present factors (cached until
    /// the next factorization).
    fn driving_point(&mut self, i: usize) -> C64 {
        if self.zdiag[i].re.is_nan() {
            self.zcol.iter_mut().for_each(|z| *z = C64::new(0.0, 0.0));
            self.zcol[i] = C64::new(1.0, 0.0);
            self.lu.solve_in_place(&mut self.zcol);
            self.zdiag[i] = self.zcol[i];
        }
        self.zdiag[i]
    }

    /// The voltage-dependent injections at voltages `v`, slot by slot: motors, then
    /// constant-current/power loads, then shed buses.
    fn injections(&self, v: &[C64], out: &mut [C64]) {
        for (k, o) in out.iter_mut().enumerate() {
            *o = self.slot_injection(k, v[self.slot_bus(k)]);
        }
    }

    /// The injection of slot `k` at its bus voltage `vi`.
    fn slot_injection(&self, k: usize, vi: C64) -> C64 {
        let (nm, nl) = (self.motors.len(), self.rhs_loads.len());
        let v2 = vi.norm_sqr();
        let vm = v2.sqrt();
        if k < nm {
            let m = &self.motors[k];
            // The matrix draws the stall current of the whole motor; give back the
            // difference to what the motor draws in its present state. The drawn current
            // conj(S / V) is written conj(S) V / |V|^2: one real division instead of two.
            let s = m.model.power(&m.state, vm, m.freq - 1.0) * m.ratio;
            let mut i = m.y_stall * vi;
            if vm > 0.0 {
                i -= s.conj() * vi * (1.0 / v2);
            }
            i
        } else if k < nm + nl {
            let b = self.rhs_loads[k - nm];
            let vb = self.options.static_load.breakpoint_pu;
            // Drawn power of the constant-current and constant-power parts; below the
            // breakpoint both fall off as impedances.
            let s = if vm >= vb {
                self.load_i[b] * vm + self.load_p[b]
            } else {
                let r = vm / vb;
                (self.load_i[b] * vb + self.load_p[b]) * r * r
            };
            if vm > 0.0 {
                -(s * self.load_factor[b] / vi).conj()
            } else {
                C64::new(0.0, 0.0)
            }
        } else {
            let b = self.shed_buses[k - nm - nl];
            // The matrix holds the full impedance load; give back the shed share.
            self.load_y[b] * (1.0 - self.load_factor[b]) * vi
        }
    }

    fn slot_bus(&self, k: usize) -> usize {
        let (nm, nl) = (self.motors.len(), self.rhs_loads.len());
        if k < nm {
            self.motors[k].bus
        } else if k < nm + nl {
            self.rhs_loads[k - nm]
        } else {
            self.shed_buses[k - nm - nl]
        }
    }

    /// Tells the solver where network right-hand sides can be non-zero (machine buses and
    /// the buses of voltage-dependent injections) and which voltages the integration stages
    /// need (those, and the buses whose frequency is tracked). Called whenever those sets grow.
    fn set_partial_pattern(&mut self) {
        let rows = self
            .machines
            .iter()
            .map(|m| m.bus)
            .chain(self.motors.iter().map(|m| m.bus))
            .chain(self.rhs_loads.iter().copied())
            .chain(self.shed_buses.iter().copied());
        let wanted = rows.clone().chain(self.freq_buses.iter().copied());
        self.lu.set_partial_pattern(rows, wanted);
        // The rows a right-hand side is built at, once each (at most n: no allocation).
        self.pattern_rows.clear();
        self.pattern_rows.extend(self.lu.partial_rows());
    }

    /// Solves the network for states `x` into `self.v`, starting the iteration (if any) from
    /// the voltages already in `self.v` (see [`Solve`] for the kinds). For the intermediate
    /// stage only the voltages of the partial pattern are written (machine, injection and frequency-tracking buses: all a derivative
    /// evaluation reads); the others are left as they were.
    ///
    /// The solves are partial (see [`SparseLu::solve_partial`]); a full solution completes the
    /// last one, which is the same work as a full solve but skips it for every iteration
    /// before the last and for the intermediate stage.
    ///
    /// The iteration stops when the injections evaluated at the new voltages differ from
    /// those the solve used by less than the tolerance, measured as the voltage error each
    /// causes at its own bus, `max_k |Z_kk| |dI_k|` (the driving-point impedance is the
    /// largest entry of its column in a passive network; the mutual effects of several slots
    /// are not added up). Unlike a test on the change between two solves, it needs no extra
    /// solve to confirm convergence.
    fn solve_network(&mut self, x: &[f64], kind: Solve<'_>) {
        let iterate = self.iterates();
        let full = !matches!(kind, Solve::Intermediate { .. });
        let near = match kind {
            Solve::Intermediate { x0 } => Some(x0),
            _ => None,
        };
        // The injections left by the intermediate stage belong to the voltages in `self.v`
        // (nothing changes them before the end of the step).
        let injections_known = matches!(kind, Solve::EndOfStep) && self.injections_current;
        self.injections_current = false;
        // Machine sources for these states, kept for the derivative evaluation that follows.
        match near {
            // The cached rotations belong to `x0`: turn them (cheaper than sin_cos).
            Some(x0) => {
                for (m, src) in self.machines.iter().zip(self.sources.iter_mut()) {
                    let (_, delta0) = m.model.speed_angle(&x0[m.x_gen..m.x_end]);
                    *src = m.model.source_near(&x[m.x_gen..m.x_end], delta0, src.1);
                }
            }
            None => {
                for (m, src) in self.machines.iter().zip(self.sources.iter_mut()) {
                    *src = m.model.source(&x[m.x_gen..m.x_end]);
                }
            }
        }
        // Only machine buses of `rhs_base` are ever written; the partial solves read only the
        // pattern's rows (machine and injection buses), so only those are copied.
        for m in &self.machines {
            self.rhs_base[m.bus] = C64::new(0.0, 0.0);
        }
        for (m, &(e, _, _)) in self.machines.iter().zip(&self.sources) {
            if m.in_service {
                self.rhs_base[m.bus] += e * m.y_norton;
            }
        }
        if !iterate {
            for &b in &self.pattern_rows {
                self.rhs[b] = self.rhs_base[b];
            }
            if full {
                self.lu.solve_from_pattern(&mut self.rhs);
            } else {
                self.lu.solve_wanted(&mut self.rhs, &mut self.partial_solve);
            }
            self.stats.network_solves += 1;
            // The old voltages are not needed: the right-hand side is rebuilt every time.
            std::mem::swap(&mut self.v, &mut self.rhs);
            return;
        }
        let n_slots = self.motors.len() + self.rhs_loads.len() + self.shed_buses.len();
        for k in 0..n_slots {
            let b = self.slot_bus(k);
            self.slot_z[k] = self.driving_point(b);
        }
        let mut used = std::mem::take(&mut self.inj_a);
        let mut fresh = std::mem::take(&mut self.inj_b);
        if !injections_known {
            self.injections(&self.v, &mut used[..n_slots]);
        }
        // Plain substitution while it contracts; relaxed (the step halved, down to 1/8) when
        // the error stops falling, as steep motor curves near stall can make substitution
        // oscillate.
        let mut omega = 1.0;
        let mut stalled_iterations = 0;
        let mut last_error = f64::INFINITY;
        for iteration in 0..MAX_NETWORK_ITERATIONS {
            for &b in &self.pattern_rows {
                self.rhs[b] = self.rhs_base[b];
            }
            for k in 0..n_slots {
                let b = self.slot_bus(k);
                self.rhs[b] += used[k];
            }
            if full {
                self.lu
                    .solve_partial(&mut self.rhs, &mut self.partial_solve);
            } else {
                self.lu.solve_wanted(&mut self.rhs, &mut self.partial_solve);
            }
            self.stats.network_solves += 1;
            if iteration > 0 {
                self.stats.extra_network_iterations += 1;
            }
            std::mem::swap(&mut self.v, &mut self.rhs);
            self.injections(&self.v, &mut fresh[..n_slots]);
            // Squared, so this per-iteration loop needs no square roots.
            let error = (0..n_slots)
                .map(|k| self.slot_z[k].norm_sqr() * (fresh[k] - used[k]).norm_sqr())
                .fold(0.0, f64::max)
                .sqrt();
            if error < self.options.network_tolerance {
                std::mem::swap(&mut used, &mut fresh);
                self.injections_current = true;
                break;
            }
            if error > 0.9 * last_error {
                omega = (omega * 0.5f64).max(0.125);
                stalled_iterations += 1;
                if stalled_iterations > MAX_STALLED_ITERATIONS {
                    // No fixed point nearby (a motor's run curve jumps at Vstallbrk when the
                    // data put Vstall below the curves' meeting point): take the iterate.
                    self.stats.unconverged_network_solutions += 1;
                    std::mem::swap(&mut used, &mut fresh);
                    self.injections_current = true;
                    break;
                }
            }
            last_error = error;
            if omega == 1.0 {
                std::mem::swap(&mut used, &mut fresh);
                self.injections_current = iteration == MAX_NETWORK_ITERATIONS - 1;
            } else {
                for (u, f) in used[..n_slots].iter_mut().zip(&fresh[..n_slots]) {
                    *u += (*f - *u) * omega;
                }
            }
            if iteration == MAX_NETWORK_ITERATIONS - 1 {
                self.stats.unconverged_network_solutions += 1;
            }
        }
        self.inj_a = used;
        self.inj_b = fresh;
        if full {
            self.lu
                .complete_partial(&mut self.v, &mut self.partial_solve);
        }
    }

    /// Derivatives of all states for `x` with the network voltages in `self.v`.
    fn derivatives(&self, x: &[f64], dx: &mut [f64]) {
        for m in &self.machines {
            self.machine_derivatives(m, x, dx);
        }
    }

    /// The derivatives of one machine's states (machine, exciter, governor).
    #[inline(always)]
    fn machine_derivatives(&self, m: &Machine, x: &[f64], dx: &mut [f64]) {
        if !m.in_service {
            // A tripped machine keeps its states frozen, its controls' included.
            dx[m.x_gen..m.x_end].iter_mut().for_each(|d| *d = 0.0);
            return;
        }
        let n_gen = m.model.n_states();
        let v = self.v[m.bus];
        let (efd, pm, el) = self.controls(m, x);
        let xg = &x[m.x_gen..m.x_gen + n_gen];
        m.model
            .derivatives(xg, v, &el, efd, pm, &mut dx[m.x_gen..m.x_gen + n_gen]);
        if let Some(e) = &m.exciter {
            debug_assert_eq!(m.x_gov - m.x_exc, e.n_states());
            e.derivatives(
                &x[m.x_exc..m.x_gov],
                v.norm_sqr().sqrt(),
                el.xadifd,
                &mut dx[m.x_exc..m.x_gov],
            );
        }
        if let Some(g) = &m.governor {
            let (dw, _) = m.model.speed_angle(xg);
            g.derivatives(&x[m.x_gov..m.x_end], dw, &mut dx[m.x_gov..m.x_end]);
        }
    }

    /// Clamps the limited states of one machine's exciter with limits that move (EXST1).
    fn machine_limits(&self, m: &Machine, x: &mut [f64]) {
        if let Some(e) = &m.exciter {
            let v = self.v[m.bus];
            let ifd = if e.uses_field_current() {
                m.model
                    .electrical(&x[m.x_gen..m.x_gen + m.model.n_states()], v)
                    .xadifd
            } else {
                0.0
            };
            e.enforce_limits(&mut x[m.x_exc..m.x_gov], v.norm_sqr().sqrt(), ifd);
        }
    }

    /// Clamps the limited states of all machines' controls: the constant limits from one
    /// flat list, the others (EXST1's) machine by machine.
    fn enforce_limits(&self, x: &mut [f64]) {
        for &(k, lo, hi) in &self.fixed_limits {
            x[k] = x[k].clamp(lo, hi);
        }
        for &i in &self.moving_limits {
            self.machine_limits(&self.machines[i], x);
        }
    }

    /// Builds the limit lists of [`Simulator::enforce_limits`] (after initialization, which
    /// may relax limits).
    fn collect_limits(&mut self) {
        self.fixed_limits.clear();
        self.moving_limits.clear();
        for (i, m) in self.machines.iter().enumerate() {
            if let Some(e) = &m.exciter {
                match e.fixed_limit() {
                    Some((k, lo, hi)) => self.fixed_limits.push((m.x_exc + k, lo, hi)),
                    None => self.moving_limits.push(i),
                }
            }
            if let Some((k, lo, hi)) = m.governor.as_ref().and_then(|g| g.fixed_limit()) {
                self.fixed_limits.push((m.x_gov + k, lo, hi));
            }
        }
    }

    /// Starts estimating the frequency at these buses (replacing any earlier list).
    ///
    /// The estimate is the derivative of the bus voltage angle, `f = 1 + (dθ/dt) / ω_s` (pu),
    /// taken over each step and passed through a first-order filter with time constant
    /// [`BUS_FREQUENCY_FILTER_S`] (the usual measurement lag; the unfiltered difference of a
    /// phasor angle is noisy). Steps that begin with an event hold the previous estimate, so the
    /// angle jump of a switching event is not read as a frequency.
    ///
    /// # Errors
    /// A bus that is not in the network.
    pub fn track_bus_frequency(&mut self, buses: &[u32]) -> Result<(), DynamicError> {
        let idx: Result<Vec<usize>, DynamicError> = buses
            .iter()
            .map(|b| {
                self.net.bus_index(*b).ok_or_else(|| DynamicError::Event {
                    t: self.time(),
                    message: format!("bus {b} is not in the network"),
                })
            })
            .collect();
        self.freq_buses = idx?;
        self.set_partial_pattern();
        self.freq_phasor = self.freq_buses.iter().map(|&i| self.v[i]).collect();
        self.freq = vec![1.0; self.freq_buses.len()];
        Ok(())
    }

    /// Frequency estimate (pu) of the `k`-th tracked bus.
    pub fn bus_frequency(&self, k: usize) -> f64 {
        self.freq[k]
    }

    fn update_bus_frequency(&mut self, event: bool, h: f64) {
        let filter = FrequencyFilter::new(self.net.base_frequency_hz, h, event);
        for (k, &i) in self.freq_buses.iter().enumerate() {
            filter.update(self.v[i], &mut self.freq_phasor[k], &mut self.freq[k]);
        }
    }

    /// The motors' frequency estimates and discrete logic after an accepted step of `h` s.
    fn update_motors(&mut self, event: bool, h: f64) {
        let filter = FrequencyFilter::new(self.net.base_frequency_hz, h, event);
        // A full step's length is `(k + 1) dt - k dt`, which differs from `dt` in the last
        // bits: compare with a tolerance, or every step would recompute the lag factors
        // (two `exp` per motor).
        let full = (h - self.options.dt).abs() <= 1e-9 * self.options.dt;
        for m in &mut self.motors {
            let v = self.v[m.bus];
            filter.update(v, &mut m.freq_phasor, &mut m.freq);
            let lags = if full { m.lags } else { m.model.lag_factors(h) };
            m.model
                .update_with(&mut m.state, v.norm_sqr().sqrt(), &lags, m.freq - 1.0);
        }
    }

    /// Sets the remaining fraction of the initial load at bus index `i` (1 = all of it; 0.8
    /// after shedding 20 %): static part and motors alike. Takes effect at once: the next step
    /// starts by re-solving the network with the states frozen.
    pub fn set_load_fraction(&mut self, i: usize, fraction: f64) {
        let f = fraction.max(0.0);
        self.load_factor[i] = f;
        let listed = self.shed_buses.contains(&i);
        if f != 1.0 && !listed && self.load_y[i] != C64::new(0.0, 0.0) {
            self.shed_buses.push(i);
            if !self.lu.in_partial_pattern(i, i) {
                self.set_partial_pattern();
            }
        } else if f == 1.0 && listed {
            self.shed_buses.retain(|&b| b != i);
        }
        for m in &mut self.motors {
            if m.bus == i {
                m.state.fon = f;
            }
        }
        self.resolve_pending = true;
    }

    /// Remaining load fraction at bus index `i`.
    pub fn load_fraction(&self, i: usize) -> f64 {
        self.load_factor[i]
    }

    /// Number of A/C motors.
    pub fn n_motors(&self) -> usize {
        self.motors.len()
    }

    /// Bus index and state of the `k`-th motor.
    pub fn motor(&self, k: usize) -> (usize, &AcMotorState) {
        (self.motors[k].bus, &self.motors[k].state)
    }

    /// Present demand of the `k`-th motor, MW + j Mvar.
    pub fn motor_power_mva(&self, k: usize) -> C64 {
        let m = &self.motors[k];
        let v = self.v[m.bus].norm();
        m.model.power(&m.state, v, m.freq - 1.0) * (m.ratio * self.net.sbase_mva)
    }

    /// Applies events due now (at the start) and advances one step.
    ///
    /// # Errors
    /// Divergence, or a network matrix that cannot be factorized after an event.
    pub fn step(&mut self) -> Result<(), DynamicError> {
        let event = self.apply_due_events()?;
        if event || self.resolve_pending {
            self.resolve_pending = false;
            let x = std::mem::take(&mut self.x);
            self.solve_network(&x, Solve::Full);
            self.x = x;
            // Voltages jump at a discontinuity: no extrapolation across it.
            self.history = false;
        }
        let iterates = self.iterates();
        if iterates {
            // Only the injection buses are extrapolated (a bus that joins them comes with a
            // re-solution, which restarts the history).
            let n_slots = self.motors.len() + self.rhs_loads.len() + self.shed_buses.len();
            for k in 0..n_slots {
                let b = self.slot_bus(k);
                self.v_step[b] = self.v[b];
            }
        }
        // A step ends on the next grid point, or earlier on an event between grid points (the
        // rest of the interval is the next step).
        let dt = self.options.dt;
        let t = self.time();
        let grid_end = (self.step + 1) as f64 * dt;
        let mut h = grid_end - t;
        let mut partial = false;
        if let Some(e) = self.events.get(self.next_event) {
            if e.t > t + 1e-9 && e.t < grid_end - 1e-9 {
                h = e.t - t;
                partial = true;
            }
        }
        let mut f0 = std::mem::take(&mut self.f0);
        let mut f1 = std::mem::take(&mut self.f1);
        let mut x1 = std::mem::take(&mut self.x1);
        self.derivatives(&self.x, &mut f0);
        for ((a, x), f) in x1.iter_mut().zip(&self.x).zip(&f0) {
            *a = x + h * f;
        }
        self.enforce_limits(&mut x1);
        if iterates && self.history {
            // x1 approximates the states at the end of the step: start the iteration from
            // the voltages extrapolated linearly from the last two steps (the iteration reads
            // only the injection buses).
            let r = h / self.h_prev;
            let n_slots = self.motors.len() + self.rhs_loads.len() + self.shed_buses.len();
            for k in 0..n_slots {
                let b = self.slot_bus(k);
                let (a, p) = (self.v_step[b], self.v_prev[b]);
                self.v[b] = a + (a - p) * r;
            }
        }
        // The intermediate stage needs only what the derivatives read, and its rotor angles
        // are close to those of the last solution.
        let x0 = std::mem::take(&mut self.x);
        self.solve_network(&x1, Solve::Intermediate { x0: &x0 });
        self.x = x0;
        self.derivatives(&x1, &mut f1);
        for ((x, a), b) in self.x.iter_mut().zip(&f0).zip(&f1) {
            *x += 0.5 * h * (a + b);
        }
        let mut x = std::mem::take(&mut self.x);
        self.enforce_limits(&mut x);
        self.solve_network(&x, Solve::EndOfStep);
        self.x = x;
        self.f0 = f0;
        self.f1 = f1;
        self.x1 = x1;
        if iterates {
            std::mem::swap(&mut self.v_prev, &mut self.v_step);
            self.h_prev = h;
            self.history = true;
        }
        if partial {
            self.offset += h;
        } else {
            self.step += 1;
            self.offset = 0.0;
        }
        self.stats.steps += 1;
        if !self.freq_buses.is_empty() {
            self.update_bus_frequency(event, h);
        }
        if !self.motors.is_empty() {
            self.update_motors(event, h);
        }
        // Divergence check: states and voltages finite and bounded. The checks fold without
        // an early exit so they vectorize; the culprit is looked up only on failure.
        let voltages_ok = self
            .v
            .iter()
            .fold(true, |ok, v| ok & (v.norm_sqr() < 100.0));
        let states_ok = self.x.iter().fold(true, |ok, x| ok & x.is_finite());
        if voltages_ok && states_ok {
            return Ok(());
        }
        if let Some(i) = self.v.iter().position(|v| !(v.norm_sqr() < 100.0)) {
            return Err(DynamicError::Diverged {
                t: self.time(),
                what: format!("voltage at bus {}", self.net.buses[i].number),
            });
        }
        if let Some(k) = self.x.iter().position(|v| !v.is_finite()) {
            let m = self
                .machines
                .iter()
                .rev()
                .find(|m| m.x_gen <= k)
                .map_or("?", |m| m.name.as_str());
            return Err(DynamicError::Diverged {
                t: self.time(),
                what: format!("a state of unit {m}"),
            });
        }
        Ok(())
    }

    /// Runs until `t_end` (s), calling `observe` after the start and after every step.
    ///
    /// # Errors
    /// As [`Simulator::step`].
    pub fn run(
        &mut self,
        t_end: f64,
        mut observe: impl FnMut(&Simulator),
    ) -> Result<(), DynamicError> {
        // Events at the current time act before the first observation after them, but the
        // pre-event state is observed first (as the reference simulator's output does).
        observe(self);
        while self.time() < t_end - 1e-9 {
            self.step()?;
            observe(self);
        }
        Ok(())
    }

    /// Resets to the initial state (no events, no faults, all units in service).
    pub fn reset(&mut self) -> Result<(), DynamicError> {
        self.x.copy_from_slice(&self.x_start);
        self.offset = 0.0;
        self.resolve_pending = false;
        for m in &mut self.motors {
            m.state.clone_from(&m.state0);
            m.freq = 1.0;
        }
        self.faults.clear();
        self.tripped_branches.clear();
        self.load_factor.iter_mut().for_each(|f| *f = 1.0);
        for m in &mut self.machines {
            m.in_service = true;
        }
        self.events.clear();
        self.next_event = 0;
        self.step = 0;
        self.stats = RunStats::default();
        self.shed_buses.clear();
        self.history = false;
        self.factor_initial()?;
        self.zdiag.copy_from_slice(&self.zdiag_base);
        // The iteration starts from the same guess in every episode, so episodes repeat bit
        // for bit whatever ran before.
        self.v.copy_from_slice(&self.v_start);
        let x = std::mem::take(&mut self.x);
        self.solve_network(&x, Solve::Full);
        self.x = x;
        for (k, &b) in self.freq_buses.iter().enumerate() {
            self.freq_phasor[k] = self.v[b];
            self.freq[k] = 1.0;
        }
        for m in &mut self.motors {
            m.freq_phasor = self.v[m.bus];
        }
        Ok(())
    }
}

/// `arg(p)`: for the small angles of one step's phase change (|arg| below 0.01 rad) from the
/// series of `atan(im / re)` (truncation below 1e-19), which costs a division instead of an
/// `atan2`; `atan2` otherwise.
#[inline]
fn small_angle(p: C64) -> f64 {
    if p.re > 0.0 && p.im.abs() <= 0.01 * p.re {
        let t = p.im / p.re;
        let t2 = t * t;
        t * (1.0 - t2 * (1.0 / 3.0 - t2 * (1.0 / 5.0 - t2 * (1.0 / 7.0))))
    } else {
        p.arg()
    }
}

/// One step of the bus-frequency estimates: the angle difference over the step, filtered.
/// A step that began with an event holds the estimates (the switching jump of the angle is
/// not a frequency).
#[derive(Debug, Clone, Copy)]
struct FrequencyFilter {
    /// Filter factor `h / (T + h)` and `1 / (w_s h)`, computed once per step.
    gain: f64,
    per_radian: f64,
    event: bool,
}

impl FrequencyFilter {
    fn new(base_frequency_hz: f64, h: f64, event: bool) -> Self {
        let omega_s = 2.0 * std::f64::consts::PI * base_frequency_hz;
        FrequencyFilter {
            gain: h / (BUS_FREQUENCY_FILTER_S + h),
            per_radian: 1.0 / (omega_s * h),
            event,
        }
    }

    /// Updates the estimate `freq` (pu) for bus voltage `v`, with `last` the voltage at the
    /// end of the previous step. The angle step is `arg(v conj(last))`, which needs no
    /// unwrapping (it lies in (-pi, pi]).
    #[inline]
    fn update(&self, v: C64, last: &mut C64, freq: &mut f64) {
        let d = small_angle(v * last.conj());
        *last = v;
        if !self.event {
            let raw = 1.0 + d * self.per_radian;
            *freq += self.gain * (raw - *freq);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_angle_matches_atan2() {
        for &a in &[0.0, 1e-7, -3e-4, 0.004, -0.0099, 0.01, 0.2, -2.5, 3.1] {
            let p = C64::from_polar(1.3, a);
            let got = small_angle(p);
            assert!(
                (got - p.arg()).abs() < 2e-17_f64.max(4.0 * f64::EPSILON * a.abs()),
                "{a}"
            );
        }
        assert_eq!(small_angle(C64::new(0.0, 0.0)), 0.0);
        assert_eq!(small_angle(C64::new(-1.0, 0.0)), std::f64::consts::PI);
    }
}
