//! Events: scheduling and checking them, applying those that are due, and the matrix
//! changes they cause.

use num_complex::Complex64 as C64;

use super::{ids_match, DynamicError, Event, EventKind, Simulator};
use crate::network::BranchKind;

/// Two times closer than this are the same instant: an event falls due at a step that starts
/// within it of the event's time. So an event is applied at the start of the step after the one
/// that ends at its time, and a state observed at an event's time is still the state before it.
pub const EVENT_TIME_TOLERANCE_S: f64 = 1e-9;

/// The scheduled events, in time order, and the first one not yet applied.
#[derive(Debug, Clone, Default)]
pub(super) struct EventQueue {
    pub(super) events: Vec<Event>,
    pub(super) next: usize,
}

impl EventQueue {
    /// The next event not yet applied.
    pub(super) fn peek(&self) -> Option<&Event> {
        self.events.get(self.next)
    }

    pub(super) fn clear(&mut self) {
        self.events.clear();
        self.next = 0;
    }
}

impl Simulator {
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
            self.queue.events.push(e.clone());
        }
        let next = self.queue.next;
        self.queue.events[next..].sort_by(|a, b| a.t.total_cmp(&b.t));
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
    pub(super) fn apply_due_events(&mut self) -> Result<bool, DynamicError> {
        let now = self.time();
        let mut matrix_changed = false;
        let mut any = false;
        while let Some(e) = self
            .queue
            .peek()
            .filter(|e| e.t <= now + EVENT_TIME_TOLERANCE_S)
        {
            let e = e.clone();
            self.queue.next += 1;
            any = true;
            let matrix = &mut self.matrix;
            match e.kind {
                EventKind::FaultOn { bus, r, x } => {
                    let i = self.net.bus_index(bus).expect("checked");
                    matrix.faults.retain(|f| f.0 != i);
                    matrix.faults.push((i, C64::new(1.0, 0.0) / C64::new(r, x)));
                    matrix_changed = true;
                }
                EventKind::FaultOff { bus } => {
                    let i = self.net.bus_index(bus).expect("checked");
                    matrix.faults.retain(|f| f.0 != i);
                    matrix_changed = true;
                }
                EventKind::TripBranch { from, to, ckt } => {
                    let k = self.find_branch(from, to, &ckt).expect("checked");
                    let matrix = &mut self.matrix;
                    if !matrix.tripped_branches.contains(&k) {
                        matrix.tripped_branches.push(k);
                        matrix_changed = true;
                    }
                }
                EventKind::TripGenerator { bus, id } => {
                    let k = self.machine_index(bus, &id).expect("checked");
                    let m = &mut self.machines.units[k];
                    if m.in_service {
                        m.in_service = false;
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
    pub(super) fn factor_initial(&mut self) -> Result<(), DynamicError> {
        self.matrix.factor_initial(&self.net, &self.machines)?;
        self.stats.factorizations += 1;
        Ok(())
    }

    /// Refactors the matrix with the events in force.
    pub(super) fn refactor(&mut self, t: f64) -> Result<(), DynamicError> {
        self.matrix.refactor(&self.net, &self.machines, t)?;
        self.stats.factorizations += 1;
        Ok(())
    }
}
