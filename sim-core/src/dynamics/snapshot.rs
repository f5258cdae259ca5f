//! Saving and restoring the complete dynamic state of a running simulation (for receding-
//! horizon control: try a plan, come back, try another).
//!
//! A snapshot holds everything that a step reads and that changes during a run: states,
//! voltages, the sources of the last network solution, motor and frequency-filter states, load
//! fractions, the iteration's history and injections, the position in the event list, and the
//! events in force (faults, trips). The network factors are not copied: every factorization
//! bumps an epoch, and a restore refactors only when the factors in force belong to another
//! epoch, i.e. when an event happened in between. It rebuilds the snapshot's factors to the
//! bit: numerically on the same pivots, which it chooses again first when a factorization in
//! between had to pivot afresh (see `NetworkMatrix::rebuild`). Restoring into buffers of the
//! right size allocates nothing but where it must pivot afresh.

use std::sync::Arc;

use num_complex::Complex64 as C64;

use super::{DynamicError, Event, RunStats, Simulator, EVENT_TIME_TOLERANCE_S};
use crate::models::ac_motor::AcMotorState;

/// The dynamic state of a [`Simulator`] at one instant.
#[derive(Debug, Clone, Default)]
pub struct SimSnapshot {
    x: Vec<f64>,
    v: Vec<C64>,
    sources: Vec<(C64, C64, f64)>,
    load_factor: Vec<f64>,
    shed_buses: Vec<usize>,
    faults: Vec<(usize, C64)>,
    tripped_branches: Vec<usize>,
    in_service: Vec<bool>,
    events: Vec<Event>,
    next_event: usize,
    step: usize,
    offset: f64,
    stats: RunStats,
    tracked: Vec<usize>,
    freq_phasor: Vec<C64>,
    freq: Vec<f64>,
    motors: Vec<(AcMotorState, C64, f64)>,
    rhs_base: Vec<C64>,
    inj_a: Vec<C64>,
    inj_b: Vec<C64>,
    slot_z: Vec<C64>,
    zdiag: Vec<C64>,
    v_step: Vec<C64>,
    v_prev: Vec<C64>,
    h_prev: f64,
    history: bool,
    resolve_pending: bool,
    injections_current: bool,
    scheduled_only: bool,
    matrix_epoch: u64,
    /// What the factors in force came from (see `NetworkMatrix::pivot_source`): shared, not
    /// copied.
    pivot_source: Arc<Vec<C64>>,
    factors_pivoted: bool,
}

impl SimSnapshot {
    /// Simulated time of the snapshot, s (`dt` the simulation's step).
    pub fn time(&self, dt: f64) -> f64 {
        self.step as f64 * dt + self.offset
    }

    /// Whether the snapshot is of a pristine run on the step grid (see
    /// [`Simulator::is_pristine`]).
    pub fn is_pristine(&self) -> bool {
        self.scheduled_only && self.next_event == 0 && self.offset == 0.0
    }
}

/// `dst.clone_from(src)` for a vector (reuses the allocation when it is large enough).
fn copy<T: Clone>(dst: &mut Vec<T>, src: &[T]) {
    dst.clear();
    dst.extend_from_slice(src);
}

impl Simulator {
    /// Saves the dynamic state into `snap` (allocation-free once `snap` has held a snapshot of
    /// this simulator).
    pub fn save(&self, snap: &mut SimSnapshot) {
        copy(&mut snap.x, &self.x);
        copy(&mut snap.v, &self.v);
        copy(&mut snap.sources, &self.machines.sources);
        copy(&mut snap.load_factor, &self.loads.factor);
        copy(&mut snap.shed_buses, &self.loads.shed_buses);
        copy(&mut snap.faults, &self.matrix.faults);
        copy(&mut snap.tripped_branches, &self.matrix.tripped_branches);
        snap.in_service.clear();
        snap.in_service
            .extend(self.machines.units.iter().map(|m| m.in_service));
        snap.events.clone_from(&self.queue.events);
        snap.next_event = self.queue.next;
        snap.step = self.step;
        snap.offset = self.offset;
        snap.stats = self.stats;
        copy(&mut snap.tracked, &self.tracked.buses);
        copy(&mut snap.freq_phasor, &self.tracked.phasor);
        copy(&mut snap.freq, &self.tracked.freq);
        snap.motors.clear();
        snap.motors.extend(
            self.loads
                .motors
                .iter()
                .map(|m| (m.state.clone(), m.freq_phasor, m.freq)),
        );
        let it = &self.iteration;
        copy(&mut snap.rhs_base, &it.rhs_base);
        copy(&mut snap.inj_a, &it.inj_a);
        copy(&mut snap.inj_b, &it.inj_b);
        copy(&mut snap.slot_z, &it.slot_z);
        copy(&mut snap.zdiag, &self.matrix.zdiag);
        copy(&mut snap.v_step, &it.v_step);
        copy(&mut snap.v_prev, &it.v_prev);
        snap.h_prev = it.h_prev;
        snap.history = it.history;
        snap.resolve_pending = self.resolve_pending;
        snap.injections_current = it.injections_current;
        snap.scheduled_only = self.scheduled_only;
        snap.matrix_epoch = self.matrix.matrix_epoch;
        if !Arc::ptr_eq(&snap.pivot_source, &self.matrix.pivot_source) {
            snap.pivot_source = Arc::clone(&self.matrix.pivot_source);
        }
        snap.factors_pivoted = self.matrix.factors_pivoted;
    }

    /// A new snapshot of the present state.
    pub fn snapshot(&self) -> SimSnapshot {
        let mut s = SimSnapshot::default();
        self.save(&mut s);
        s
    }

    /// Whether nothing has acted on the run since its reset (no event applied, no load fraction
    /// set, no frequency tracking started) and it is on the step grid. Its states are then a
    /// function of the case, the tracked buses and the time alone: an event cuts a step short
    /// only when it is about to be applied, so a run on the grid that has applied none has not
    /// been shortened by one either.
    pub fn is_pristine(&self) -> bool {
        self.scheduled_only && self.queue.next == 0 && self.offset == 0.0
    }

    /// Whether nothing but its schedule has acted on the run since its reset (no load fraction
    /// set, no frequency tracking started; events may have been applied).
    pub fn is_scheduled_only(&self) -> bool {
        self.scheduled_only
    }

    /// Whether the factors in force are on the pivots the reset chose (no factorization since
    /// has had to pivot afresh, as the fault at bus 320 of the test set makes it, or a restore
    /// has gone back to them). Fresh pivots depend only on the matrix, so every run's reset
    /// chooses the same ones, and a refactorization on them gives the same bits in every run.
    pub fn on_reset_pivots(&self) -> bool {
        self.matrix.on_base_pivots()
    }

    /// Whether `snap`'s factors were on the pivots this simulator's resets choose.
    fn on_reset_pivots_of(&self, snap: &SimSnapshot) -> bool {
        Arc::ptr_eq(&snap.pivot_source, &self.matrix.base_source)
    }

    /// Continues this run from `snap`, a snapshot of another run of this simulator with the
    /// same schedule and the same tracked buses, taken at the same or a later time, when
    /// nothing but the schedule has acted on either since its reset: both follow one
    /// trajectory, so this one goes on bit for bit as if it had stepped there itself. The
    /// factors are refactored (numerically) for the events in force at the snapshot, which
    /// gives its bits when both runs are still on their resets' pivots, as they must be.
    ///
    /// Returns whether it resumed; when a condition fails it changes nothing.
    ///
    /// # Panics
    /// A snapshot of another simulator (sizes differ).
    ///
    /// # Errors
    /// As [`Simulator::restore`].
    pub fn resume_scheduled(&mut self, snap: &SimSnapshot) -> Result<bool, DynamicError> {
        let then = snap.time(self.options.dt);
        if !(self.scheduled_only
            && snap.scheduled_only
            && self.on_reset_pivots()
            && self.on_reset_pivots_of(snap)
            && then >= self.time()
            && snap.tracked == self.tracked.buses
            && snap.events == self.queue.events)
        {
            return Ok(false);
        }
        // The factors are rebuilt to the snapshot's bits, or the restore fails.
        self.restore(snap)?;
        Ok(true)
    }

    /// Continues this pristine run from `snap`, a pristine snapshot of this simulator taken at
    /// the same or a later time in another run tracking the same buses' frequencies (see
    /// [`Simulator::is_pristine`]): its states are what this run's would be there, so the run
    /// goes on bit for bit as if it had stepped there itself. This run keeps its own
    /// schedule, which must leave the way there alone: no event of it may fall due, or cut a step short, before the snapshot's
    /// time (one exactly at it is applied at the start of the next step, as always). No
    /// factorization: neither run has changed the matrix since its reset.
    ///
    /// Returns whether it resumed; when any condition fails it changes nothing.
    ///
    /// # Panics
    /// A snapshot of another simulator (sizes differ).
    pub fn resume_pristine(&mut self, snap: &SimSnapshot) -> bool {
        let dt = self.options.dt;
        let (now, then) = (self.time(), snap.time(dt));
        let schedule_waits = self
            .queue
            .peek()
            .is_none_or(|e| e.t >= then - EVENT_TIME_TOLERANCE_S);
        if !(self.is_pristine()
            && snap.is_pristine()
            && self.on_reset_pivots()
            && self.on_reset_pivots_of(snap)
            && then >= now
            && schedule_waits
            && snap.tracked == self.tracked.buses)
        {
            return false;
        }
        debug_assert!(self.queue.next == 0 && snap.next_event == 0 && snap.faults.is_empty());
        debug_assert!(snap.load_factor == self.loads.factor && snap.shed_buses.is_empty());
        // Both runs are on the reset's factors (only their epochs differ), with the same
        // driving points.
        self.copy_states(snap);
        self.stats = snap.stats;
        true
    }

    /// Returns to the state saved in `snap` (taken from this simulator). Continuing from it
    /// with the same inputs gives the same bits as continuing from the moment it was taken.
    ///
    /// # Panics
    /// A snapshot of another simulator (sizes differ, or other buses' frequencies tracked).
    ///
    /// # Errors
    /// The network matrix of the snapshot's events cannot be factorized (it could when the
    /// snapshot was taken, so this does not happen in practice).
    pub fn restore(&mut self, snap: &SimSnapshot) -> Result<(), DynamicError> {
        self.copy_states(snap);
        self.queue.events.clone_from(&snap.events);
        self.queue.next = snap.next_event;
        copy(&mut self.matrix.faults, &snap.faults);
        copy(&mut self.matrix.tripped_branches, &snap.tripped_branches);
        if self.matrix.matrix_epoch != snap.matrix_epoch {
            let t = snap.time(self.options.dt);
            let (net, machines) = (&self.net, &self.machines);
            self.matrix
                .rebuild(net, machines, t, &snap.pivot_source, snap.factors_pivoted)?;
            // The factors are now those the snapshot's epoch names (epochs are unique).
            self.matrix.matrix_epoch = snap.matrix_epoch;
        }
        // A shed bus that joined after the snapshot has widened the partial pattern; it stays
        // wide: the extra rows carry zeros, so the solves give the same values.
        // The cached driving-point impedances belong to the factors now in force.
        self.matrix.zdiag.copy_from_slice(&snap.zdiag);
        // The counters describe the run, not the excursions from it.
        self.stats = snap.stats;
        Ok(())
    }

    /// Copies what a step reads and changes, except the schedule, the matrix changes in force
    /// and the counters; the driving points go with the factors.
    fn copy_states(&mut self, snap: &SimSnapshot) {
        // Checked before anything is written. Tracking other buses makes another simulator.
        assert!(
            snap.x.len() == self.x.len()
                && snap.v.len() == self.v.len()
                && snap.motors.len() == self.loads.motors.len()
                && snap.tracked == self.tracked.buses,
            "a snapshot of another simulator"
        );
        self.x.copy_from_slice(&snap.x);
        self.v.copy_from_slice(&snap.v);
        self.machines.sources.copy_from_slice(&snap.sources);
        self.loads.factor.copy_from_slice(&snap.load_factor);
        copy(&mut self.loads.shed_buses, &snap.shed_buses);
        for (m, &s) in self.machines.units.iter_mut().zip(&snap.in_service) {
            m.in_service = s;
        }
        self.step = snap.step;
        self.offset = snap.offset;
        self.tracked.phasor.copy_from_slice(&snap.freq_phasor);
        self.tracked.freq.copy_from_slice(&snap.freq);
        for (m, (state, phasor, freq)) in self.loads.motors.iter_mut().zip(&snap.motors) {
            m.state.clone_from(state);
            m.freq_phasor = *phasor;
            m.freq = *freq;
        }
        let it = &mut self.iteration;
        copy(&mut it.rhs_base, &snap.rhs_base);
        copy(&mut it.inj_a, &snap.inj_a);
        copy(&mut it.inj_b, &snap.inj_b);
        copy(&mut it.slot_z, &snap.slot_z);
        it.v_step.copy_from_slice(&snap.v_step);
        it.v_prev.copy_from_slice(&snap.v_prev);
        it.h_prev = snap.h_prev;
        it.history = snap.history;
        it.injections_current = snap.injections_current;
        self.resolve_pending = snap.resolve_pending;
        self.scheduled_only = snap.scheduled_only;
        self.matrix.zdiag.copy_from_slice(&snap.zdiag);
    }
}
