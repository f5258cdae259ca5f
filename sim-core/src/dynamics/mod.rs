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
//! event the network is re-solved with the states frozen. `docs/simulator-design.md` ("Why not
//! implicit trapezoid") records why this scheme was chosen over an implicit simultaneous one.

//!
//! # Layout
//! [`setup`](self) builds a simulation from a power flow and dynamic data; `machines` holds
//! the units and their derivatives; `network` the matrix, its factors and the right-hand-side
//! iteration; `loads` the static loads, shedding and A/C motors (the iteration's injections);
//! `events` the event queue and the matrix changes; `frequency` the bus-frequency estimates;
//! `snapshot` saving and restoring a running simulation. This file has the public types and
//! the integrator (`step`, `run`, `reset`).

use num_complex::Complex64 as C64;
use serde::Serialize;

mod events;
mod frequency;
mod loads;
mod machines;
mod network;
mod recorder;
mod setup;
mod snapshot;
mod units;

pub use events::EVENT_TIME_TOLERANCE_S;
pub use frequency::BUS_FREQUENCY_FILTER_S;
pub use recorder::{LowestVoltage, Recorder};
pub use setup::{acmtblu1_motors, MotorSpec};
pub use snapshot::SimSnapshot;

use crate::models::genrou::GenrouForm;
use crate::network::Network;
use events::EventQueue;
use frequency::{FrequencyFilter, TrackedBuses};
use loads::Loads;
use machines::Machines;
use network::{Iteration, NetworkMatrix, Solve};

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
    /// The network matrix with the events in force, and its factors.
    matrix: NetworkMatrix,
    machines: Machines,
    loads: Loads,
    /// States now, at the start of every episode, the derivatives of a step's two stages and
    /// its predictor.
    x: Vec<f64>,
    x_start: Vec<f64>,
    f0: Vec<f64>,
    f1: Vec<f64>,
    x1: Vec<f64>,
    /// Bus voltages now; the power-flow voltages, the first guess of every episode's first
    /// network iteration.
    v: Vec<C64>,
    v_start: Vec<C64>,
    queue: EventQueue,
    /// Steps on the grid taken, and the time past the last grid point, s: non-zero only
    /// after a partial step that ended on an event between grid points.
    step: usize,
    offset: f64,
    stats: RunStats,
    warnings: Vec<InitWarning>,
    init_mismatch: f64,
    tracked: TrackedBuses,
    iteration: Iteration,
    /// The load fractions changed since the last network solution.
    resolve_pending: bool,
    /// Nothing but its schedule has acted on the run since the reset (no load fraction set,
    /// no frequency tracking started): the run is then a function of the case, the tracked
    /// buses and the schedule (see [`Simulator::resume_pristine`] and
    /// [`Simulator::resume_scheduled`]).
    scheduled_only: bool,
}

fn ids_match(a: &str, b: &str) -> bool {
    a.trim().eq_ignore_ascii_case(b.trim())
}

impl Simulator {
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
        self.machines.derivatives(&self.x, &self.v, &mut dx);
        let (k, d) =
            dx.iter().enumerate().fold(
                (0, 0.0f64),
                |a, (k, d)| if d.abs() > a.1 { (k, d.abs()) } else { a },
            );
        let unit = self
            .machines
            .owner(k)
            .map_or_else(String::new, |(m, part, i)| {
                format!("{} {part} state {i}", m.name)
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
        self.machines.units.iter().map(|m| m.name.as_str())
    }

    /// Number of machines with a dynamic model.
    pub fn n_machines(&self) -> usize {
        self.machines.units.len()
    }

    /// Index of the machine at bus number `bus` with identifier `id`.
    pub fn machine_index(&self, bus: u32, id: &str) -> Option<usize> {
        self.machines
            .units
            .iter()
            .position(|m| m.number == bus && ids_match(&m.id, id))
    }

    /// Speed (pu, 1 = synchronous) and rotor angle (rad) of machine `k`.
    pub fn machine_speed_angle(&self, k: usize) -> (f64, f64) {
        let m = &self.machines.units[k];
        let (dw, delta) = m.model.speed_angle(&self.x[m.x_gen..]);
        (1.0 + dw, delta)
    }

    /// Field voltage and mechanical power (machine base) of machine `k` now.
    pub fn machine_efd_pm(&self, k: usize) -> (f64, f64) {
        let m = &self.machines.units[k];
        let (efd, pm, _) = self.machines.controls(m, &self.x, &self.v);
        (efd, pm)
    }

    /// Nonzeros of the network factors (strictly lower L, strictly upper U).
    pub fn network_factor_nnz(&self) -> (usize, usize) {
        self.matrix.lu.factor_nnz()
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
        self.tracked.buses = idx?;
        self.set_partial_pattern();
        self.tracked.phasor = self.tracked.buses.iter().map(|&i| self.v[i]).collect();
        self.tracked.freq = vec![1.0; self.tracked.buses.len()];
        // Estimates started now differ from those of a run that tracked since its reset.
        self.scheduled_only = false;
        Ok(())
    }

    /// Frequency estimate (pu) of the `k`-th tracked bus.
    pub fn bus_frequency(&self, k: usize) -> f64 {
        self.tracked.freq[k]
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
            self.iteration.history = false;
        }
        let iterates = self.loads.iterates();
        if iterates {
            // Only the injection buses are extrapolated (a bus that joins them comes with a
            // re-solution, which restarts the history).
            for k in 0..self.loads.n_slots() {
                let b = self.loads.slot_bus(k);
                self.iteration.v_step[b] = self.v[b];
            }
        }
        // A step ends on the next grid point, or earlier on an event between grid points (the
        // rest of the interval is the next step).
        let dt = self.options.dt;
        let t = self.time();
        let grid_end = (self.step + 1) as f64 * dt;
        let mut h = grid_end - t;
        let mut partial = false;
        if let Some(e) = self.queue.peek() {
            if e.t > t + 1e-9 && e.t < grid_end - 1e-9 {
                h = e.t - t;
                partial = true;
            }
        }
        let mut f0 = std::mem::take(&mut self.f0);
        let mut f1 = std::mem::take(&mut self.f1);
        let mut x1 = std::mem::take(&mut self.x1);
        self.machines.derivatives(&self.x, &self.v, &mut f0);
        for ((a, x), f) in x1.iter_mut().zip(&self.x).zip(&f0) {
            *a = x + h * f;
        }
        self.machines.enforce_limits(&mut x1, &self.v);
        if iterates && self.iteration.history {
            // x1 approximates the states at the end of the step: start the iteration from
            // the voltages extrapolated linearly from the last two steps (the iteration reads
            // only the injection buses).
            let it = &self.iteration;
            let r = h / it.h_prev;
            for k in 0..self.loads.n_slots() {
                let b = self.loads.slot_bus(k);
                let (a, p) = (it.v_step[b], it.v_prev[b]);
                self.v[b] = a + (a - p) * r;
            }
        }
        // The intermediate stage needs only what the derivatives read, and its rotor angles
        // are close to those of the last solution.
        let x0 = std::mem::take(&mut self.x);
        self.solve_network(&x1, Solve::Intermediate { x0: &x0 });
        self.x = x0;
        self.machines.derivatives(&x1, &self.v, &mut f1);
        for ((x, a), b) in self.x.iter_mut().zip(&f0).zip(&f1) {
            *x += 0.5 * h * (a + b);
        }
        let mut x = std::mem::take(&mut self.x);
        self.machines.enforce_limits(&mut x, &self.v);
        self.solve_network(&x, Solve::EndOfStep);
        self.x = x;
        self.f0 = f0;
        self.f1 = f1;
        self.x1 = x1;
        if iterates {
            let it = &mut self.iteration;
            std::mem::swap(&mut it.v_prev, &mut it.v_step);
            it.h_prev = h;
            it.history = true;
        }
        if partial {
            self.offset += h;
        } else {
            self.step += 1;
            self.offset = 0.0;
        }
        self.stats.steps += 1;
        if !self.tracked.buses.is_empty() {
            let filter = FrequencyFilter::new(self.net.base_frequency_hz, h, event);
            self.tracked.update(&self.v, &filter);
        }
        if !self.loads.motors.is_empty() {
            let filter = FrequencyFilter::new(self.net.base_frequency_hz, h, event);
            // A full step's length is `(k + 1) dt - k dt`, which differs from `dt` in the
            // last bits: compare with a tolerance, or every step would recompute the lag
            // factors (two `exp` per motor).
            let full = (h - dt).abs() <= 1e-9 * dt;
            self.loads.update_motors(&self.v, &filter, h, full);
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
                .owner(k)
                .map_or("?", |(m, _, _)| m.name.as_str());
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
        self.loads.reset();
        self.matrix.faults.clear();
        self.matrix.tripped_branches.clear();
        for m in &mut self.machines.units {
            m.in_service = true;
        }
        self.queue.clear();
        self.step = 0;
        self.stats = RunStats::default();
        self.iteration.history = false;
        self.factor_initial()?;
        self.matrix.zdiag.copy_from_slice(&self.matrix.zdiag_base);
        // The iteration starts from the same guess in every episode, so episodes repeat bit
        // for bit whatever ran before.
        self.v.copy_from_slice(&self.v_start);
        let x = std::mem::take(&mut self.x);
        self.solve_network(&x, Solve::Full);
        self.x = x;
        self.tracked.restart(&self.v);
        for m in &mut self.loads.motors {
            m.freq_phasor = self.v[m.bus];
        }
        self.scheduled_only = true;
        Ok(())
    }
}
