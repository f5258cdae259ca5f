//! The network solution `Y V = I`: the matrix with the events in force and its factors, and
//! the right-hand-side iteration for the voltage-dependent injections.

use std::sync::Arc;

use num_complex::Complex64 as C64;

use super::machines::Machines;
use super::{DynamicError, Simulator};
use crate::network::{Network, YBus};
use crate::sparse_lu::{PartialSolve, SparseLu};

/// Most right-hand-side iterations of one network solution. Near voltage collapse a running
/// motor on the steep part of its curve can keep the iteration from converging at all; past
/// this many iterations the last iterate is used and the solution is counted as unconverged
/// (`RunStats::unconverged_network_solutions`).
const MAX_NETWORK_ITERATIONS: usize = 20;

/// Iterations without progress (the error not falling by a tenth) before giving up on a
/// network solution.
const MAX_STALLED_ITERATIONS: usize = 4;

/// The network matrix and its factors.
#[derive(Debug)]
pub(super) struct NetworkMatrix {
    pub(super) ybus: YBus,
    /// Matrix values without events (Y-bus, loads as impedances, machine admittances).
    pub(super) base_values: Vec<C64>,
    pub(super) values: Vec<C64>,
    pub(super) lu: SparseLu<C64>,
    /// Faults in force (bus, fault admittance) and tripped branches.
    pub(super) faults: Vec<(usize, C64)>,
    pub(super) tripped_branches: Vec<usize>,
    /// `Z_ii` per bus for the present factors (NaN: not computed), its values for the
    /// event-free matrix, and a scratch column.
    pub(super) zdiag: Vec<C64>,
    pub(super) zdiag_base: Vec<C64>,
    pub(super) zcol: Vec<C64>,
    /// Names the factors in force: a fresh value at every factorization (from `epochs`), so
    /// a snapshot restore knows whether it must refactor.
    pub(super) matrix_epoch: u64,
    pub(super) epochs: u64,
    /// The matrix values whose pivoting factorization chose the pivots (and the L and U
    /// patterns) in force, and whether the factors in force are that factorization's own
    /// numbers rather than a refactorization on its pivots. With the events in force they
    /// determine the factors' bits (faer's pivoting and the refactorization are both functions
    /// of their inputs), which is how a restore rebuilds them exactly (see
    /// [`NetworkMatrix::rebuild`]).
    pub(super) pivot_source: Arc<Vec<C64>>,
    pub(super) factors_pivoted: bool,
    /// `base_values` as a pivot source: every reset pivots on it.
    pub(super) base_source: Arc<Vec<C64>>,
}

fn network_error(t: f64, e: crate::sparse_lu::LinearSolveError) -> DynamicError {
    DynamicError::Network {
        t,
        message: e.to_string(),
    }
}

impl NetworkMatrix {
    /// Refactors the event-free matrix with the faults, trips and out-of-service machines in
    /// force: on the pivots in force where they still hold (see [`SparseLu::factor`]), on fresh
    /// ones otherwise.
    pub(super) fn refactor(
        &mut self,
        net: &Network,
        machines: &Machines,
        t: f64,
    ) -> Result<(), DynamicError> {
        self.event_values(net, machines);
        let pivotings = self.lu.n_pivoting_factorizations();
        let factored = self.lu.factor(&self.values);
        // New factors, or after an error none: either way the old ones' epoch is over.
        self.new_epoch();
        if let Err(e) = factored {
            self.forget_pivots();
            return Err(network_error(t, e));
        }
        self.factors_pivoted = self.lu.n_pivoting_factorizations() != pivotings;
        if self.factors_pivoted {
            // Rare (the fault at bus 320 of the test set): the allocation does not matter.
            self.pivot_source = Arc::new(self.values.clone());
        }
        Ok(())
    }

    /// After a failed factorization no pivots are in force: no source names them, so a
    /// rebuild pivots afresh.
    fn forget_pivots(&mut self) {
        self.pivot_source = Arc::default();
        self.factors_pivoted = false;
    }

    /// Chooses the pivots on the event-free matrix, as every reset does, and refactors it on
    /// them.
    pub(super) fn factor_initial(
        &mut self,
        net: &Network,
        machines: &Machines,
    ) -> Result<(), DynamicError> {
        if let Err(e) = self.lu.factor_with_pivoting(&self.base_values) {
            self.new_epoch();
            self.forget_pivots();
            return Err(network_error(0.0, e));
        }
        self.pivot_source = Arc::clone(&self.base_source);
        self.refactor(net, machines, 0.0)
    }

    /// Factors the matrix with the events in force to the bits that a run had when its
    /// factors came from `source` and `pivoted` (see [`NetworkMatrix::pivot_source`]),
    /// whatever factorizations happened since: faer's pivoting again where those factors were
    /// its own, or else a refactorization on the pivots `source` gives, which are chosen
    /// afresh first if they are not the ones in force. Without this a restore across a fresh
    /// pivoting would refactor on the wrong pivots and continue on other bits.
    pub(super) fn rebuild(
        &mut self,
        net: &Network,
        machines: &Machines,
        t: f64,
        source: &Arc<Vec<C64>>,
        pivoted: bool,
    ) -> Result<(), DynamicError> {
        self.event_values(net, machines);
        let rebuilt = self.rebuild_factors(source, pivoted);
        if rebuilt.is_err() {
            // No pivots are in force any more: forgotten, so the next rebuild pivots afresh.
            self.forget_pivots();
        }
        // New factors (or, after an error, none): no cached driving point holds.
        self.new_epoch();
        rebuilt.map_err(|message| DynamicError::Network { t, message })
    }

    fn rebuild_factors(&mut self, source: &Arc<Vec<C64>>, pivoted: bool) -> Result<(), String> {
        if pivoted {
            if **source != self.values {
                return Err("a snapshot's pivoted factors are not of its own matrix".into());
            }
            self.lu
                .factor_with_pivoting(&self.values)
                .map_err(|e| e.to_string())?;
        } else {
            let same_source =
                Arc::ptr_eq(&self.pivot_source, source) || *self.pivot_source == **source;
            if !same_source {
                self.lu
                    .factor_with_pivoting(source)
                    .map_err(|e| e.to_string())?;
            }
            let pivotings = self.lu.n_pivoting_factorizations();
            self.lu.factor(&self.values).map_err(|e| e.to_string())?;
            if self.lu.n_pivoting_factorizations() != pivotings {
                // The same values on the same pivots were refactored when the snapshot's run
                // took them, so this cannot happen; if it did, the bits would differ.
                return Err("restoring the factors needed fresh pivots their run did not".into());
            }
        }
        self.pivot_source = Arc::clone(source);
        self.factors_pivoted = pivoted;
        Ok(())
    }

    /// The event-free matrix with the faults, trips and out-of-service machines in force, into
    /// `values`.
    fn event_values(&mut self, net: &Network, machines: &Machines) {
        self.values.copy_from_slice(&self.base_values);
        let diag = self.ybus.diag_pos();
        for &(i, y) in &self.faults {
            self.values[diag[i]] += y;
        }
        for &k in &self.tripped_branches {
            let pos = self.ybus.branch_positions(k);
            let y = net.branches[k].y;
            for q in 0..4 {
                self.values[pos[q]] -= y[q];
            }
        }
        for m in &machines.units {
            if !m.in_service {
                self.values[diag[m.bus]] -= m.y_norton;
            }
        }
    }

    /// Names the new factors and forgets the driving points of the old ones.
    fn new_epoch(&mut self) {
        self.epochs += 1;
        self.matrix_epoch = self.epochs;
        self.zdiag
            .iter_mut()
            .for_each(|z| *z = C64::new(f64::NAN, 0.0));
    }

    /// Whether the pivots in force are those every reset chooses.
    pub(super) fn on_base_pivots(&self) -> bool {
        Arc::ptr_eq(&self.pivot_source, &self.base_source)
    }

    /// `Z_ii`, the driving-point impedance of bus `i` with the present factors (cached until
    /// the next factorization).
    #[inline]
    fn driving_point(&mut self, i: usize) -> C64 {
        if self.zdiag[i].re.is_nan() {
            self.zcol.iter_mut().for_each(|z| *z = C64::new(0.0, 0.0));
            self.zcol[i] = C64::new(1.0, 0.0);
            self.lu.solve_in_place(&mut self.zcol);
            self.zdiag[i] = self.zcol[i];
        }
        self.zdiag[i]
    }
}

/// The buffers and history of the network iteration.
#[derive(Debug)]
pub(super) struct Iteration {
    pub(super) rhs: Vec<C64>,
    /// Generator Norton currents of the present solve (zero but at machine buses).
    pub(super) rhs_base: Vec<C64>,
    /// The rows of the partial pattern, sorted (see [`Simulator::set_partial_pattern`]).
    pub(super) pattern_rows: Vec<usize>,
    /// Injection buffers (one entry per slot) and the driving-point impedances of the slots'
    /// buses.
    pub(super) inj_a: Vec<C64>,
    pub(super) inj_b: Vec<C64>,
    pub(super) slot_z: Vec<C64>,
    /// Voltages at the injection buses at the start of the present step and of the previous
    /// one, and the previous step's length: the first guess of the network iteration is
    /// extrapolated from them.
    pub(super) v_step: Vec<C64>,
    pub(super) v_prev: Vec<C64>,
    pub(super) h_prev: f64,
    pub(super) history: bool,
    /// `inj_a` holds the injections at the voltages in `Simulator::v` (the last iteration
    /// converged or was taken as it is).
    pub(super) injections_current: bool,
    /// The workspace of the partial solves, completed at the iteration's end.
    pub(super) partial_solve: PartialSolve<C64>,
}

/// What a network solution is for.
#[derive(Debug, Clone, Copy)]
pub(super) enum Solve<'a> {
    /// A complete solution (start, events, resets).
    Full,
    /// The intermediate stage of a step: only what the derivatives read, with the rotor
    /// rotations turned from those of the last solution's states `x0`.
    Intermediate { x0: &'a [f64] },
    /// The end of a step, right after its intermediate stage: complete, and the iteration
    /// starts from the intermediate stage's injections.
    EndOfStep,
}

impl Simulator {
    /// Tells the solver where network right-hand sides can be non-zero (machine buses and
    /// the buses of voltage-dependent injections) and which voltages the integration stages
    /// need (those, and the buses whose frequency is tracked). Called whenever those sets grow.
    pub(super) fn set_partial_pattern(&mut self) {
        let rows = self
            .machines
            .units
            .iter()
            .map(|m| m.bus)
            .chain(self.loads.motors.iter().map(|m| m.bus))
            .chain(self.loads.rhs_buses.iter().copied())
            .chain(self.loads.shed_buses.iter().copied());
        let wanted = rows.clone().chain(self.tracked.buses.iter().copied());
        self.matrix.lu.set_partial_pattern(rows, wanted);
        // The rows a right-hand side is built at, once each (at most n: no allocation).
        self.iteration.pattern_rows.clear();
        self.iteration
            .pattern_rows
            .extend(self.matrix.lu.partial_rows());
    }

    /// Solves the network for states `x` into `self.v`, starting the iteration (if any) from
    /// the voltages already in `self.v` (see [`Solve`] for the kinds). For the intermediate
    /// stage only the voltages of the partial pattern are written (machine, injection and
    /// frequency-tracking buses: all a derivative evaluation reads); the others are left as
    /// they were.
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
    pub(super) fn solve_network(&mut self, x: &[f64], kind: Solve<'_>) {
        let iterate = self.loads.iterates();
        let full = !matches!(kind, Solve::Intermediate { .. });
        let near = match kind {
            Solve::Intermediate { x0 } => Some(x0),
            _ => None,
        };
        let it = &mut self.iteration;
        let lu = &self.matrix.lu;
        // The injections left by the intermediate stage belong to the voltages in `self.v`
        // (nothing changes them before the end of the step).
        let injections_known = matches!(kind, Solve::EndOfStep) && it.injections_current;
        it.injections_current = false;
        // Machine sources for these states, kept for the derivative evaluation that follows.
        self.machines.update_sources(x, near);
        // Only machine buses of `rhs_base` are ever written; the partial solves read only the
        // pattern's rows (machine and injection buses), so only those are copied.
        self.machines.norton_currents(&mut it.rhs_base);
        if !iterate {
            for &b in &it.pattern_rows {
                it.rhs[b] = it.rhs_base[b];
            }
            if full {
                self.matrix.lu.solve_from_pattern(&mut it.rhs);
            } else {
                lu.solve_wanted(&mut it.rhs, &mut it.partial_solve);
            }
            self.stats.network_solves += 1;
            // The old voltages are not needed: the right-hand side is rebuilt every time.
            std::mem::swap(&mut self.v, &mut it.rhs);
            return;
        }
        let loads = &self.loads;
        let n_slots = loads.n_slots();
        for k in 0..n_slots {
            let b = loads.slot_bus(k);
            it.slot_z[k] = self.matrix.driving_point(b);
        }
        let lu = &self.matrix.lu;
        let mut used = std::mem::take(&mut it.inj_a);
        let mut fresh = std::mem::take(&mut it.inj_b);
        if !injections_known {
            loads.injections(&self.v, &mut used[..n_slots]);
        }
        // Plain substitution while it contracts; relaxed (the step halved, down to 1/8) when
        // the error stops falling, as steep motor curves near stall can make substitution
        // oscillate.
        let mut omega = 1.0;
        let mut stalled_iterations = 0;
        let mut last_error = f64::INFINITY;
        for iteration in 0..MAX_NETWORK_ITERATIONS {
            for &b in &it.pattern_rows {
                it.rhs[b] = it.rhs_base[b];
            }
            for k in 0..n_slots {
                let b = loads.slot_bus(k);
                it.rhs[b] += used[k];
            }
            if full {
                lu.solve_partial(&mut it.rhs, &mut it.partial_solve);
            } else {
                lu.solve_wanted(&mut it.rhs, &mut it.partial_solve);
            }
            self.stats.network_solves += 1;
            if iteration > 0 {
                self.stats.extra_network_iterations += 1;
            }
            std::mem::swap(&mut self.v, &mut it.rhs);
            loads.injections(&self.v, &mut fresh[..n_slots]);
            // Squared, so this per-iteration loop needs no square roots.
            let error = (0..n_slots)
                .map(|k| it.slot_z[k].norm_sqr() * (fresh[k] - used[k]).norm_sqr())
                .fold(0.0, f64::max)
                .sqrt();
            if error < self.options.network_tolerance {
                std::mem::swap(&mut used, &mut fresh);
                it.injections_current = true;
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
                    it.injections_current = true;
                    break;
                }
            }
            last_error = error;
            if omega == 1.0 {
                std::mem::swap(&mut used, &mut fresh);
                it.injections_current = iteration == MAX_NETWORK_ITERATIONS - 1;
            } else {
                for (u, f) in used[..n_slots].iter_mut().zip(&fresh[..n_slots]) {
                    *u += (*f - *u) * omega;
                }
            }
            if iteration == MAX_NETWORK_ITERATIONS - 1 {
                self.stats.unconverged_network_solutions += 1;
            }
        }
        it.inj_a = used;
        it.inj_b = fresh;
        if full {
            lu.complete_partial(&mut self.v, &mut it.partial_solve);
        }
    }
}
