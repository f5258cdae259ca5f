//! Newton-Raphson power flow in polar coordinates.
//!
//! The Jacobian is stored with a pattern that never changes: one 2x2 block per Y-bus entry, with
//! unknowns interleaved per bus (`theta_i, |V_i|`) and equations (`P_i, Q_i`). A bus whose angle
//! or magnitude is held (swing bus; the magnitude of a voltage-controlled bus) keeps its row in
//! the pattern as an identity row. Switching a generator bus between PV and PQ at a reactive
//! limit therefore only changes values, and the symbolic LU (faer, COLAMD ordering) computed in
//! [`PowerFlow::new`] is reused by every iteration and every Q-limit round.

pub mod report;

use num_complex::Complex64 as C64;
use serde::Serialize;

use crate::case::BusKind;
use crate::network::{Network, YBus};
use crate::sparse_lu::{LinearSolveError, SparseLu};

/// Power-flow settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowerFlowOptions {
    /// Convergence: largest active- or reactive-power mismatch, pu on the system base.
    pub tolerance_pu: f64,
    /// Newton iterations per solve (each Q-limit round is a solve).
    pub max_iterations: usize,
    /// Switch generator buses to PQ at their reactive limits (and back when the voltage allows).
    pub enforce_q_limits: bool,
    /// Start from 1 pu and the swing angle instead of the stored voltages.
    pub flat_start: bool,
    /// At most this many Q-limit rounds.
    pub max_q_limit_rounds: usize,
}

impl PowerFlowOptions {
    /// The defaults, as a constant.
    pub const DEFAULT: PowerFlowOptions = PowerFlowOptions {
        tolerance_pu: 1e-8,
        max_iterations: 30,
        enforce_q_limits: false,
        flat_start: false,
        max_q_limit_rounds: 30,
    };
}

impl Default for PowerFlowOptions {
    fn default() -> Self {
        PowerFlowOptions::DEFAULT
    }
}

/// How a bus is treated by the solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BusControl {
    /// Angle and magnitude held.
    Swing,
    /// Magnitude held by generators.
    Pv,
    /// Load bus (or a generator bus without a unit in service).
    Pq,
    /// Generator bus held at its total maximum reactive output.
    PqAtQmax,
    /// Generator bus held at its total minimum reactive output.
    PqAtQmin,
    /// In a de-energized island: not solved.
    Dead,
}

impl BusControl {
    /// The snake-case name (as in JSON output).
    pub fn as_str(self) -> &'static str {
        match self {
            BusControl::Swing => "swing",
            BusControl::Pv => "pv",
            BusControl::Pq => "pq",
            BusControl::PqAtQmax => "pq_at_qmax",
            BusControl::PqAtQmin => "pq_at_qmin",
            BusControl::Dead => "dead",
        }
    }

    fn holds_angle(self) -> bool {
        matches!(self, BusControl::Swing | BusControl::Dead)
    }
    fn holds_magnitude(self) -> bool {
        matches!(self, BusControl::Swing | BusControl::Pv | BusControl::Dead)
    }
}

/// Why a solve stopped without converging.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    /// The iteration limit was reached.
    IterationLimit,
    /// The mismatch grew without bound or became NaN.
    Diverged,
    /// The Jacobian was singular.
    SingularJacobian(String),
    /// Q-limit switching did not settle.
    QLimitsDidNotSettle,
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Failure::IterationLimit => write!(f, "iteration limit reached"),
            Failure::Diverged => write!(f, "mismatch diverged"),
            Failure::SingularJacobian(m) => write!(f, "singular Jacobian: {m}"),
            Failure::QLimitsDidNotSettle => write!(f, "reactive-limit switching did not settle"),
        }
    }
}

/// One line of the iteration log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IterationRecord {
    /// Q-limit round (0 for the first solve).
    pub round: usize,
    /// Newton iteration within the round (0 = before the first update).
    pub iteration: usize,
    /// Largest mismatch, pu.
    pub max_mismatch_pu: f64,
    /// Bus number where it occurs.
    pub worst_bus: u32,
}

/// A generator bus that changed control at a reactive limit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LimitEvent {
    /// Q-limit round after which it happened.
    pub round: usize,
    /// Bus number.
    pub bus: u32,
    /// New control.
    pub control: BusControl,
    /// Generator reactive output at the switch, Mvar.
    pub q_mvar: f64,
}

/// The outcome of a power flow.
#[derive(Debug, Clone, Serialize)]
pub struct PowerFlowSolution {
    /// Whether the final mismatch is below the tolerance (and Q-limit switching settled).
    pub converged: bool,
    /// Why not, if not.
    pub failure: Option<Failure>,
    /// Newton updates over all rounds.
    pub iterations: usize,
    /// Final largest mismatch, pu.
    pub max_mismatch_pu: f64,
    /// Mismatch after every iteration.
    pub history: Vec<IterationRecord>,
    /// Q-limit switches.
    pub limit_events: Vec<LimitEvent>,
    /// Bus voltage magnitudes, pu (network bus order).
    pub vm_pu: Vec<f64>,
    /// Bus voltage angles, radians.
    pub va_rad: Vec<f64>,
    /// Final control per bus.
    pub control: Vec<BusControl>,
    /// Generator active output, pu (network generator order).
    pub gen_p_pu: Vec<f64>,
    /// Generator reactive output, pu.
    pub gen_q_pu: Vec<f64>,
}

impl PowerFlowSolution {
    /// Complex bus voltages.
    pub fn voltages(&self) -> Vec<C64> {
        self.vm_pu
            .iter()
            .zip(&self.va_rad)
            .map(|(&m, &a)| C64::from_polar(m, a))
            .collect()
    }
}

/// A prepared power flow: Y-bus, Jacobian pattern and symbolic LU, ready to solve many times.
#[derive(Debug)]
pub struct PowerFlow<'n> {
    net: &'n Network,
    options: PowerFlowOptions,
    ybus: YBus,
    /// For each Y-bus entry: Jacobian positions of (P,theta), (Q,theta), (P,V), (Q,V).
    jac_pos: Vec<[usize; 4]>,
    jac_col_ptr: Vec<usize>,
    jac_row_idx: Vec<usize>,
    jac_values: Vec<f64>,
    lu: SparseLu<f64>,
    base_control: Vec<BusControl>,
    control: Vec<BusControl>,
    vs: Vec<f64>,
    qmax: Vec<f64>,
    qmin: Vec<f64>,
    /// Scheduled generation per bus, pu.
    s_gen: Vec<C64>,
    /// Constant-power and constant-current load per bus, pu.
    s_load: Vec<C64>,
    i_load: Vec<C64>,
    vm: Vec<f64>,
    va: Vec<f64>,
    v: Vec<C64>,
    current: Vec<C64>,
    f: Vec<f64>,
    step: Vec<f64>,
    vm_prev: Vec<f64>,
    va_prev: Vec<f64>,
}

impl<'n> PowerFlow<'n> {
    /// Prepares a power flow of `net`: builds the Y-bus, the Jacobian pattern and its symbolic
    /// factorization.
    pub fn new(net: &'n Network, options: PowerFlowOptions) -> Result<Self, LinearSolveError> {
        let ybus = YBus::new(net);
        let n = net.n_buses();
        // Jacobian column 2k (theta_k) and 2k+1 (V_k) each hold rows 2i, 2i+1 for i in Y column k.
        let ycp = ybus.col_ptr();
        let yri = ybus.row_idx();
        let mut col_ptr = Vec::with_capacity(2 * n + 1);
        let mut row_idx = Vec::with_capacity(4 * ybus.nnz());
        let mut jac_pos = vec![[0usize; 4]; ybus.nnz()];
        col_ptr.push(0);
        for k in 0..n {
            for half in 0..2 {
                for p in ycp[k]..ycp[k + 1] {
                    let i = yri[p];
                    jac_pos[p][2 * half] = row_idx.len();
                    row_idx.push(2 * i);
                    jac_pos[p][2 * half + 1] = row_idx.len();
                    row_idx.push(2 * i + 1);
                }
                col_ptr.push(row_idx.len());
            }
        }
        let lu = SparseLu::new(2 * n, &col_ptr, &row_idx)?;

        let mut base_control = vec![BusControl::Pq; n];
        let mut vs = vec![f64::NAN; n];
        let mut qmax = vec![0.0; n];
        let mut qmin = vec![0.0; n];
        let mut s_gen = vec![C64::new(0.0, 0.0); n];
        let mut has_gen = vec![false; n];
        for g in &net.gens {
            has_gen[g.bus] = true;
            qmax[g.bus] += g.qmax_pu;
            qmin[g.bus] += g.qmin_pu;
            s_gen[g.bus] += C64::new(g.p_pu, g.q_pu);
            if vs[g.bus].is_nan() {
                vs[g.bus] = g.vs_pu;
            }
        }
        for (i, b) in net.buses.iter().enumerate() {
            base_control[i] = if !net.is_energized(i) {
                BusControl::Dead
            } else {
                match b.kind {
                    BusKind::Swing => BusControl::Swing,
                    BusKind::Pv if has_gen[i] => BusControl::Pv,
                    _ => BusControl::Pq,
                }
            };
            if vs[i].is_nan() {
                vs[i] = b.vm_pu;
            }
        }
        let mut s_load = vec![C64::new(0.0, 0.0); n];
        let mut i_load = vec![C64::new(0.0, 0.0); n];
        for l in &net.loads {
            s_load[l.bus] += l.s_pu;
            i_load[l.bus] += l.i_pu;
        }
        Ok(PowerFlow {
            net,
            options,
            jac_values: vec![0.0; row_idx.len()],
            jac_col_ptr: col_ptr,
            jac_row_idx: row_idx,
            ybus,
            jac_pos,
            lu,
            control: base_control.clone(),
            base_control,
            vs,
            qmax,
            qmin,
            s_gen,
            s_load,
            i_load,
            vm: vec![1.0; n],
            va: vec![0.0; n],
            v: vec![C64::new(1.0, 0.0); n],
            current: vec![C64::new(0.0, 0.0); n],
            f: vec![0.0; 2 * n],
            step: vec![0.0; 2 * n],
            vm_prev: vec![1.0; n],
            va_prev: vec![0.0; n],
        })
    }

    /// The Y-bus used.
    pub fn ybus(&self) -> &YBus {
        &self.ybus
    }

    /// The Jacobian (CSC: column pointers, row indices, values) at the starting point, for
    /// benchmarks and diagnostics.
    pub fn jacobian_at_start(&mut self) -> (&[usize], &[usize], &[f64]) {
        self.initialize();
        self.mismatch();
        self.jacobian();
        (&self.jac_col_ptr, &self.jac_row_idx, &self.jac_values)
    }

    /// Numeric factorizations done so far.
    pub fn n_factorizations(&self) -> usize {
        self.lu.n_factorizations()
    }

    /// Sets the starting point (stored or flat voltages) and the initial bus controls.
    fn initialize(&mut self) {
        let net = self.net;
        let swing_angle = net
            .buses
            .iter()
            .zip(&self.base_control)
            .find(|(_, c)| **c == BusControl::Swing)
            .map_or(0.0, |(b, _)| b.va_rad);
        self.control.copy_from_slice(&self.base_control);
        for (i, b) in net.buses.iter().enumerate() {
            let c = self.control[i];
            let (m, a) = if self.options.flat_start {
                let a = if c == BusControl::Swing {
                    b.va_rad
                } else {
                    swing_angle
                };
                (1.0, a)
            } else {
                (b.vm_pu, b.va_rad)
            };
            self.vm[i] = if c.holds_magnitude() && c != BusControl::Dead {
                self.vs[i]
            } else {
                m
            };
            self.va[i] = a;
        }
        self.refresh_voltages();
    }

    fn refresh_voltages(&mut self) {
        for i in 0..self.vm.len() {
            self.v[i] = C64::from_polar(self.vm[i], self.va[i]);
        }
    }

    /// Scheduled net injection at bus `i` for the current voltage.
    fn scheduled(&self, i: usize) -> C64 {
        let mut sg = self.s_gen[i];
        match self.control[i] {
            BusControl::PqAtQmax => sg.im = self.qmax[i],
            BusControl::PqAtQmin => sg.im = self.qmin[i],
            _ => {}
        }
        sg - self.s_load[i] - self.i_load[i] * self.vm[i]
    }

    /// Fills `f` with the mismatch (calculated minus scheduled) and returns the largest entry over
    /// the active equations and its bus.
    fn mismatch(&mut self) -> (f64, usize) {
        self.ybus.mul(&self.v, &mut self.current);
        let mut worst = (0.0, 0);
        for i in 0..self.vm.len() {
            let s = self.v[i] * self.current[i].conj() - self.scheduled(i);
            let c = self.control[i];
            self.f[2 * i] = if c.holds_angle() { 0.0 } else { s.re };
            self.f[2 * i + 1] = if c.holds_magnitude() { 0.0 } else { s.im };
            let m = self.f[2 * i].abs().max(self.f[2 * i + 1].abs());
            if m > worst.0 || m.is_nan() {
                worst = (m, i);
            }
        }
        worst
    }

    /// Fills the Jacobian values for the current voltages (and `current = Y V`).
    fn jacobian(&mut self) {
        let ycp = self.ybus.col_ptr();
        let yri = self.ybus.row_idx();
        let yv = self.ybus.values();
        for k in 0..self.vm.len() {
            for p in ycp[k]..ycp[k + 1] {
                let i = yri[p];
                let a = self.v[i] * (yv[p] * self.v[k]).conj();
                let (dp_dth, dq_dth, dp_dv, dq_dv) = if i == k {
                    let s = self.v[i] * self.current[i].conj();
                    let il = self.i_load[i];
                    (
                        -s.im + a.im,
                        s.re - a.re,
                        (a.re + s.re) / self.vm[i] + il.re,
                        (a.im + s.im) / self.vm[i] + il.im,
                    )
                } else {
                    (a.im, -a.re, a.re / self.vm[k], a.im / self.vm[k])
                };
                // A held variable gets an identity row *and* column: its update is zero, so the
                // column entries never matter, and leaving them in lets partial pivoting pick
                // them (they reach 1e5 next to the 1e-5 pu step-up transformers) over the unit
                // diagonal, which ruins the fill-reducing order.
                let (ci, ck) = (self.control[i], self.control[k]);
                let pos = self.jac_pos[p];
                let one = if i == k { 1.0 } else { 0.0 };
                let (row_p, row_q) = (ci.holds_angle(), ci.holds_magnitude());
                let (col_th, col_v) = (ck.holds_angle(), ck.holds_magnitude());
                let pick = |row_held: bool, col_held: bool, value: f64, same_var: bool| {
                    if row_held || col_held {
                        if row_held && col_held && same_var {
                            one
                        } else {
                            0.0
                        }
                    } else {
                        value
                    }
                };
                self.jac_values[pos[0]] = pick(row_p, col_th, dp_dth, true);
                self.jac_values[pos[1]] = pick(row_q, col_th, dq_dth, false);
                self.jac_values[pos[2]] = pick(row_p, col_v, dp_dv, false);
                self.jac_values[pos[3]] = pick(row_q, col_v, dq_dv, true);
            }
        }
    }

    /// Newton iterations until convergence, divergence or the limit.
    ///
    /// Each step is damped by backtracking: when the full step does not reduce the 2-norm of the
    /// mismatch, it is halved (up to 8 times). Near a solution the full step is always taken, so
    /// convergence stays quadratic; far from one (heavily loaded cases, reactive-limit switches)
    /// this keeps Newton from running away.
    fn newton(
        &mut self,
        round: usize,
        history: &mut Vec<IterationRecord>,
        total: &mut usize,
    ) -> Result<f64, Failure> {
        let tol = self.options.tolerance_pu;
        let (mut worst, mut bus) = self.mismatch();
        for it in 0..=self.options.max_iterations {
            history.push(IterationRecord {
                round,
                iteration: it,
                max_mismatch_pu: worst,
                worst_bus: self.net.buses.get(bus).map_or(0, |b| b.number),
            });
            if worst < tol {
                return Ok(worst);
            }
            if !worst.is_finite() || worst > 1e12 {
                return Err(Failure::Diverged);
            }
            if it == self.options.max_iterations {
                break;
            }
            let norm0 = self.f.iter().map(|x| x * x).sum::<f64>();
            self.jacobian();
            self.lu
                .factor(&self.jac_values)
                .map_err(|e| Failure::SingularJacobian(e.to_string()))?;
            for x in self.f.iter_mut() {
                *x = -*x;
            }
            self.lu.solve_in_place(&mut self.f);
            self.step.copy_from_slice(&self.f);
            self.vm_prev.copy_from_slice(&self.vm);
            self.va_prev.copy_from_slice(&self.va);
            let mut alpha = 1.0;
            for _ in 0..=8 {
                for i in 0..self.vm.len() {
                    let c = self.control[i];
                    if !c.holds_angle() {
                        self.va[i] = self.va_prev[i] + alpha * self.step[2 * i];
                    }
                    if !c.holds_magnitude() {
                        self.vm[i] = self.vm_prev[i] + alpha * self.step[2 * i + 1];
                    }
                }
                self.refresh_voltages();
                (worst, bus) = self.mismatch();
                let norm = self.f.iter().map(|x| x * x).sum::<f64>();
                if norm.is_finite() && norm < norm0 * (1.0 - 1e-4 * alpha) {
                    break;
                }
                alpha *= 0.5;
            }
            *total += 1;
        }
        Err(Failure::IterationLimit)
    }

    /// Net generator reactive output at bus `i` for the current solution, pu.
    fn gen_q(&self, i: usize) -> f64 {
        let s = self.v[i] * self.current[i].conj();
        s.im + self.s_load[i].im + self.i_load[i].im * self.vm[i]
    }

    /// Applies PV/PQ switching; returns the events.
    fn switch_q_limits(&mut self, round: usize) -> Vec<LimitEvent> {
        // A little slack so a unit sitting exactly at its limit does not flip back and forth.
        const Q_TOL: f64 = 1e-6;
        const V_TOL: f64 = 1e-6;
        let mut events = Vec::new();
        for i in 0..self.vm.len() {
            let q = self.gen_q(i);
            let new = match self.control[i] {
                BusControl::Pv if q > self.qmax[i] + Q_TOL => BusControl::PqAtQmax,
                BusControl::Pv if q < self.qmin[i] - Q_TOL => BusControl::PqAtQmin,
                // Held at Qmax but the voltage is above the setpoint: the unit can regulate again.
                BusControl::PqAtQmax if self.vm[i] > self.vs[i] + V_TOL => BusControl::Pv,
                BusControl::PqAtQmin if self.vm[i] < self.vs[i] - V_TOL => BusControl::Pv,
                c => c,
            };
            if new != self.control[i] {
                if new == BusControl::Pv {
                    self.vm[i] = self.vs[i];
                }
                self.control[i] = new;
                events.push(LimitEvent {
                    round,
                    bus: self.net.buses[i].number,
                    control: new,
                    q_mvar: q * self.net.sbase_mva,
                });
            }
        }
        self.refresh_voltages();
        events
    }

    /// Solves the power flow from the configured starting point.
    pub fn solve(&mut self) -> PowerFlowSolution {
        self.initialize();
        let mut history = Vec::new();
        let mut limit_events = Vec::new();
        let mut total = 0;
        let mut failure = None;
        let mut max_mismatch = f64::NAN;
        for round in 0..=self.options.max_q_limit_rounds {
            match self.newton(round, &mut history, &mut total) {
                Ok(m) => max_mismatch = m,
                Err(f) => {
                    max_mismatch = history.last().map_or(f64::NAN, |h| h.max_mismatch_pu);
                    failure = Some(f);
                    break;
                }
            }
            if !self.options.enforce_q_limits {
                break;
            }
            let events = self.switch_q_limits(round + 1);
            if events.is_empty() {
                break;
            }
            limit_events.extend(events);
            if round == self.options.max_q_limit_rounds {
                failure = Some(Failure::QLimitsDidNotSettle);
            }
        }
        // `current` matches the final voltages after the last mismatch evaluation.
        self.ybus.mul(&self.v, &mut self.current);
        let (gen_p, gen_q) = self.generator_outputs();
        PowerFlowSolution {
            converged: failure.is_none(),
            failure,
            iterations: total,
            max_mismatch_pu: max_mismatch,
            history,
            limit_events,
            vm_pu: self.vm.clone(),
            va_rad: self.va.clone(),
            control: self.control.clone(),
            gen_p_pu: gen_p,
            gen_q_pu: gen_q,
        }
    }

    /// Splits each bus's generation among its units: reactive power in proportion to the units'
    /// reactive ranges (equally when a range is unbounded or empty), swing-bus active power in
    /// proportion to machine bases; other units keep their scheduled active power.
    fn generator_outputs(&self) -> (Vec<f64>, Vec<f64>) {
        let net = self.net;
        let n = self.vm.len();
        let mut n_units = vec![0usize; n];
        let mut q_range = vec![0.0; n];
        let mut mbase = vec![0.0; n];
        let mut range_ok = vec![true; n];
        for g in &net.gens {
            n_units[g.bus] += 1;
            let r = g.qmax_pu - g.qmin_pu;
            if !(r.is_finite() && r > 0.0 && r < 1e3) {
                range_ok[g.bus] = false;
            }
            q_range[g.bus] += r;
            mbase[g.bus] += g.mbase_mva;
        }
        let mut p = Vec::with_capacity(net.gens.len());
        let mut q = Vec::with_capacity(net.gens.len());
        for g in &net.gens {
            let i = g.bus;
            let s =
                self.v[i] * self.current[i].conj() + self.s_load[i] + self.i_load[i] * self.vm[i];
            let q_share = if range_ok[i] && q_range[i] > 0.0 {
                (g.qmax_pu - g.qmin_pu) / q_range[i]
            } else {
                1.0 / n_units[i] as f64
            };
            match self.control[i] {
                BusControl::Swing => p.push(s.re * g.mbase_mva / mbase[i]),
                _ => p.push(g.p_pu),
            }
            match self.control[i] {
                BusControl::Swing
                | BusControl::Pv
                | BusControl::PqAtQmax
                | BusControl::PqAtQmin => q.push(s.im * q_share),
                _ => q.push(g.q_pu),
            }
        }
        (p, q)
    }
}

/// Convenience: build the network's power flow and solve it once.
pub fn solve(
    net: &Network,
    options: PowerFlowOptions,
) -> Result<PowerFlowSolution, LinearSolveError> {
    Ok(PowerFlow::new(net, options)?.solve())
}
